"""The global mosaic: every submap's log-odds resampled into one world grid at
its (EKF) world pose. Raw scans are never re-inserted: the point of the
hierarchy is that the global map comes from the submaps.

Log-odds evidence (``l - l0``) of overlapping submaps is summed and clamped,
with nearest-cell lookup (each world cell centre is mapped into the submap).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

from .. import se2
from .grid import GridConfig, OccupancyGrid, check_grid_memory, world_corners


def _footprint(extent, T_world_submap) -> tuple[np.ndarray, np.ndarray]:
    """The world bounding box ``(lo, hi)`` of a submap's extent at ``T_world_submap``."""
    w = world_corners(extent, T_world_submap)
    return w.min(axis=0), w.max(axis=0)


def mosaic(grids: Sequence[OccupancyGrid], poses, cfg: GridConfig,
           resolution: float | None = None, view=None, extents=None) -> OccupancyGrid:
    """Blend ``grids[k]`` at world poses ``poses[k]`` into one world grid (of ``view(grid)``,
    default its log-odds).

    ``grids`` is indexed one grid at a time, so a lazily loading sequence (the
    ``SubmapStore``) keeps one submap in memory; ``extents`` (each grid's
    ``extent``) spares loading every grid once more just to size the mosaic.
    """
    return mosaics(grids, [poses], cfg, resolution, view, extents)[0]


def mosaics(grids: Sequence[OccupancyGrid], pose_sets, cfg: GridConfig | Sequence[GridConfig],
            resolution: float | None = None, view=None, extents=None, visit=None) -> list[OccupancyGrid]:
    """:func:`mosaic` of the same grids at each of several pose sets (``pose_sets[m][k]`` places
    ``grids[k]`` in mosaic ``m``), every grid loaded once for all of them; ``visit(k, grid)``, when
    given, is called with each grid as it is loaded (the outputs write the submap files there).

    ``view`` and ``cfg`` are one for all mosaics, or a sequence with one per pose set (the moving-object
    layer blends a stationary view and a moving one in the same pass, ``hslam.mapping.dynamic``); a view
    that several mosaics share is computed once per grid."""
    res = float(resolution or (cfg if isinstance(cfg, GridConfig) else cfg[0]).resolution)
    pose_sets = [np.asarray(p, float).reshape(-1, 3) for p in pose_sets]
    views = list(view) if isinstance(view, (list, tuple)) else [view] * len(pose_sets)
    cfgs = [cfg] * len(pose_sets) if isinstance(cfg, GridConfig) else list(cfg)
    if not len(views) == len(cfgs) == len(pose_sets):
        raise ValueError(f"mosaics: {len(pose_sets)} pose sets, {len(views)} views, {len(cfgs)} configs")
    if extents is None:
        extents = [grids[k].extent for k in range(len(grids))]
    plans = []
    for poses, c in zip(pose_sets, cfgs):
        boxes = [_footprint(e, T) for e, T in zip(extents, poses)]
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        origin = np.floor(lo / res) * res
        shape = (int(np.ceil((hi[1] - origin[1]) / res)) + 1, int(np.ceil((hi[0] - origin[0]) / res)) + 1)
        # the grid's own arrays accumulate: the sums of ``values - l0`` in its log-odds (offset and clamped
        # at the end), the cells seen in its last_scan -- no second grid-sized array per mosaic
        check_grid_memory(shape[1] * res, shape[0] * res, res, "mosaic", "raise output.mosaic_resolution")
        out = OccupancyGrid.from_arrays(dataclasses.replace(c, resolution=res), origin,
                                        np.zeros(shape, dtype=np.float32), np.zeros(shape, dtype=np.int32))
        plans.append((poses, boxes, out, out.logodds, out.last_scan))
    # one thread per mosaic: the kernel releases the GIL, and each mosaic's sums keep their order, so the
    # result is the same to the bit as one after the other
    pool = ThreadPoolExecutor(max_workers=len(plans) - 1, thread_name_prefix="hslam-mosaic") if len(plans) > 1 else None
    try:
        for k in range(len(extents)):
            g = grids[k]
            if visit is not None:
                visit(k, g)
            values = {}
            for v in views:
                if id(v) not in values:
                    values[id(v)] = g.logodds if v is None else v(g)
            jobs = [pool.submit(_blend, acc, seen, out, g, poses[k], *boxes[k], values[id(v)])
                    for (poses, boxes, out, acc, seen), v in zip(plans[1:], views[1:])]  # none without a pool
            poses, boxes, out, acc, seen = plans[0]
            _blend(acc, seen, out, g, poses[k], *boxes[k], values[id(views[0])])
            for job in jobs:
                job.result()
    finally:
        if pool is not None:
            pool.shutdown(wait=True)
    for (_, _, out, acc, _), c in zip(plans, cfgs):
        np.add(acc, np.float32(c.l0), out=acc)
        np.clip(acc, c.l_min, c.l_max, out=acc)
    return [plan[2] for plan in plans]


