#!/usr/bin/env python3
"""City-scale benchmark: simulate the ``city`` scenario (36,500 scans) and run
hslam on it with ``configs/city.yaml`` and loop closing, then print peak RSS
at every 10k scans, scans per second, and ATE against the ground truth open
loop and after loop closing.

    python tools/bench_city.py [--dir /tmp/hslam_city] [--scans N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", type=Path, default=Path("/tmp/hslam_city"))
    ap.add_argument("--scans", type=int, default=None, help="shorter city (default: the scenario's 36,500)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    sim = args.dir / "sim"
    if not (sim / "log.clf.gz").exists():
        cmd = [sys.executable, "-m", "hslam", "sim", "city", "-o", str(sim), "--seed", str(args.seed),
               "--format", "carmen", "--no-progress", "--overwrite"] + \
            (["--scans", str(args.scans)] if args.scans else [])
        subprocess.run(cmd, check=True)
    out = args.dir / "run"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hslam", "run", str(sim / "log.clf.gz"), "-c", str(REPO / "configs" / "city.yaml"),
                    "-o", str(out), "--overwrite", "--quiet", "--ground-truth", str(sim / "ground_truth.tum")],
                   check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r = json.loads((out / "report.json").read_text())
    g = r["ground_truth"]
    print(f"city: {r['scans']} scans, {r['submaps']} submaps, loops {r['loops_accepted']} accepted / "
          f"{r['loops_rejected']} rejected (precision {g['loops']['precision']:.3f}, recall {g['loops']['recall']:.3f})")
    print("peak RSS [MB] at scans: " + ", ".join(f"{k}: {v:.0f}" for k, v in r["peak_rss_mb_at_scans"].items())
          + f"; whole run incl. outputs {r['peak_rss_mb']:.0f}")
    print(f"of which EKF covariance {r['ekf_covariance_mb']:.0f} MB, submap index {r['submap_index_mb']:.0f} MB, "
          f"resident submaps {r['submaps_resident_mb']:.0f} MB (budget), {r['submaps_spilled']} spills")
    print(f"SLAM {r['slam_s']:.1f} s = {r['scans_per_s']:.0f} scans/s; wall incl. start-up and outputs {wall:.1f} s")
    print(f"ATE (aligned RMSE): open loop {g['ate_open_loop']['rmse_aligned']:.2f} m, "
          f"after loop closing {g['ate_closed']['rmse_aligned']:.2f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
