"""``hslam sim``: simulate a scenario into a log with ground truth, or (``hslam sim perturb LOG``)
put synthetic wheel-odometry drift on a log with given poses (``hslam.sim.perturb``)."""

from __future__ import annotations

import argparse

# Flags only ``perturb`` takes -> DriftModel field (the defaults are the model's).
_DRIFT_FLAGS = {"trans": "x, y noise std per metre", "xy_per_rad": "x, y noise std (m) per radian turned",
                "rot": "heading noise std per radian turned",
                "walk_deg": "heading random walk, deg std per metre", "bias_deg": "heading bias, deg per metre",
                "scale": "translation scale error"}
# Flags only scenarios take, and their defaults.
_SCENARIO_FLAGS = {"format": None, "moving_objects": False, "scans": None}


def register(subparsers) -> None:
    from ..sim.perturb import DriftModel
    from ..sim.writer import CARMEN_NAME

    p = subparsers.add_parser(
        "sim", help="simulate a 2D laser run with ground truth, or perturb a corrected log's odometry",
        description="Simulate a scenario (a shipped name or a YAML file) into a CARMEN log and/or ROS1 bag, "
                    "with ground truth (ground_truth.tum, moving_objects.csv, world_segments.csv). "
                    "'hslam sim perturb LOG -o DIR --seed N': real laser, synthetic odometry: DIR/log.clf.gz "
                    "keeps LOG's laser and carries seeded wheel-odometry drift in its pose and odometry fields, "
                    "DIR/ground_truth.tum is LOG's given (corrected) poses.")
    p.add_argument("scenario", help="shipped scenario name (office, corridor, city, building), a scenario YAML file, or perturb")
    p.add_argument("log", nargs="?", metavar="LOG", help="perturb: CARMEN log with given (corrected) poses")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory, new or empty")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's; perturb: 0)")
    p.add_argument("--carmen-name", default=CARMEN_NAME, metavar="NAME",
                   help="CARMEN file name in DIR (a name, not a path, and none of sim's other files); "
                        "gzip if it ends in .gz (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty DIR: replace an earlier sim's files there (the CARMEN log, "
                        "log.bag, ground_truth.tum, moving_objects.csv, world_segments.csv, scenario.yaml) and "
                        "remove those this run does not write; other files stay")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (drawn only when stderr is a terminal)")
    g = p.add_argument_group("scenarios")
    g.add_argument("--format", choices=["carmen", "bag", "both"], default=None,
                   help="log format(s) to write (default: both)")
    g.add_argument("--moving-objects", action="store_true", help="switch the scenario's moving objects on")
    g.add_argument("--scans", type=int, default=None, metavar="N", help="number of scans (default: the scenario's)")
    d = p.add_argument_group("perturb (drift per step of d metres, dth radians)")
    for name, what in _DRIFT_FLAGS.items():
        d.add_argument(f"--{name.replace('_', '-')}", type=float, default=None, metavar="X",
                       help=f"{what} (default: {getattr(DriftModel, name)})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ConfigError
    from ..io.atomic import held_output, remove_files

    perturb = args.scenario == "perturb"
    if perturb and args.log is None:
        raise ConfigError("hslam sim perturb: give the LOG with given poses")
    if not perturb and args.log is not None:
        raise ConfigError(f"hslam sim {args.scenario}: unexpected {args.log} (LOG is for 'hslam sim perturb')")
    wrong = [k for k, v in _SCENARIO_FLAGS.items() if perturb and getattr(args, k) != v] + \
            [k for k in _DRIFT_FLAGS if not perturb and getattr(args, k) is not None]
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed {args.seed}: must be at least 0")
    if wrong:
        flags = ", ".join("--" + k.replace("_", "-") for k in wrong)
        raise ConfigError(f"hslam sim {args.scenario}: {flags} {'is' if len(wrong) == 1 else 'are'} not for this mode")
    inputs = [args.log if perturb else args.scenario]
    names = _check_output(args, inputs)
    # .lock throughout, .incomplete until the last file; a failure before writing leaves DIR as it was
    with held_output(args.output, f"hslam sim {args.scenario}") as started:
        written = _perturb(args, started) if perturb else _simulate(args, started)
        if args.overwrite:  # an earlier sim's files this one did not write (moving_objects.csv, ...)
            remove_files(args.output, names, keep=[*inputs, *written])
    return 0


def _check_output(args: argparse.Namespace, inputs) -> tuple[str, ...]:
    """``-o DIR`` as ``hslam run`` checks it, before any work: a file there, or on the way, is an error, a
    non-empty folder too without ``--overwrite`` (``inputs`` in it do not count); so is a ``--carmen-name``
    that is no file name of its own in DIR. Returns the names of every file a sim writes there."""
    from pathlib import Path

    from ..errors import ConfigError
    from ..io.atomic import check_unlocked
    from ..runner.outputs import check_output_dir
    from ..sim.writer import CARMEN_NAME, OUTPUT_FILES, carmen_name_problem

    if (why := carmen_name_problem(args.carmen_name)) is not None:
        raise ConfigError(f"--carmen-name {args.carmen_name or repr('')}: {why}")
    names = tuple(dict.fromkeys((args.carmen_name, CARMEN_NAME, *OUTPUT_FILES)))
    check_unlocked(args.output)  # another run writing there: say so, rather than "not empty"
    check_output_dir(Path(args.output), args.overwrite, keep=inputs, names=names)
    return names


def _perturb(args: argparse.Namespace, started) -> list:
    from ..errors import ConfigError
    from ..sim.perturb import RESTAMP_BASE, DriftModel, perturb_log

    given = {k: getattr(args, k) for k in _DRIFT_FLAGS if getattr(args, k) is not None}
    for name, value in given.items():
        if (why := DriftModel.problem(name, value)) is not None:
            raise ConfigError(f"--{name.replace('_', '-')} {value}: {why}")
    model = DriftModel(**given)
    seed = 0 if args.seed is None else args.seed
    res = perturb_log(args.log, args.output, seed, model, carmen_name=args.carmen_name, started=started)
    if res.restamped:
        print(f"{args.log}: stamps do not increase: re-stamped as {RESTAMP_BASE:.0f} + i s")
    print(f"perturb: {res.scans} scans, seed {seed}")
    for path in (res.log, res.ground_truth):
        print(f"  {path}  ({path.stat().st_size / 1e6:.2f} MB)")
    return [res.log, res.ground_truth]


def _simulate(args: argparse.Namespace, started) -> list:
    import dataclasses
    import time
    from pathlib import Path

    import yaml
    from tqdm import tqdm

    from ..errors import ConfigError
    from ..io.atomic import atomic_write_text
    from ..sim.scenario import Simulator, load_scenario
    from ..sim.writer import SimOutputs, write_segments
    from .progress import wanted

    if args.scans is not None and args.scans < 1:
        raise ConfigError(f"--scans {args.scans}: must be at least 1")
    scenario = load_scenario(args.scenario)
    sim = Simulator(scenario, seed=args.seed, moving_objects=True if args.moving_objects else None, scans=args.scans)
    formats = ["carmen", "bag"] if args.format in (None, "both") else [args.format]
    out = Path(args.output)
    header = f"hslam sim scenario={scenario.name} seed={sim.seed} scans={sim.scans} moving_objects={bool(sim.objects)}"
    start = time.perf_counter()
    with SimOutputs(out, formats, sim, header=header, carmen_name=args.carmen_name) as outputs:
        for frame in tqdm(sim.frames(), total=sim.scans, unit="scan", disable=not wanted(args.no_progress),
                          leave=False):
            outputs.write(frame)
        started()  # the files go into place as the block ends
    wall = time.perf_counter() - start
    resolved = dataclasses.asdict(scenario) | {"seed": sim.seed, "scans": outputs.count}
    resolved["moving_objects"]["enabled"] = bool(sim.objects)
    atomic_write_text(out / "scenario.yaml", yaml.safe_dump(resolved, sort_keys=False))
    write_segments(out / "world_segments.csv", sim.segments)
    paths = dict(outputs.paths, scenario=out / "scenario.yaml", walls=out / "world_segments.csv")
    print(f"{scenario.name}: {outputs.count} scans, seed {sim.seed}, {len(sim.segments)} wall segments, "
          f"{len(sim.objects)} moving objects, {wall:.1f} s")
    for key, path in paths.items():
        print(f"  {key:8s} {path}  ({path.stat().st_size / 1e6:.2f} MB)")
    return list(paths.values())
