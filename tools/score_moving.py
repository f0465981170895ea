#!/usr/bin/env python3
"""Score a run's moving-object layer against a simulated run's truth (seed 001, Figure 3.25).

    python tools/score_moving.py SIMDIR RUNDIR [--baseline RUNDIR0] [--band 2] [--tol 0.1] [--json FILE]

SIMDIR is ``hslam sim ... --moving-objects -o SIMDIR`` (log.clf.gz, ground_truth.tum,
moving_objects.csv, world_segments.csv); RUNDIR is ``hslam run SIMDIR/log.clf.gz -o RUNDIR``
with the layer on (it reads RUNDIR/submaps/*.npz and trajectory.tum). Prints the precision
and recall of the cells marked moving (definitions in ``hslam.eval.moving``) and the aligned
ATE of RUNDIR and, with ``--baseline``, of a run without the layer.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hslam import se2  # noqa: E402
from hslam.config import load_config  # noqa: E402
from hslam.eval import moving as mv  # noqa: E402
from hslam.eval.metrics import align_se2, associate, ate  # noqa: E402
from hslam.io import open_log  # noqa: E402
from hslam.io.trajectory import read_tum  # noqa: E402
from hslam.mapping.dynamic import filtered_mosaic, moving_cells  # noqa: E402
from hslam.mapping.grid import OccupancyGrid  # noqa: E402
from hslam.preprocess import scan_points  # noqa: E402
from hslam.types import Trajectory  # noqa: E402


def load_submaps(rundir: Path, cfg) -> list[tuple[OccupancyGrid, np.ndarray]]:
    out = []
    for path in sorted((rundir / "submaps").glob("*.npz")):
        z = np.load(path)
        g = OccupancyGrid(cfg.grid, z["origin"], z["logodds"].shape)
        g.logodds[:] = z["logodds"]
        g.last_scan[z["observed"]] = 1
        g.moving = z["moving"] if "moving" in z.files else None
        out.append((g, z["T_world_submap"]))
    return out


def read_objects(path: Path) -> dict[float, np.ndarray]:
    """moving_objects.csv -> {stamp: rows [shape, x, y, theta, radius, length, width]}."""
    by_stamp: dict[float, list] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = [0.0 if r["shape"] == "circle" else 1.0, *(float(r[k]) for k in
                                                             ("x", "y", "theta", "radius", "length", "width"))]
            by_stamp.setdefault(round(float(r["stamp"]), 6), []).append(row)
    return {k: np.array(v) for k, v in by_stamp.items()}


def ate_of(rundir: Path, gt: Trajectory) -> float:
    return ate(read_tum(rundir / "trajectory.tum"), gt, align=True).rmse


def score_run(simdir: Path, rundir: Path, band: int = 2, tol: float = 0.1) -> dict:
    cfg = load_config(rundir / "config.yaml")
    pairs = load_submaps(rundir, cfg)
    grid = filtered_mosaic([g for g, _ in pairs], [T for _, T in pairs], cfg.grid, cfg.dynamic,
                           cfg.output.mosaic_resolution)
    est, gt = read_tum(rundir / "trajectory.tum"), read_tum(simdir / "ground_truth.tum")
    ie, ig = associate(est, gt)
    T_est_gt = se2.inverse(align_se2(est.poses[ie, :2], gt.poses[ig, :2]))
    objects = read_objects(simdir / "moving_objects.csv")
    region = np.zeros(grid.shape, dtype=bool)
    seen = np.zeros(grid.shape, dtype=bool)
    for k, scan in enumerate(open_log(simdir / "log.clf.gz").scans()):
        obj = objects.get(round(scan.stamp, 6))
        if obj is None:
            continue
        obj = mv.objects_to_frame(obj, T_est_gt)
        mv.rasterise_objects(grid, obj, tol, region)
        pts = se2.transform_points(est.poses[k], scan_points(scan, cfg.preprocess).hits)
        cells = grid.world_to_cell(pts[mv.inside_objects(pts, obj, tol)])
        cells = cells[grid.contains(cells)]
        seen[cells[:, 1], cells[:, 0]] = True
    seg = np.loadtxt(simdir / "world_segments.csv", delimiter=",", skiprows=1).reshape(-1, 4)
    seg = np.hstack([se2.transform_points(T_est_gt, seg[:, :2]), se2.transform_points(T_est_gt, seg[:, 2:])])
    result = mv.score(moving_cells(grid, cfg.dynamic), region, seen, mv.wall_band(grid, seg, band)).to_json()
    result["ate_rmse"] = ate_of(rundir, gt)
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("simdir", type=Path)
    ap.add_argument("rundir", type=Path)
    ap.add_argument("--baseline", type=Path, help="a run of the same log without the layer (for its ATE)")
    ap.add_argument("--band", type=int, default=2, help="cells near a static wall left out (default 2)")
    ap.add_argument("--tol", type=float, default=0.1, help="object footprints inflated by this (m)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    r = score_run(args.simdir, args.rundir, args.band, args.tol)
    if args.baseline:
        r["ate_rmse_baseline"] = ate_of(args.baseline, read_tum(args.simdir / "ground_truth.tum"))
    print(f"moving cells: precision {r['precision']:.3f} ({r['true_marked']}/{r['marked']}), "
          f"recall {r['recall']:.3f} ({r['seen_marked']}/{r['seen']}); ATE {r['ate_rmse']:.4f} m"
          + (f" (without the layer {r['ate_rmse_baseline']:.4f} m)" if args.baseline else ""))
    if args.json:
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
