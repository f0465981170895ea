"""Scoring the moving-object layer against the simulator's truth (Wang 2004, Figure 3.25).

Everything happens on the cells of the estimate's (filtered) mosaic. The
simulator's truth at scan ``k`` is moved into the estimate's world frame where
the estimate put that scan: by ``T_est_gt_k = T_est_k T_gt_k^-1`` (``align="scan"``,
the default), so the truth lies where the estimate's map holds what scan ``k``
saw. ``align="global"`` moves all of it by one ``T_est_gt`` (the inverse of the
SE(2) alignment of the whole estimate to the truth, ``hslam.eval.metrics.align_se2``);
that judges the map's pose error, not the layer, once the estimate is off by
more than ``tol`` somewhere (the simulated city, ATE 0.41 m: the aligned scan
positions are 0.35 m off at the median, 1.17 m at most, so a car marked where the
map holds it lay outside its own footprint and the wall band missed the map's walls).

* *Moving region*: cells a moving object's footprint (inflated by ``tol``)
  covered at some scan.
* *Seen moving*: cells in which a laser return ended while it lay on an
  object (within ``tol`` of its footprint at that scan): the cells the layer
  could have marked. Interiors and far sides of objects are never seen, so
  recall is measured against these.
* *Wall band*: cells within ``band`` cells of a static wall; they are left out
  of both figures (neither stationary nor moving can be told there). With
  ``align="scan"`` the walls are where the estimate's map holds them: its
  confidently occupied cells (``dynamic.occupied_above``; moving cells are not,
  so a wall marked moving is judged). Walls placed per scan would be the
  returns themselves and hide every static return the layer marks; the truth's
  segments moved by one ``T_est_gt`` (``align="global"``) miss the walls of a map
  off by more than the band.

precision = |marked & region| / |marked|, recall = |near(marked) & seen| / |seen|,
both outside the wall band, where ``near`` grows the marked cells by ``reach``
cells (default 1: the mosaic resamples rotated submaps to the nearest cell and
the poses are off by about a cell, so an exact-cell recall measures aliasing).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_dilation

from .. import se2
from ..config import load_config
from ..io import open_log
from ..io.submaps import SubmapFile, read_submaps
from ..io.trajectory import read_tum
from ..mapping.dynamic import filtered_mosaic, moving_cells
from ..mapping.grid import GridConfig, OccupancyGrid
from ..preprocess import scan_points
from ..types import Trajectory
from .metrics import align_se2, associate, ate


@dataclass(frozen=True)
class MovingScore:
    precision: float
    recall: float
    marked: int       # cells marked moving, outside the wall band
    true_marked: int  # ... of which inside the moving region
    seen: int         # seen-moving cells outside the wall band
    seen_marked: int  # ... of which marked

    def to_json(self) -> dict:
        return dict(self.__dict__)


def inside_objects(points: np.ndarray, objects: np.ndarray, tol: float) -> np.ndarray:
    """Which world ``points`` (n, 2) lie within ``tol`` of an object.

    ``objects`` rows: ``[shape (0 circle, 1 box), x, y, theta, radius, length, width]``.
    """
    hit = np.zeros(len(points), dtype=bool)
    for shape, x, y, th, r, length, width in objects:
        d = points - (x, y)
        if shape == 0:
            hit |= np.hypot(d[:, 0], d[:, 1]) <= r + tol
        else:
            c, s = np.cos(th), np.sin(th)
            u, v = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
            hit |= (np.abs(u) <= length / 2 + tol) & (np.abs(v) <= width / 2 + tol)
    return hit


def objects_to_frame(objects: np.ndarray, T_est_gt) -> np.ndarray:
    """Object rows (see :func:`inside_objects`) moved by ``T_est_gt``."""
    out = objects.copy()
    out[:, 1:4] = se2.compose(T_est_gt, objects[:, 1:4]).reshape(-1, 3)
    return out


def rasterise_objects(grid: OccupancyGrid, objects: np.ndarray, tol: float, into: np.ndarray) -> None:
    """Set ``into[iy, ix]`` for every cell whose centre lies within ``tol`` of an object."""
    ny, nx = grid.shape
    for row in objects:
        reach = max(row[4], np.hypot(row[5], row[6]) / 2) + tol
        (x0, y0), (x1, y1) = grid.world_to_cell(row[1:3] - reach)[0], grid.world_to_cell(row[1:3] + reach)[0]
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1 + 1, nx), min(y1 + 1, ny)
        if x0 >= x1 or y0 >= y1:
            continue
        ix, iy = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1))
        cells = np.stack([ix.ravel(), iy.ravel()], axis=1)
        inside = inside_objects(grid.cell_to_world(cells), row[None], tol)
        into[cells[inside, 1], cells[inside, 0]] = True


def wall_band(grid: OccupancyGrid, segments: np.ndarray, band: int) -> np.ndarray:
    """Cells within ``band`` cells of a wall segment ``[x0, y0, x1, y1]`` (in the grid's frame)."""
    mask = np.zeros(grid.shape, dtype=bool)
    for x0, y0, x1, y1 in segments:
        n = int(np.ceil(np.hypot(x1 - x0, y1 - y0) / (grid.resolution / 4))) + 1
        t = np.linspace(0.0, 1.0, n)[:, None]
        cells = grid.world_to_cell((1 - t) * [x0, y0] + t * [x1, y1])
        cells = cells[grid.contains(cells)]
        mask[cells[:, 1], cells[:, 0]] = True
    return binary_dilation(mask, np.ones((3, 3), bool), iterations=band) if band > 0 else mask


def score(marked: np.ndarray, region: np.ndarray, seen: np.ndarray, band: np.ndarray,
          reach: int = 1) -> MovingScore:
    """Precision and recall of ``marked`` cells (see the module docstring)."""
    m, s = marked & ~band, seen & ~band
    near = binary_dilation(marked, np.ones((3, 3), bool), iterations=reach) if reach > 0 else marked
    tm, sm = int((m & region).sum()), int((s & near).sum())
    return MovingScore(precision=tm / m.sum() if m.any() else float("nan"),
                       recall=sm / s.sum() if s.any() else float("nan"),
                       marked=int(m.sum()), true_marked=tm, seen=int(s.sum()), seen_marked=sm)


# --- a run against its simulation (tools/score_moving.py) -----------------------------------------

def submap_grid(submap: SubmapFile, cfg: GridConfig) -> OccupancyGrid:
    """The grid a submap file describes (every observed cell counts as seen by one scan)."""
    g = OccupancyGrid(cfg, submap.origin, submap.logodds.shape)
    g.logodds[:] = submap.logodds
    g.last_scan[submap.observed] = 1
    g.moving = submap.moving
    return g


def run_mosaic(rundir, cfg) -> OccupancyGrid:
    """The filtered mosaic (stationary views, moving evidence) of the submap files of the run in ``rundir``,
    as ``map_moving.png`` draws it; ``cfg`` the run's config."""
    submaps = read_submaps(rundir)
    return filtered_mosaic([submap_grid(m, cfg.grid) for m in submaps], [m.T_world_submap for m in submaps],
                           cfg.grid, cfg.dynamic, cfg.output.mosaic_resolution)


def read_objects(path) -> dict[float, np.ndarray]:
    """The simulator's ``moving_objects.csv`` -> ``{stamp (6 decimals): rows}``, rows as in
    :func:`inside_objects`."""
    by_stamp: dict[float, list] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = [0.0 if r["shape"] == "circle" else 1.0, *(float(r[k]) for k in
                                                             ("x", "y", "theta", "radius", "length", "width"))]
            by_stamp.setdefault(round(float(r["stamp"]), 6), []).append(row)
    return {k: np.array(v) for k, v in by_stamp.items()}


def ate_of(rundir, gt: Trajectory) -> float:
    """Aligned ATE RMSE of a run's ``trajectory.tum`` against ``gt``."""
    return ate(read_tum(Path(rundir) / "trajectory.tum"), gt, align=True).rmse


def truth_masks(grid: OccupancyGrid, scans, est_poses, gt_poses, objects, segments, tol: float = 0.1,
                band: int = 2, align: str = "scan", occupied_above: float = 0.8
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``(region, seen, wall band)`` masks on ``grid`` (see the module docstring).

    ``scans``: laser-frame returns ``(n, 2)`` of each scan, seen from ``est_poses[k]`` (estimate, world frame)
    and truly from ``gt_poses[k]``; ``objects[k]``: its object rows (:func:`inside_objects`) or None;
    ``segments``: the simulator's walls ``[x0, y0, x1, y1]`` (used by ``align="global"`` only); with
    ``align="scan"`` the walls are ``grid``'s cells above ``occupied_above``.
    """
    if align not in ("scan", "global"):
        raise ValueError(f"align must be 'scan' or 'global', got {align!r}")
    est_poses, gt_poses = np.asarray(est_poses, float), np.asarray(gt_poses, float)
    T_est_gt = se2.inverse(align_se2(est_poses[:, :2], gt_poses[:, :2]))
    region, seen = np.zeros(grid.shape, dtype=bool), np.zeros(grid.shape, dtype=bool)
    for hits, T_est, T_gt, obj in zip(scans, est_poses, gt_poses, objects):
        pts = se2.transform_points(T_est, hits)
        on = np.zeros(len(pts), dtype=bool)
        if obj is not None:
            obj = objects_to_frame(obj, se2.compose(T_est, se2.inverse(T_gt)) if align == "scan" else T_est_gt)
            rasterise_objects(grid, obj, tol, region)
            on = inside_objects(pts, obj, tol)
        cells = grid.world_to_cell(pts[on])
        cells = cells[grid.contains(cells)]
        seen[cells[:, 1], cells[:, 0]] = True
    if align == "global":
        seg = np.asarray(segments, float).reshape(-1, 4)
        return region, seen, wall_band(grid, np.hstack([se2.transform_points(T_est_gt, seg[:, :2]),
                                                        se2.transform_points(T_est_gt, seg[:, 2:])]), band)
    walls = grid.logodds > occupied_above
    return region, seen, binary_dilation(walls, np.ones((3, 3), bool), iterations=band) if band > 0 else walls


def score_run(simdir, rundir, band: int = 2, tol: float = 0.1, align: str = "scan") -> dict:
    """:func:`score` of the run in ``rundir`` (``hslam run`` with the moving-object layer and its submap
    files) against the simulation in ``simdir`` (``hslam sim ... --moving-objects``), with its aligned
    ATE (``ate_rmse``): the filtered mosaic of the run's submaps, the truth moved into the estimate's frame
    (``align``, see the module docstring)."""
    simdir, rundir = Path(simdir), Path(rundir)
    cfg = load_config(rundir / "config.yaml")
    grid = run_mosaic(rundir, cfg)
    est, gt = read_tum(rundir / "trajectory.tum"), read_tum(simdir / "ground_truth.tum")
    ie, ig = associate(est, gt)
    objects = read_objects(simdir / "moving_objects.csv")
    scans = list(open_log(simdir / "log.clf.gz").scans())
    at = {round(float(t), 6): k for k, t in enumerate(est.stamps)}
    ks = [at.get(round(s.stamp, 6)) for s in scans]  # the estimate's pose of each scan
    gt_of = dict(zip(ie.tolist(), ig.tolist()))
    keep = [n for n, k in enumerate(ks) if k in gt_of]  # scans with an estimate and a truth
    seg = np.loadtxt(simdir / "world_segments.csv", delimiter=",", skiprows=1).reshape(-1, 4)
    region, seen, walls = truth_masks(
        grid, (scan_points(scans[n], cfg.preprocess).hits for n in keep), est.poses[[ks[n] for n in keep]],
        gt.poses[[gt_of[ks[n]] for n in keep]], (objects.get(round(scans[n].stamp, 6)) for n in keep), seg,
        tol, band, align, cfg.dynamic.occupied_above)
    result = score(moving_cells(grid, cfg.dynamic), region, seen, walls).to_json()
    result["ate_rmse"] = ate_of(rundir, gt)
    result["align"] = align
    return result
