"""``hslam run LOG [-c CONFIG] [-o DIR] [--no-loops] [--ground-truth TUM]``: the main job."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("run", help="SLAM over a log: submaps, global EKF, loop closing, mosaic",
                       description="Run hierarchical submap SLAM over LOG and write trajectory, submaps, "
                                   "mosaic, loops, figures and a report into DIR.")
    p.add_argument("log", type=Path, nargs="?", help="CARMEN log (.log/.clf, plain or .gz) or ROS1/ROS2 bag")
    p.add_argument("-c", "--config", type=Path, help="YAML config (default: built-in defaults)")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="output directory, new or empty (default: out/<log name>)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty DIR: remove an earlier run's outputs there (other files stay)")
    p.add_argument("--no-loops", action="store_true", help="local SLAM only: no loop closing")
    p.add_argument("--format", choices=["auto", "carmen", "rosbag"], help="log format (default: guess)")
    p.add_argument("--odometry", choices=["auto", "wheel", "constant_velocity", "kiss_icp"],
                   help="motion prior (overrides odometry.source)")
    p.add_argument("--ground-truth", type=Path, metavar="TUM",
                   help="TUM ground truth (e.g. from hslam sim): adds ATE, NEES and loop precision/recall to report.json")
    p.add_argument("--relations", type=Path, metavar="FILE",
                   help="Freiburg relations file: adds the Kuemmerle et al. 2009 metric to report.json")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="write a checkpoint into DIR/checkpoint every N scans (removed when the run ends)")
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="continue the checkpointed run in DIR (log, config and options come from it)")
    p.add_argument("--figure-format", choices=["png", "pdf", "svg"],
                   help="file format of the figures submaps.* and loop_closing.* (overrides output.figure_format; "
                        "default png); the maps stay PNG")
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
    if args.figure_format:
        cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, figure_format=args.figure_format))
    return cfg


def main(args: argparse.Namespace) -> int:
    from ..config import Config
    from ..errors import HslamError
    from ..runner.job import checkpointed_job, resume_job, run_job
    from ..options import from_dict
    from ..io.atomic import check_unlocked
    from ..runner.outputs import check_output_dir
    from .progress import LogProgress, wanted

    if (args.log is None) == (args.resume is None):
        raise HslamError("give either LOG or --resume DIR")
    if args.checkpoint_every < 0:
        raise HslamError(f"--checkpoint-every {args.checkpoint_every}: must be at least 0 (0: no checkpoints)")
    if args.resume is None:
        cfg = _configure(args)
        log = args.log
        if not log.exists():
            raise FileNotFoundError(2, "No such file or directory", str(log))
        keep = [p for p in (args.config, args.ground_truth, args.relations) if p is not None]
    else:
        if args.overwrite:
            raise HslamError("--resume continues into its own folder: --overwrite does not apply")
        job = checkpointed_job(args.resume)
        cfg, log = from_dict(Config, job["config"]), Path(job["log"])
    out = args.resume or args.output or Path("out") / args.log.name.split(".")[0]
    if args.resume is None:  # before any work: a bad -o must not cost a whole run
        check_unlocked(out)  # another run writing there: say so, rather than "not empty"
        check_output_dir(out, args.overwrite, keep=[log, *keep])
    with LogProgress(log, cfg.reader, desc=log.name, enabled=wanted(args.quiet, cfg.output.progress)) as bar:
        if args.resume is not None:
            report = resume_job(args.resume, progress=bar.callback, command=args.command_line,
                                stage=bar.stage_callback)
        else:
            report = run_job(args.log, cfg, out, loops=not args.no_loops, ground_truth=args.ground_truth,
                             relations=args.relations, progress=bar.callback,
                             checkpoint_every=args.checkpoint_every, overwrite=args.overwrite, keep=keep,
                             command=args.command_line, stage=bar.stage_callback)
    _print_table(report, out)
    return 0


def _print_table(report: dict, out: Path) -> None:
    rows = [("scans", f"{report['scans']}"), ("submaps", f"{report['submaps']}"),
            ("unmatched scans", f"{report['unmatched']}"),
            ("loops accepted / rejected", f"{report['loops_accepted']} / {report['loops_rejected']}"),
            ("wall time", f"{report['wall_s']:.1f} s"), ("scans/s (SLAM)", f"{report['scans_per_s']:.0f}"),
            ("peak memory", f"{report['peak_rss_mb']:.0f} MB")]
    g, r = report.get("ground_truth"), report.get("relations")
    if g is not None:
        rows.append(("ATE open loop / closed", "not scored (see the warning)" if "error" in g else
                     f"{g['ate_open_loop']['rmse_aligned']:.3f} / {g['ate_closed']['rmse_aligned']:.3f} m (aligned)"))
    if r is not None:
        rows.append(("relations: all / <= 10 s", "not scored (see the warning)" if "error" in r else
                     f"{r['all']['trans_abs_mean']:.4f} / {r['span10']['trans_abs_mean']:.4f} m, "
                     f"missing {r['all']['missing']}"))
    rows.append(("output", str(out)))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
