"""``hslam demo [-o DIR]``: the main job on a simulated log, with no data at hand.

Simulates the shipped ``office`` scenario with its moving people (a robot
driving loops around two blocks of rooms; wheel odometry that drifts) into
``DIR/sim/`` (``log.clf.gz``, ``ground_truth.tum``, ``moving_objects.csv``,
``world_segments.csv``), runs SLAM over it with ``hslam run``'s job
(:func:`hslam.runner.job.run_job`, the moving-object layer on) into ``DIR`` -- every
output of ``hslam run``, the before/after loop-closing figure
``loop_closing.png`` included -- and prints the accuracy against the
simulator's truth.
"""

from __future__ import annotations

import argparse
from pathlib import Path

SCENARIO = "office"
SCANS = 2000     # the scenario's full run: two laps and more, about 80 loop closures, ~20 s here
SIM_DIR = "sim"  # the simulated input, inside the output folder


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulate an office with moving people, run SLAM on it, score it (no data needed)",
                       description="Simulate the shipped office scenario with its moving people (loops around two "
                                   "blocks of rooms, drifting wheel odometry) into DIR/sim/, run SLAM over it as "
                                   "hslam run does (moving-object layer on) into DIR -- every output of hslam run, "
                                   "the before/after figure loop_closing.png included -- and print the accuracy "
                                   "against the simulator's truth. About 20 s on 2 cores.")
    p.add_argument("-o", "--output", type=Path, default=Path("out/demo"), metavar="DIR",
                   help="output directory (default: %(default)s)")
    p.add_argument("--scans", type=int, default=SCANS, metavar="N",
                   help="scans to simulate (default: %(default)s; the first loops close after about 600)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="reuse a non-empty DIR: remove the outputs of an earlier hslam run or demo first")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=main)


def _simulate(out: Path, scans: int, seed: int, bar: bool):
    """Write the simulated log into ``out``; returns the simulator, the files written,
    (wheel odometry, truth) as trajectories, and the seconds it took."""
    import time

    import numpy as np
    from tqdm import tqdm

    from ..sim.scenario import Simulator, load_scenario
    from ..sim.writer import SimOutputs, write_segments
    from ..types import Trajectory

    scenario = load_scenario(SCENARIO)
    sim = Simulator(scenario, seed=seed, moving_objects=True, scans=scans)
    header = f"hslam demo: sim scenario={scenario.name} seed={sim.seed} scans={sim.scans} moving_objects=True"
    stamps, truth, odom = [], [], []
    t0 = time.perf_counter()
    with SimOutputs(out, ["carmen"], sim, header=header) as outputs:
        for frame in tqdm(sim.frames(), total=sim.scans, unit="scan", desc="simulate", disable=not bar,
                          leave=False, dynamic_ncols=True):
            outputs.write(frame)
            stamps.append(frame.stamp)
            truth.append(frame.truth)
            odom.append(frame.odom)
    write_segments(out / "world_segments.csv", sim.segments)
    wheel = Trajectory(np.array(stamps), np.array(odom)), Trajectory(np.array(stamps), np.array(truth))
    return sim, outputs.paths, wheel, time.perf_counter() - t0


def main(args: argparse.Namespace) -> int:
    import time

    from ..config import Config
    from ..errors import ConfigError
    from ..io.atomic import check_unlocked, held_output
    from ..eval.metrics import ate
    from ..runner.job import run_job
    from ..runner.outputs import check_output_dir
    from .progress import LogProgress, wanted
    from .run import _print_table

    if args.scans < 2:
        raise ConfigError(f"--scans {args.scans}: must be at least 2")
    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed}: must be at least 0")
    out = args.output
    check_unlocked(out)
    check_output_dir(out, args.overwrite)
    cfg = Config()
    show = wanted(args.quiet, cfg.output.progress)
    t0 = time.perf_counter()
    with held_output(out, "hslam demo") as started:  # the simulated log and the run: one lock, one marker
        started()
        sim, paths, (wheel, truth), sim_s = _simulate(out / SIM_DIR, args.scans, args.seed, show)
        print(f"simulated {SCENARIO} with {len(sim.objects)} moving people: {len(truth.stamps)} scans, "
              f"seed {sim.seed}, {sim_s:.1f} s -> {out / SIM_DIR}")
        log, gt_path = paths["carmen"], paths["truth"]
        with LogProgress(log, cfg.reader, desc="slam", enabled=show) as bar:
            report = run_job(log, cfg, out, ground_truth=gt_path, progress=bar.callback, overwrite=args.overwrite,
                             keep=[out / SIM_DIR], command=args.command_line)
    _print_table(report, out)
    g = report["ground_truth"]
    loops = g["loops"]
    print()
    print(f"accuracy against the simulator's truth (ATE RMSE after rigid alignment, {len(truth.stamps)} poses):")
    print(f"  wheel odometry          {ate(wheel, truth, align=True).rmse:7.3f} m")
    print(f"  SLAM, open loop         {g['ate_open_loop']['rmse_aligned']:7.3f} m")
    print(f"  SLAM, loops closed      {g['ate_closed']['rmse_aligned']:7.3f} m")
    if loops.get("accepted"):
        print(f"  loop closures: {loops['accepted']} accepted, {loops['true_accepted']} of them true "
              f"(precision {loops['precision']:.2f})")
    print(f"demo done in {time.perf_counter() - t0:.1f} s; figures: {out / 'loop_closing.png'} (before/after), "
          f"{out / 'map.png'}, {out / 'submaps.png'}")
    return 0

