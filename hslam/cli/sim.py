"""``hslam sim``: simulate a scenario into a log with ground truth."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim", help="simulate a 2D laser run with ground truth",
        description="Simulate a scenario (a shipped name or a YAML file) into a CARMEN log and/or ROS1 bag, "
                    "with ground truth (ground_truth.tum, moving_objects.csv, world_segments.csv).")
    p.add_argument("scenario", help="shipped scenario name (office, corridor, city) or a scenario YAML file")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--format", choices=["carmen", "bag", "both"], default="both", help="log format(s) to write")
    p.add_argument("--moving-objects", action="store_true", help="switch the scenario's moving objects on")
    p.add_argument("--scans", type=int, default=None, metavar="N", help="number of scans (default: the scenario's)")
    p.add_argument("--carmen-name", default="log.clf.gz", metavar="NAME",
                   help="CARMEN file name in DIR; gzip if it ends in .gz (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import time
    from pathlib import Path

    import yaml
    from tqdm import tqdm

    from ..errors import ConfigError
    from ..io.atomic import atomic_write_text
    from ..sim.scenario import Simulator, load_scenario
    from ..sim.writer import SimOutputs, write_segments

    if args.scans is not None and args.scans < 1:
        raise ConfigError(f"--scans {args.scans}: must be at least 1")
    scenario = load_scenario(args.scenario)
    sim = Simulator(scenario, seed=args.seed, moving_objects=True if args.moving_objects else None, scans=args.scans)
    formats = ["carmen", "bag"] if args.format == "both" else [args.format]
    out = Path(args.output)
    header = f"hslam sim scenario={scenario.name} seed={sim.seed} scans={sim.scans} moving_objects={bool(sim.objects)}"
    start = time.perf_counter()
    with SimOutputs(out, formats, sim, header=header, carmen_name=args.carmen_name) as outputs:
        for frame in tqdm(sim.frames(), total=sim.scans, unit="scan", disable=args.no_progress, leave=False):
            outputs.write(frame)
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
    return 0
