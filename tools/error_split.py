"""Where a simulated run's error sits: in the submap poses or inside the submaps, along or across the path,
and how much of it is a scale error (which loops cannot see: a uniformly scaled loop still closes).

    python tools/error_split.py LOG GROUND_TRUTH.tum [-c CONFIG] [--no-loops]

Runs SLAM over LOG (the run's scan-to-submap assignment is not in its output folder) and prints, all ATE RMSE
after the rigid alignment (m):

* closed / open loop;
* (A) the EKF's submap poses with the true poses inside each submap, (B) the true submap poses
  (``hslam.eval.consistency.submap_truth``) with local SLAM's poses inside them;
* the closed-loop error split along and across the true heading;
* the ATE after a similarity alignment (rigid plus scale) and that scale (negative: the estimate is too large);
* the relative poses of consecutive submaps against the truth (mean and RMS, in the first one's frame: x is
  along the path there);
* the NEES of the EKF's submap poses and the loops' precision and recall.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from hslam import se2
from hslam.config import load_config
from hslam.eval.consistency import _gt_at, anchor, loop_precision_recall, nees, submap_truth
from hslam.eval.metrics import associate, ate
from hslam.io import open_log
from hslam.io.trajectory import read_tum
from hslam.runner.slam import run_slam
from hslam.types import Trajectory


def similarity(est_xy: np.ndarray, gt_xy: np.ndarray) -> tuple[float, float]:
    """``(RMSE, scale)`` after the best rotation, translation and scale of ``est_xy`` onto ``gt_xy`` (Umeyama)."""
    a, b = est_xy - est_xy.mean(axis=0), gt_xy - gt_xy.mean(axis=0)
    u, s, vt = np.linalg.svd(b.T @ a)
    d = np.eye(2)
    d[1, 1] = np.sign(np.linalg.det(u @ vt))
    rot = u @ d @ vt
    scale = float((s * np.diag(d)).sum() / (a ** 2).sum())
    return float(np.sqrt(((scale * a @ rot.T - b) ** 2).sum(axis=1).mean())), scale


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("ground_truth")
    ap.add_argument("-c", "--config", default=None)
    ap.add_argument("--no-loops", action="store_true")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    r = run_slam(open_log(args.log, cfg.reader), cfg, loops=not args.no_loops)
    gt = read_tum(args.ground_truth)
    truth = submap_truth(r, gt)
    g = se2.between(anchor(r, gt), _gt_at(gt, r.stamps, 0.1)).reshape(-1, 3)  # true laser poses, the run's frame
    ids, local = np.asarray(r.scan_submap), np.asarray(r.T_submap_laser, dtype=float)
    local_true = se2.between(truth[ids], g).reshape(-1, 3)

    def rmse(m, inside):
        return ate(Trajectory(r.stamps, se2.compose(m[ids], inside).reshape(-1, 3)), gt).rmse

    closed = Trajectory(r.stamps, r.world_poses())
    print(f"ATE closed {ate(closed, gt).rmse:.4f}  open loop {rmse(r.submap_poses_open_loop, local):.4f}")
    print(f"(A) SLAM submap poses, true poses inside {rmse(r.submap_poses, local_true):.4f}   "
          f"(B) true submap poses, SLAM poses inside {rmse(truth, local):.4f}")
    res = ate(closed, gt)
    _, ig = associate(closed, gt)
    heading = gt.poses[ig, 2]
    e = res.est_aligned[:, :2] - gt.poses[ig, :2]
    along = np.cos(heading) * e[:, 0] + np.sin(heading) * e[:, 1]
    across = -np.sin(heading) * e[:, 0] + np.cos(heading) * e[:, 1]
    print(f"closed: along the path {np.sqrt((along ** 2).mean()):.4f}, across {np.sqrt((across ** 2).mean()):.4f}")
    sim, scale = similarity(res.est_aligned[:, :2], gt.poses[ig, :2])
    print(f"closed, similarity-aligned {sim:.4f} (scale {100 * (scale - 1):+.4f} %)")
    rel = se2.between(r.submap_poses[:-1], r.submap_poses[1:]).reshape(-1, 3)
    rel_true = se2.between(truth[:-1], truth[1:]).reshape(-1, 3)
    d = rel - rel_true
    d[:, 2] = se2.wrap(d[:, 2])
    print(f"consecutive submaps ({np.hypot(*rel_true[:, :2].T).mean():.2f} m apart): mean x {d[:, 0].mean():+.4f} "
          f"y {d[:, 1].mean():+.4f} m; RMS x {np.sqrt((d[:, 0] ** 2).mean()):.4f} y {np.sqrt((d[:, 1] ** 2).mean()):.4f} m "
          f"theta {np.degrees(np.sqrt((d[:, 2] ** 2).mean())):.3f} deg")
    n = nees(r, truth)
    print(f"NEES mean {n.mean:.2f} (95 % {n.mean_bounds[0]:.2f}-{n.mean_bounds[1]:.2f}), joint {n.joint:.1f} "
          f"({n.joint_bounds[0]:.1f}-{n.joint_bounds[1]:.1f})")
    lp = loop_precision_recall(r, truth)
    acc = lp.accepted
    print(f"loops {lp.counts}; accepted errors median {np.nanmedian(lp.trans_errors[acc]) if acc.any() else np.nan:.3f} m, "
          f"max {np.nanmax(lp.trans_errors[acc]) if acc.any() else np.nan:.3f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
