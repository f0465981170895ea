"""Scoring the moving-object layer against the simulator's truth (seed 001, Figure 3.25).

Everything happens on the cells of the estimate's (filtered) mosaic. The
simulator's objects and walls are moved into the estimate's world frame with
``T_est_gt`` (the inverse of the SE(2) alignment of the estimate to the truth,
``hslam.eval.metrics.align_se2``).

* *Moving region*: cells a moving object's footprint (inflated by ``tol``)
  covered at some scan.
* *Seen moving*: cells in which a laser return ended while it lay on an
  object (within ``tol`` of its footprint at that scan): the cells the layer
  could have marked. Interiors and far sides of objects are never seen, so
  recall is measured against these.
* *Wall band*: cells within ``band`` cells of a static wall; they are left out
  of both figures (neither stationary nor moving can be told there).

precision = |marked & region| / |marked|, recall = |near(marked) & seen| / |seen|,
both outside the wall band, where ``near`` grows the marked cells by ``reach``
cells (default 1: the mosaic resamples rotated submaps to the nearest cell and
the poses are off by about a cell, so an exact-cell recall measures aliasing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from .. import se2
from ..mapping.grid import OccupancyGrid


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
