#!/usr/bin/env python3
"""Benchmark hslam on the real datasets: per dataset the relations metric
(Kuemmerle et al. 2009; all relations and those at most 10 s apart), wall
time, scans per second and peak memory of the whole ``hslam run`` process.

    python tools/benchmark.py [--datasets DIR] [--out DIR] [--no-loops] [--lidar-only]
                              [--config FILE] [--only intel fr079 ...] [--json FILE]
    python tools/benchmark.py --suite [--jobs 2] [--config FILE] [--city-config FILE] [--json FILE]
                              [--only NAME ...] [--hslam-pythonpath DIR] [--out DIR] [--cache DIR]
                              [--reuse-runs]
    python tools/benchmark.py --compare BEFORE.json AFTER.json

``--suite`` is the generalization suite of issue 11 (``hslam.runner.suite``): the
four Freiburg bags, five Radish logs with synthetic odometry at seeds 0-2 and
the three simulator scenarios at seeds 0-4, all with one config, as one
markdown table. ``--hslam-pythonpath DIR`` runs hslam from another checkout
(the logs still come from this one): a "before" table. ``--compare`` prints
two suite JSON files side by side.

Each run is a fresh ``python -m hslam run`` subprocess, so its wall time
includes start-up and writing every output, and its peak memory is its own
(``ru_maxrss`` of the child). ``ref floor`` is, for a relations file rounded
to a 5 cm lattice (mit-csail's; ``tools/reference_resolution.py``), the local
error a perfect estimator would score against it; ``-`` for a continuous one.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # this checkout's hslam

from hslam.runner import suite  # noqa: E402
from hslam.eval.metrics import relations_error  # noqa: E402
from hslam.eval.reference import lattice_report, odometry_residuals  # noqa: E402
from hslam.io.odometry import odometry_trajectory  # noqa: E402
from hslam.io.relations import read_relations  # noqa: E402
from hslam.io.trajectory import read_tum  # noqa: E402

DATASETS = ["intel", "fr079", "mit-csail"]


def run_one(log: Path, out: Path, extra: list[str]) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "hslam", "run", str(log), "-o", str(out), "--quiet", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if proc.returncode != 0:
        raise SystemExit(f"benchmark: {' '.join(cmd)} failed:\n{proc.stderr}")
    report = json.loads((out / "report.json").read_text())
    # ru_maxrss of children is the max over all children so far: report the run's own figure too
    return {"wall_s": wall, "peak_rss_mb": report["peak_rss_mb"], "children_max_rss_mb": max(before, peak) / 1024,
            "scans": report["scans"], "scans_per_s": report["scans"] / wall,
            "loops_accepted": report["loops_accepted"], "submaps": report["submaps"]}


def floor_text(floor) -> str:
    return "-" if floor is None else f"{floor:.4f} m"


def run_suite(args) -> int:
    """``--suite``: generate the missing logs, run every row over ``--jobs`` workers, print the table."""
    base = args.hslam_pythonpath.resolve() if args.hslam_pythonpath else None
    out = (args.out or REPO / "out" / "suite").resolve()
    settings = suite.Settings(
        datasets=args.datasets.resolve().parent, out=out, cache=(args.cache or out / "cache").resolve(),
        config=args.config.resolve() if args.config else None,
        city_config=(args.city_config or (base or REPO) / "configs" / "city.yaml").resolve(), hslam_path=base)
    try:
        cases = suite.all_cases(args.only, args.seeds, controls=args.controls)
    except ValueError as e:
        raise SystemExit(f"benchmark: {e}") from None
    if not cases:
        raise SystemExit(f"benchmark: --only {' '.join(args.only)} matches no suite row")
    rows = suite.run_suite(cases, settings, args.jobs, reuse=args.reuse_runs, log=lambda line: print(line, file=sys.stderr, flush=True))
    print(f"hslam generalization suite: hslam from {base or REPO}, config {settings.config or 'default'}, "
          f"city config {settings.city_config}\n")
    print(suite.table(rows))
    if args.json:
        suite.save_rows(args.json, rows)
    return 0


def dynamic_config(base: Path | None, out: Path, enabled: bool) -> Path:
    """``base`` (or the defaults) with the moving-object layer on or off, written under ``out``."""
    cfg = yaml.safe_load(base.read_text()) if base else {}
    cfg = cfg or {}
    cfg.setdefault("dynamic", {})["enabled"] = enabled
    out.mkdir(parents=True, exist_ok=True)
    path = out / "dynamic.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", type=Path, default=REPO.parent / "shared" / "datasets" / "freiburg",
                    help="the Freiburg bags (the suite reads radish/ and corrected/ beside it)")
    ap.add_argument("--out", type=Path, help="run outputs (default: /tmp/hslam_bench; suite: out/suite)")
    ap.add_argument("--only", nargs="*", help=f"datasets (default: {' '.join(DATASETS)}); suite: row names or groups")
    ap.add_argument("--no-loops", action="store_true")
    ap.add_argument("--lidar-only", nargs="?", const="constant_velocity", choices=["constant_velocity", "kiss_icp"],
                    help="wheel odometry ignored: constant_velocity (the default for logs without odometry) or "
                         "kiss_icp (the kiss-icp baseline)")
    ap.add_argument("--config", type=Path)
    ap.add_argument("--dynamic", nargs="?", const="on", choices=["on", "off"],
                    help="the moving-object layer on or off (dynamic.enabled on top of --config; default: as the "
                         "config says, on by default); off measures what the layer costs")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    ap.add_argument("--suite", action="store_true", help="the generalization suite (issue 11)")
    ap.add_argument("--seeds", type=int, nargs="+", metavar="N",
                    help="suite: the generated rows' seeds instead of Radish 0-2 and sims 0-4 (held-out seeds)")
    ap.add_argument("--controls", action="store_true",
                    help="suite: also a control row per Radish log, its odometry the reference path itself (no "
                         "noise): where hslam and the reference disagree whatever the odometry")
    ap.add_argument("--jobs", type=int, default=2, help="suite: parallel hslam runs (default: 2)")
    ap.add_argument("--city-config", type=Path,
                    help="suite: config of the city sims (default: configs/city.yaml of the hslam that runs)")
    ap.add_argument("--cache", type=Path, help="suite: generated logs, reused when present (default: OUT/cache)")
    ap.add_argument("--hslam-pythonpath", type=Path, metavar="DIR",
                    help="suite: run hslam from the checkout DIR (PYTHONPATH=DIR); logs still come from this one")
    ap.add_argument("--reuse-runs", action="store_true",
                    help="suite: score the runs an earlier --suite into the same OUT finished instead of running "
                         "them again (after a crash, or to score with other metrics)")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE.json", "AFTER.json"),
                    help="print two suite JSON files side by side")
    args = ap.parse_args(argv)
    if args.compare:
        print(suite.compare(suite.load_rows(args.compare[0]), suite.load_rows(args.compare[1])))
        return 0
    if args.suite:
        return run_suite(args)
    args.out = args.out or Path("/tmp/hslam_bench")
    args.only = args.only or DATASETS
    extra = (["--no-loops"] if args.no_loops else []) + (["--odometry", args.lidar_only] if args.lidar_only else [])
    config = args.config
    if args.dynamic:
        config = dynamic_config(args.config, args.out, args.dynamic == "on")
    extra += ["-c", str(config)] if config else []
    rows = []
    for name in args.only:
        log, rel = args.datasets / f"{name}.bag", args.datasets / f"{name}.relations"
        r = run_one(log, args.out / name, extra)
        traj, relations = read_tum(args.out / name / "trajectory.tum"), read_relations(rel)
        odom, _ = odometry_trajectory(log)
        # scored in the frame the relations describe, as the suite scores them (fr079's: the laser's)
        frame, odom, traj = suite.reference_frame(log, relations, traj, odom)
        full = relations_error(traj, relations).to_json()
        local = relations_error(traj, relations, max_span=10.0).to_json()
        floor = lattice_report(odometry_residuals(odom, relations, max_span=10.0)).floor
        rows.append({"dataset": name, **r, "frame": frame, "all": full, "span10": local,
                     "reference_floor_span10": floor})
    mode = ("no loops" if args.no_loops else "loops") + (f", lidar only ({args.lidar_only})" if args.lidar_only else "")
    mode += f", moving-object layer {args.dynamic}" if args.dynamic else ""
    print(f"hslam benchmark ({mode}); relations metric: mean abs error, n, missing")
    print(f"{'dataset':<10} {'frame':<5} {'all relations':>24} {'relations <= 10 s':>24} {'missing':>7} "
          f"{'wall s':>7} {'scans/s':>8} {'peak MB':>8} {'loops':>6} {'ref floor':>10}")
    for r in rows:
        a, s = r["all"], r["span10"]
        print(f"{r['dataset']:<10} {r['frame']:<5} {a['trans_abs_mean']:>9.4f} m {a['rot_abs_mean_deg']:>6.3f} deg"
              f" n={a['n']:<4}"
              f" {s['trans_abs_mean']:>7.4f} m {s['rot_abs_mean_deg']:>6.3f} deg n={s['n']:<4}"
              f" {a['missing']:>5} {r['wall_s']:>8.1f} {r['scans_per_s']:>8.0f} {r['peak_rss_mb']:>8.0f}"
              f" {r['loops_accepted']:>6} {floor_text(r['reference_floor_span10']):>10}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
