"""``hslam run LOG [-c CONFIG] [-o DIR] [--no-loops] [--ground-truth TUM]``: the main job."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("run", help="SLAM over a log: submaps, global EKF, loop closing, mosaic",
                       description="Run hierarchical submap SLAM over LOG and write trajectory, submaps, "
                                   "mosaic, loops, figures and a report into DIR.")
    p.add_argument("log", type=Path, help="CARMEN log (.log/.clf, plain or .gz) or ROS1/ROS2 bag")
    p.add_argument("-c", "--config", type=Path, help="YAML config (default: built-in defaults)")
    p.add_argument("-o", "--output", type=Path, default=None, help="output directory (default: out/<log name>)")
    p.add_argument("--no-loops", action="store_true", help="local SLAM only: no loop closing")
    p.add_argument("--format", choices=["auto", "carmen", "rosbag"], help="log format (default: guess)")
    p.add_argument("--odometry", choices=["auto", "wheel", "constant_velocity", "kiss_icp"],
                   help="motion prior (overrides odometry.source)")
    p.add_argument("--ground-truth", type=Path, metavar="TUM",
                   help="TUM ground truth (e.g. from hslam sim): adds ATE, NEES and loop precision/recall to report.json")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def _configure(args):
    import dataclasses

    from ..config import load_config

    cfg = load_config(args.config)
    if args.format:
        cfg = dataclasses.replace(cfg, reader=dataclasses.replace(cfg.reader, format=args.format))
    if args.odometry:
        cfg = dataclasses.replace(cfg, odometry=dataclasses.replace(cfg.odometry, source=args.odometry))
    return cfg


def _ground_truth(result, truth, path) -> dict:
    from ..errors import HslamError
    from ..eval.consistency import ground_truth_report

    try:
        return ground_truth_report(result, truth)
    except ValueError as e:
        raise HslamError(f"{path}: {e}") from None


def main(args: argparse.Namespace) -> int:
    import resource
    import sys
    import time

    from ..io import open_log
    from ..outputs import write_all, write_report
    from ..pipeline import Pipeline

    cfg = _configure(args)
    out = args.output or Path("out") / args.log.name.split(".")[0]
    reader = open_log(args.log, cfg.reader)
    truth = None
    if args.ground_truth is not None:
        from ..io.trajectory import read_tum
        truth = read_tum(args.ground_truth)  # read first: a bad file fails before the run, not after
    bar = None
    if cfg.output.progress and not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(unit="scan", desc=args.log.name, file=sys.stderr)
    t0 = time.perf_counter()
    try:
        result = Pipeline(cfg, loops=not args.no_loops).run(reader, progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    t_slam = time.perf_counter() - t0
    files = write_all(out, result, cfg)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    report = {
        "log": str(args.log), "format": reader.format, "loops_enabled": not args.no_loops,
        **result.counts, **result.timings,
        "wall_s": wall, "outputs_s": wall - t_slam, "peak_rss_mb": peak_mb, **files,
    }
    if truth is not None:
        report["ground_truth"] = _ground_truth(result, truth, args.ground_truth)
    write_report(out, report)
    rows = [("scans", f"{result.counts['scans']}"), ("submaps", f"{result.counts['submaps']}"),
            ("unmatched scans", f"{result.counts['unmatched']}"),
            ("loops accepted / rejected", f"{result.counts['loops_accepted']} / {result.counts['loops_rejected']}"),
            ("wall time", f"{wall:.1f} s"), ("scans/s (SLAM)", f"{result.timings['scans_per_s']:.0f}"),
            ("peak memory", f"{peak_mb:.0f} MB"), ("output", str(out))]
    if truth is not None:
        g = report["ground_truth"]
        rows.insert(-1, ("ATE open loop / closed", f"{g['ate_open_loop']['rmse_aligned']:.3f} / "
                                                   f"{g['ate_closed']['rmse_aligned']:.3f} m (aligned)"))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    return 0
