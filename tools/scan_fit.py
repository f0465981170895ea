#!/usr/bin/env python3
"""How well trajectories explain their log's scans (``hslam.eval.scanfit``): a check of a doubtful reference.

    python tools/scan_fit.py LOG TRAJ.tum [TRAJ.tum ...] [--neighbours 5] [--revisit-gap 50]
                             [--revisit-radius 3] [--tol 0.05] [--json FILE]

Each TUM trajectory holds base poses (as ``hslam run`` writes them and as the suite's ``ground_truth.tum``
does); the laser offset comes from the log. Only the scans that every trajectory has a pose for are judged.
Prints, per trajectory, the mean share of each scan's returns within ``--tol`` of the returns of its
neighbours in the log and of its revisits (scans ``--revisit-gap`` or more away that some trajectory puts
within ``--revisit-radius``), the same scans for every trajectory.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hslam

from hslam import se2  # noqa: E402
from hslam.config import Config  # noqa: E402
from hslam.eval.scanfit import scan_fit  # noqa: E402
from hslam.io import open_log  # noqa: E402
from hslam.io.trajectory import read_tum  # noqa: E402
from hslam.preprocess import scan_points  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("trajectories", type=Path, nargs="+")
    ap.add_argument("--neighbours", type=int, default=5, help="scans on either side compared (default 5)")
    ap.add_argument("--revisit-gap", type=int, default=50, help="a revisit is this many scans away or more")
    ap.add_argument("--revisit-radius", type=float, default=3.0, help="... and within this distance (m)")
    ap.add_argument("--tol", type=float, default=0.05, help="a return fits within this of another scan's (m)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    cfg = Config()
    by_stamp = [{round(float(t), 6): p for t, p in zip(tr.stamps, tr.poses)}
                for tr in (read_tum(t) for t in args.trajectories)]
    scans = [s for s in open_log(args.log, cfg.reader).scans() if all(round(s.stamp, 6) in b for b in by_stamp)]
    if not scans:
        print(f"no scan of {args.log} has a pose in every trajectory", file=sys.stderr)
        return 1
    hits = [scan_points(s, cfg.preprocess).hits for s in scans]
    poses = [np.array([se2.compose(b[round(s.stamp, 6)], s.T_base_laser) for s in scans]) for b in by_stamp]
    fits = scan_fit(hits, poses, args.neighbours, args.revisit_gap, args.revisit_radius, args.tol)
    print(f"{len(scans)} scans; share of returns within {args.tol} m of the others' (mean over scans)")
    print("| trajectory | neighbours | revisits | scans with revisits |")
    print("|---|---|---|---|")
    for t, f in zip(args.trajectories, fits):
        print(f"| {t} | {f.neighbours:.4f} | {f.revisits:.4f} | {f.revisit_scans} |")
    if args.json:
        args.json.write_text(json.dumps({str(t): f.to_json() for t, f in zip(args.trajectories, fits)}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