def _blend(acc, seen, out: OccupancyGrid, g: OccupancyGrid, T, blo, bhi, values) -> None:
    """Add submap ``g`` (at world pose ``T``) into the accumulator, nearest cell (:func:`_blend_kernel`)."""
    (cx0, cy0), (cx1, cy1) = out.world_to_cell(blo)[0], out.world_to_cell(bhi)[0]
    cx0, cy0 = max(cx0, 0), max(cy0, 0)
    cx1, cy1 = min(cx1 + 1, out.shape[1]), min(cy1 + 1, out.shape[0])
    T_submap_world = se2.inverse(T)
    c, s = np.cos(T_submap_world[2]), np.sin(T_submap_world[2])
    _blend_kernel(acc, seen, int(cx0), int(cy0), int(cx1), int(cy1), float(out.origin[0]), float(out.origin[1]),
                  out.resolution, float(T_submap_world[0]), float(T_submap_world[1]), float(c), float(s),
                  float(g.origin[0]), float(g.origin[1]), g.resolution, g.last_scan, np.ascontiguousarray(values),
                  np.float32(g.cfg.l0))


@njit(cache=True, nogil=True)
def _blend_kernel(acc, seen, cx0, cy0, cx1, cy1, ox, oy, res, tx, ty, c, s, gx, gy, gres, last_scan, values, l0):
    """For every mosaic cell ``[cx0, cx1) x [cy0, cy1)``: map its centre into the submap
    (``T_submap_world = (tx, ty, atan2(s, c))``), and where that submap cell was observed add
    ``values - l0`` to ``acc`` and set ``seen`` to 1. The arithmetic is :func:`_blend_reference`'s,
    operation for operation, so the mosaic is the same to the bit."""
    h, w = values.shape
    for iy in range(cy0, cy1):
        wy = oy + (iy + 0.5) * res
        for ix in range(cx0, cx1):
            wx = ox + (ix + 0.5) * res
            sx = math.floor(((tx + c * wx - s * wy) - gx) / gres)
            sy = math.floor(((ty + s * wx + c * wy) - gy) / gres)
            if 0 <= sx < w and 0 <= sy < h and last_scan[sy, sx] > 0:
                acc[iy, ix] += values[sy, sx] - l0
                seen[iy, ix] = 1


def _blend_reference(acc, seen, out: OccupancyGrid, g: OccupancyGrid, T, blo, bhi, values, rows: int = 256) -> None:
    """Plain-NumPy twin of :func:`_blend`, a band of ``rows`` mosaic rows at a time (for tests)."""
    (cx0, cy0), (cx1, cy1) = out.world_to_cell(blo)[0], out.world_to_cell(bhi)[0]
    cx0, cy0 = max(cx0, 0), max(cy0, 0)
    cx1, cy1 = min(cx1 + 1, out.shape[1]), min(cy1 + 1, out.shape[0])
    T_submap_world = se2.inverse(T)
    l0 = np.float32(g.cfg.l0)
    for y0 in range(cy0, cy1, rows):
        ix, iy = np.meshgrid(np.arange(cx0, cx1), np.arange(y0, min(y0 + rows, cy1)))
        ix, iy = ix.ravel(), iy.ravel()
        centres = out.origin + (np.stack([ix, iy], axis=1) + 0.5) * out.resolution
        cells = g.world_to_cell(se2.transform_points(T_submap_world, centres))
        inside = g.contains(cells)
        sx, sy = cells[inside, 0], cells[inside, 1]
        obs = g.last_scan[sy, sx] > 0
        ox, oy = ix[inside][obs], iy[inside][obs]
        acc[oy, ox] += values[sy[obs], sx[obs]] - l0
        seen[oy, ox] = 1
