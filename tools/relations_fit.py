#!/usr/bin/env python3
"""Does a relations file agree with its log's laser? A check of a doubtful reference (``hslam.eval.scanfit``).

    python tools/relations_fit.py LOG RELATIONS TRAJ.tum [--tol 0.1] [--json FILE]

For every relation ``t1 t2``, the two scans are overlaid three ways: by the trajectory's relative pose
(``hslam run``'s ``trajectory.tum``, base poses), by the log's raw odometry's, and by the relation's own.
Each overlay scores the share of the second scan's returns within ``--tol`` of the first's. A relation
the laser *contradicts* scores under half the trajectory's share while the trajectory's is at least 0.2.
Prints the median shares, the contradicted relations, and the relations metric (all relations and those
<= 10 s apart) of the trajectory and of the odometry with and without them. The relations' frame (base or
laser poses) is found as the suite finds it (``hslam.runner.suite.reference_frame``). On the Freiburg
logs (hslam at 2e59647) intel's, fr079's and mit-csail's relations score the trajectory's median share
(0.86 / 0.81 / 0.89) and the laser contradicts 0 / 21 / 1 of them; fr-clinic's score 0.290 against 0.382
and the laser contradicts 490 of its 2,820.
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
from hslam.eval.metrics import nearest_index, pair_relations, relations_error  # noqa: E402
from hslam.eval.scanfit import pair_fits  # noqa: E402
from hslam.io import open_log  # noqa: E402
from hslam.io.relations import read_relations  # noqa: E402
from hslam.io.trajectory import read_tum  # noqa: E402
from hslam.preprocess import scan_points  # noqa: E402
from hslam.runner.suite import reference_frame  # noqa: E402
from hslam.types import Trajectory  # noqa: E402

STAMP_TOL = 1e-4  # relation stamps are the scans' (mit-csail's to 5 decimals; Intel's scans come as close as 1 ms)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("relations", type=Path)
    ap.add_argument("trajectory", type=Path)
    ap.add_argument("--tol", type=float, default=0.1, help="a return fits within this of the other scan's (m)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    cfg = Config()
    rel = read_relations(args.relations)
    scans = list(open_log(args.log, cfg.reader).scans())  # one pass: the returns and the raw odometry
    stamps = np.array([s.stamp for s in scans])
    with_odom = [s for s in scans if s.odom is not None]
    odom = Trajectory(np.array([s.stamp for s in with_odom]), np.array([s.odom for s in with_odom]).reshape(-1, 3))
    frame, odom, traj = reference_frame(args.log, rel, read_tum(args.trajectory), odom)
    (k1, ok1), (k2, ok2) = nearest_index(stamps, rel.t1, STAMP_TOL), nearest_index(stamps, rel.t2, STAMP_TOL)
    # the relative poses the relations metric scores (its own association of poses to stamps)
    _, ok_t, T_traj = pair_relations(traj, rel)
    _, ok_o, T_odom = pair_relations(odom, rel)
    if not (ok1 & ok2).all() or not (ok_t & ok_o).all():
        print(f"{args.relations}: some relation stamps name no scan of {args.log} or no pose of "
              f"{args.trajectory} or of the odometry", file=sys.stderr)
        return 1
    T_base_laser = scans[0].T_base_laser
    # every candidate as the second scan's laser pose in the first's laser frame
    to_laser = (lambda T: T) if frame == "laser" else (
        lambda T: se2.compose(se2.compose(se2.inverse(T_base_laser), T), T_base_laser))
    names = ("trajectory", "odometry", "relation")
    candidates = np.stack([to_laser(T_traj), to_laser(T_odom), to_laser(np.asarray(rel.delta, dtype=float))], axis=1)
    hits = {k: scan_points(scans[k], cfg.preprocess).hits for k in set(k1) | set(k2)}
    F = pair_fits([hits[k] for k in k1], [hits[k] for k in k2], candidates, args.tol)
    contradicted = (F[:, 0] >= 0.2) & (F[:, 2] < 0.5 * F[:, 0])
    short = np.abs(rel.t2 - rel.t1) <= 10.0
    err = {n: relations_error(t, rel).trans_errors for n, t in (("trajectory", traj), ("odometry", odom))}
    medians = {n: float(np.nanmedian(F[:, c])) for c, n in enumerate(names)}
    print(f"{len(rel.t1)} relations ({frame} poses); share of the second scan's returns within {args.tol} m "
          f"of the first's, median: " + ", ".join(f"{n} {v:.3f}" for n, v in medians.items()))
    print(f"the laser contradicts {int(contradicted.sum())} relations ({int((contradicted & short).sum())} "
          f"of them <= 10 s apart); the relation fits better than the trajectory on "
          f"{float(np.mean(F[:, 2] > F[:, 0])):.3f} of all")
    print("| relations | trajectory, all | without the contradicted | odometry, all | without the contradicted |")
    print("|---|---|---|---|---|")
    rows = {}
    for label, m in (("all", np.ones_like(short)), ("<= 10 s", short)):
        t, o = err["trajectory"], err["odometry"]
        rows[label] = [float(t[m].mean()), float(t[m & ~contradicted].mean()),
                       float(o[m].mean()), float(o[m & ~contradicted].mean())]
        print(f"| {label} | " + " | ".join(f"{v:.4f}" for v in rows[label]) + " |")
    if args.json:
        args.json.write_text(json.dumps({"frame": frame, "median_share": medians,
                                         "contradicted": int(contradicted.sum()), "errors": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
