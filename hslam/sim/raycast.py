"""2D ray casting against wall segments (through a uniform grid) and moving shapes.

Static walls are bucketed into a uniform grid; each beam walks the grid cells
it crosses in order (Amanatides & Woo 1987, "A Fast Voxel Traversal Algorithm
for Ray Tracing") and stops at the first cell whose segments give a hit before
the beam leaves that cell. Moving circles and box sides are few and are tested
against every beam. Ranges are true distances; ``inf`` means no hit within
``max_range``. Noise and the no-return value are the laser model's business
(``hslam.sim.scenario``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)
class SegmentGrid:
    """Segments bucketed by the cells their bounding boxes cover (CSR: ``start``/``items``)."""

    segments: np.ndarray  # (n, 4) [x0, y0, x1, y1]
    origin: tuple[float, float]
    cell: float
    shape: tuple[int, int]  # (ny, nx)
    start: np.ndarray     # (ny*nx + 1,) offsets into items, cell index iy*nx + ix
    items: np.ndarray     # segment indices

    @classmethod
    def build(cls, segments: np.ndarray, cell: float, pad: float) -> "SegmentGrid":
        """Grid over the segments' bounds plus ``pad`` (use the laser's max range, so a
        pose outside the grid is farther than ``pad`` from every wall)."""
        seg = np.asarray(segments, dtype=float).reshape(-1, 4)
        lo = seg.reshape(-1, 2).min(axis=0) - pad if len(seg) else np.zeros(2)
        hi = seg.reshape(-1, 2).max(axis=0) + pad if len(seg) else np.ones(2)
        nx, ny = (np.floor((hi - lo) / cell).astype(int) + 1).tolist()
        ix0 = np.floor((np.minimum(seg[:, 0], seg[:, 2]) - lo[0]) / cell).astype(int)
        ix1 = np.floor((np.maximum(seg[:, 0], seg[:, 2]) - lo[0]) / cell).astype(int)
        iy0 = np.floor((np.minimum(seg[:, 1], seg[:, 3]) - lo[1]) / cell).astype(int)
        iy1 = np.floor((np.maximum(seg[:, 1], seg[:, 3]) - lo[1]) / cell).astype(int)
        cells, owners = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
        for k in range(len(seg)):
            iy, ix = np.mgrid[iy0[k]:iy1[k] + 1, ix0[k]:ix1[k] + 1]
            cells.append((iy * nx + ix).ravel())
            owners.append(np.full(iy.size, k, dtype=np.int64))
        cells, owners = np.concatenate(cells), np.concatenate(owners)
        order = np.argsort(cells, kind="stable")
        start = np.zeros(nx * ny + 1, dtype=np.int64)
        np.add.at(start, cells + 1, 1)
        return cls(seg, (float(lo[0]), float(lo[1])), float(cell), (ny, nx), np.cumsum(start), owners[order])


@njit(cache=True)
def _ray_segment(ox, oy, dx, dy, x0, y0, x1, y1):
    """Distance along the unit ray (o, d) to segment (p0, p1), inf if it misses (cross-product form)."""
    ex, ey = x1 - x0, y1 - y0
    den = dx * ey - dy * ex
    if den == 0.0:
        return np.inf
    wx, wy = x0 - ox, y0 - oy
    t = (wx * ey - wy * ex) / den
    u = (wx * dy - wy * dx) / den
    if t <= 1e-9 or u < 0.0 or u > 1.0:
        return np.inf
    return t


@njit(cache=True)
def _cast_grid(ox, oy, angles, max_range, seg, gx0, gy0, cell, nx, ny, start, items, out):
    """Cell-walking ray cast (Amanatides & Woo 1987) of every beam into ``out``."""
    fx, fy = (ox - gx0) / cell, (oy - gy0) / cell
    for i in range(angles.shape[0]):
        out[i] = np.inf
        ix, iy = int(np.floor(fx)), int(np.floor(fy))
        if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
            continue
        dx, dy = np.cos(angles[i]), np.sin(angles[i])
        sx = 1 if dx > 0 else -1
        sy = 1 if dy > 0 else -1
        tdx = cell / abs(dx) if dx != 0.0 else np.inf
        tdy = cell / abs(dy) if dy != 0.0 else np.inf
        tmx = ((ix + 1 - fx) if dx > 0 else (fx - ix)) * tdx if dx != 0.0 else np.inf
        tmy = ((iy + 1 - fy) if dy > 0 else (fy - iy)) * tdy if dy != 0.0 else np.inf
        best = np.inf
        while True:
            c = iy * nx + ix
            for k in range(start[c], start[c + 1]):
                s = items[k]
                t = _ray_segment(ox, oy, dx, dy, seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3])
                best = min(best, t)
            t_exit = min(tmx, tmy)
            if best <= t_exit or t_exit > max_range:
                break
            if tmx < tmy:
                ix += sx
                tmx += tdx
            else:
                iy += sy
                tmy += tdy
            if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
                break
        out[i] = best if best <= max_range else np.inf


@njit(cache=True)
def _cast_shapes(ox, oy, angles, circles, segs, seg_owner, ranges, owner):
    """Bring each beam's range down to the nearest circle ``[x, y, r, id]`` or box side (owner id)."""
    for i in range(angles.shape[0]):
        dx, dy = np.cos(angles[i]), np.sin(angles[i])
        for k in range(circles.shape[0]):
            fx, fy = ox - circles[k, 0], oy - circles[k, 1]
            b = fx * dx + fy * dy
            disc = b * b - (fx * fx + fy * fy - circles[k, 2] ** 2)
            if disc >= 0.0:
                t = -b - np.sqrt(disc)
                if 1e-9 < t < ranges[i]:
                    ranges[i] = t
                    owner[i] = int(circles[k, 3])
        for k in range(segs.shape[0]):
            t = _ray_segment(ox, oy, dx, dy, segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3])
            if t < ranges[i]:
                ranges[i] = t
                owner[i] = seg_owner[k]


def cast(grid: SegmentGrid, pose, angles: np.ndarray, max_range: float,
         circles: np.ndarray | None = None, box_sides: np.ndarray | None = None,
         box_owner: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """True ranges from ``pose`` (laser at the pose) along ``angles`` (laser frame).

    ``circles`` rows are ``[x, y, radius, id]``, ``box_sides`` rows segments
    owned by ``box_owner`` ids. Returns ``(ranges, owner)``: ``inf`` where no
    hit within ``max_range``; ``owner`` is the moving object's id, -1 for a wall or none.
    """
    x, y, th = (float(v) for v in pose)
    world_angles = np.ascontiguousarray(np.asarray(angles, dtype=float) + th)
    ranges = np.empty(world_angles.shape[0])
    ny, nx = grid.shape
    _cast_grid(x, y, world_angles, float(max_range), grid.segments, grid.origin[0], grid.origin[1],
               grid.cell, nx, ny, grid.start, grid.items, ranges)
    owner = np.full(ranges.shape[0], -1, dtype=np.int64)
    circles = np.zeros((0, 4)) if circles is None else np.asarray(circles, dtype=float).reshape(-1, 4)
    box_sides = np.zeros((0, 4)) if box_sides is None else np.asarray(box_sides, dtype=float).reshape(-1, 4)
    box_owner = np.zeros(0, dtype=np.int64) if box_owner is None else np.asarray(box_owner, dtype=np.int64)
    if len(circles) or len(box_sides):
        _cast_shapes(x, y, world_angles, circles, box_sides, box_owner, ranges, owner)
        far = ranges > max_range
        ranges[far] = np.inf
        owner[far] = -1
    return ranges, owner
