"""The global mosaic: every submap's log-odds resampled into one world grid at
its (EKF) world pose. Raw scans are never re-inserted: the point of the
hierarchy is that the global map comes from the submaps.

Log-odds evidence (``l - l0``) of overlapping submaps is summed and clamped,
with nearest-cell lookup (each world cell centre is mapped into the submap).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import se2
from .grid import GridConfig, OccupancyGrid


def _footprint(grid: OccupancyGrid, T_world_submap) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, x1, y1 = grid.extent
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    w = se2.transform_points(T_world_submap, corners)
    return w.min(axis=0), w.max(axis=0)


def mosaic(submaps: list[tuple[OccupancyGrid, np.ndarray]], cfg: GridConfig,
           resolution: float | None = None, view=None) -> OccupancyGrid:
    """Blend ``(grid, T_world_submap)`` pairs into one world grid (of ``view(grid)``, default its log-odds)."""
    res = float(resolution or cfg.resolution)
    boxes = [_footprint(g, T) for g, T in submaps]
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    origin = np.floor(lo / res) * res
    shape = (int(np.ceil((hi[1] - origin[1]) / res)) + 1, int(np.ceil((hi[0] - origin[0]) / res)) + 1)
    out = OccupancyGrid(dataclasses.replace(cfg, resolution=res), origin, shape)
    acc = np.zeros(shape, dtype=np.float32)
    seen = np.zeros(shape, dtype=bool)
    for (g, T), (blo, bhi) in zip(submaps, boxes):
        _blend(acc, seen, out, g, np.asarray(T, float), blo, bhi, g.logodds if view is None else view(g))
    out.logodds[:] = np.clip(cfg.l0 + acc, cfg.l_min, cfg.l_max)
    out.last_scan[seen] = 1
    return out


def _blend(acc, seen, out: OccupancyGrid, g: OccupancyGrid, T, blo, bhi, values) -> None:
    """Add submap ``g`` (at world pose ``T``) into the accumulator, nearest cell."""
    (cx0, cy0), (cx1, cy1) = out.world_to_cell(blo)[0], out.world_to_cell(bhi)[0]
    cx0, cy0 = max(cx0, 0), max(cy0, 0)
    cx1, cy1 = min(cx1 + 1, out.shape[1]), min(cy1 + 1, out.shape[0])
    ix, iy = np.meshgrid(np.arange(cx0, cx1), np.arange(cy0, cy1))
    centres = out.origin + (np.stack([ix.ravel(), iy.ravel()], axis=1) + 0.5) * out.resolution
    local = se2.transform_points(se2.inverse(T), centres)
    cells = g.world_to_cell(local)
    inside = g.contains(cells)
    sx, sy = cells[inside, 0], cells[inside, 1]
    obs = g.last_scan[sy, sx] > 0
    ox, oy = ix.ravel()[inside][obs], iy.ravel()[inside][obs]
    acc[oy, ox] += values[sy[obs], sx[obs]] - np.float32(g.cfg.l0)
    seen[oy, ox] = True
