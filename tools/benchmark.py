#!/usr/bin/env python3
"""Benchmark hslam on the real datasets: per dataset the relations metric
(Kuemmerle et al. 2009; all relations and those at most 10 s apart), wall
time, scans per second and peak memory of the whole ``hslam run`` process.

    python tools/benchmark.py [--datasets DIR] [--out DIR] [--no-loops] [--lidar-only]
                              [--config FILE] [--only intel fr079 ...] [--json FILE]

Each run is a fresh ``python -m hslam run`` subprocess, so its wall time
includes start-up and writing every output, and its peak memory is its own
(``ru_maxrss`` of the child). ``ref floor`` is, for a relations file rounded
to a 5 cm lattice (mit-csail's; ``tools/reference_resolution.py``), the local
error a perfect estimator would score against it; ``-`` for a continuous one.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

from odometry_trajectory import odometry_trajectory  # noqa: E402

from hslam.eval.metrics import relations_error  # noqa: E402
from hslam.eval.reference import lattice_report, odometry_residuals  # noqa: E402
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", type=Path, default=REPO.parent / "shared" / "datasets" / "freiburg")
    ap.add_argument("--out", type=Path, default=Path("/tmp/hslam_bench"))
    ap.add_argument("--only", nargs="*", default=DATASETS)
    ap.add_argument("--no-loops", action="store_true")
    ap.add_argument("--lidar-only", action="store_true", help="kiss-icp odometry, wheel odometry ignored")
    ap.add_argument("--config", type=Path)
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args(argv)
    extra = (["--no-loops"] if args.no_loops else []) + (["--odometry", "kiss_icp"] if args.lidar_only else [])
    extra += ["-c", str(args.config)] if args.config else []
    rows = []
    for name in args.only:
        log, rel = args.datasets / f"{name}.bag", args.datasets / f"{name}.relations"
        r = run_one(log, args.out / name, extra)
        traj, relations = read_tum(args.out / name / "trajectory.tum"), read_relations(rel)
        full = relations_error(traj, relations).to_json()
        local = relations_error(traj, relations, max_span=10.0).to_json()
        odom, _ = odometry_trajectory(log)
        floor = lattice_report(odometry_residuals(odom, relations, max_span=10.0)).floor
        rows.append({"dataset": name, **r, "all": full, "span10": local, "reference_floor_span10": floor})
    mode = ("no loops" if args.no_loops else "loops") + (", lidar only" if args.lidar_only else "")
    print(f"hslam benchmark ({mode}); relations metric: mean abs error, n, missing")
    print(f"{'dataset':<10} {'all relations':>24} {'relations <= 10 s':>24} {'missing':>7} "
          f"{'wall s':>7} {'scans/s':>8} {'peak MB':>8} {'loops':>6} {'ref floor':>10}")
    for r in rows:
        a, s = r["all"], r["span10"]
        print(f"{r['dataset']:<10} {a['trans_abs_mean']:>9.4f} m {a['rot_abs_mean_deg']:>6.3f} deg n={a['n']:<4}"
              f" {s['trans_abs_mean']:>7.4f} m {s['rot_abs_mean_deg']:>6.3f} deg n={s['n']:<4}"
              f" {a['missing']:>5} {r['wall_s']:>8.1f} {r['scans_per_s']:>8.0f} {r['peak_rss_mb']:>8.0f}"
              f" {r['loops_accepted']:>6} {floor_text(r['reference_floor_span10']):>10}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
