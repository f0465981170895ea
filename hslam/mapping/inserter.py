"""Insert a scan into a log-odds grid by integer ray casting (Wang 2004, eqs. 3.12-3.13, after Elfes).

Each beam runs from the laser's cell to its end cell along the cells of
Bresenham's line (Bresenham 1965), in its closed form: with major axis ``u``
(``|du| >= |dv|``) the ``k``-th cell, ``k = 0..|du|``, is

    u = u0 + k * sign(du),   v = v0 + sign(dv) * floor((2 k |dv| + |du|) / (2 |du|))

i.e. the minor offset ``k |dv| / |du|`` rounded half up. The kernel walks it
with an integer error term; the NumPy reference evaluates the closed form.

Update rule within one scan (each cell changes at most once per scan):

1. the end cell of every real return gets ``l_hit - l0`` (once, however many
   returns end in it);
2. every other cell a beam crosses gets ``l_miss - l0`` (once, however many
   beams cross it): the cells of a hit beam up to ``hit_margin`` before its
   end cell, and all cells of a miss beam up to and including its cap cell.

``hit_margin`` is the near half of the obstacle thickness of the inverse
sensor model (Thrun, Burgard and Fox 2005, table 9.2: cells within alpha / 2
of the measured range are not free). Without it a surface seen through range
noise erodes from the viewer's side only: a return that lands behind the
surface frees the cells in front of it, while nothing frees the cells behind
it, so the occupied band sits behind the surface and a matcher that fits
scans into it places a robot looking ahead too far forward (measured: sim
corridor submaps 0.22 % too long, 0.09 % with a 0.1 m margin). On a ray the
margin is counted along the major axis: ``ceil(margin / resolution * du / |(du, dv)|)`` cells.

So a hit wins over free inside one scan: a cell some return ends in is never
freed by the same scan's other beams. Every result is clamped to
``[l_min, l_max]``. Cells outside a fixed-extent grid are skipped (the beam is
clipped); a growable grid first grows to hold the whole scan.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..se2 import transform_points
from .grid import OccupancyGrid


@njit(cache=True)
def _kernel(logodds, moving, last_scan, stamp, sx, sy, ends, n_hits, d_hit, d_miss, l_min, l_max, dyn, margin):
    """Cast rays from cell ``(sx, sy)`` to ``ends`` (k, 2) cells; the first ``n_hits`` are returns,
    whose last ``margin`` cells (a float, along the ray) before the end are not freed.

    The deltas and clamps are float64 so that a float32 cell is updated in
    float64 and rounded once, with JIT or without (NumPy would add in float32).
    ``moving`` is None (no moving-object layer: that branch is compiled out)
    or the flattened layer, updated by the rule of ``hslam.mapping.dynamic`` with
    ``dyn = (free_below, occupied_above, moving_max)``.
    Returns the box ``(x0, y0, x1, y1)`` (half-open, clipped to the grid) of the start and end cells: every
    cell of every ray lies in it.
    """
    ny, nx = logodds.shape
    lo = logodds.reshape(-1)
    mv = moving
    seen = last_scan.reshape(-1)
    if mv is not None:  # moved in: decided on the grid before this scan, then the updates
        inward = np.zeros(n_hits, np.bool_)
        for k in range(n_hits):
            ex, ey = ends[k, 0], ends[k, 1]
            radius = dyn[3] + dyn[4] * math.sqrt(float((ex - sx) ** 2 + (ey - sy) ** 2))
            inward[k] = _moved_in(lo, nx, ny, ex, ey, dyn[0], radius, dyn[5])
    for k in range(n_hits):
        ex, ey = ends[k, 0], ends[k, 1]
        i = ey * nx + ex
        if 0 <= ex < nx and 0 <= ey < ny and seen[i] != stamp:
            seen[i] = stamp
            if mv is not None:
                _moving_hit(lo, mv, i, inward[k], dyn)
            lo[i] = min(l_max, max(l_min, lo[i] + d_hit))
    start_inside = 0 <= sx < nx and 0 <= sy < ny
    x0, y0, x1, y1 = sx, sy, sx, sy
    for k in range(ends.shape[0]):
        ex, ey = ends[k, 0], ends[k, 1]
        x0, y0, x1, y1 = min(x0, ex), min(y0, ey), max(x1, ex), max(y1, ey)
        dx, dy = ex - sx, ey - sy
        adx, ady = abs(dx), abs(dy)
        stx, sty = (1 if dx > 0 else -1), (nx if dy > 0 else -nx)
        if adx >= ady:
            du, dv, step_u, step_v = adx, ady, stx, sty
        else:
            du, dv, step_u, step_v = ady, adx, sty, stx
        steps = du if k >= n_hits else du - 1 - _margin_steps(du, dv, margin)  # a miss frees its cap cell
        # moved out only up to here: a return's last dyn[3] cells (registration noise) are too near its surface
        out_last = steps if mv is None or k >= n_hits else steps - _margin_steps(du, dv, dyn[3])
        if start_inside and 0 <= ex < nx and 0 <= ey < ny:
            _free_ray(lo, mv, seen, stamp, sy * nx + sx, du, dv, step_u, step_v, steps, out_last, d_miss, l_min,
                      l_max, dyn)
        else:
            _free_ray_clipped(lo, mv, seen, stamp, sx, sy, nx, ny, adx >= ady, stx, 1 if dy > 0 else -1,
                              du, dv, steps, out_last, d_miss, l_min, l_max, dyn)
    return max(x0, 0), max(y0, 0), min(x1 + 1, nx), min(y1 + 1, ny)


@njit(cache=True, inline="always")
def _margin_steps(du, dv, margin):
    """Major-axis steps of a ray ``(du, dv)`` cells long that cover ``margin`` cells of its length."""
    if margin <= 0.0 or du == 0:
        return 0
    return int(math.ceil(margin * du / math.sqrt(du * du + dv * dv) - 1e-9))


@njit(cache=True)
def _moved_in(lo, nx, ny, ex, ey, free_below, radius, l0):
    """Whether a return ending in cell ``(ex, ey)`` moved in: the cell is confidently free (log-odds below
    ``free_below``) and no cell within ``radius`` cells of it (a disc, all in the grid) holds occupancy evidence
    (log-odds above ``l0``), so the return is not a surface displaced by registration noise."""
    if not (0 <= ex < nx and 0 <= ey < ny) or lo[ey * nx + ex] >= free_below:
        return False
    r = int(math.floor(radius))
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dx * dx + dy * dy > radius * radius:
                continue
            x, y = ex + dx, ey + dy
            if not (0 <= x < nx and 0 <= y < ny) or lo[y * nx + x] > l0:
                return False
    return True


@njit(cache=True, inline="always")
def _moving_hit(lo, mv, i, inward, dyn):
    """A return ends in cell ``i``: moved in (``inward``, decided by :func:`_moved_in`), or fading moving
    evidence where the cell is confidently occupied."""
    if inward:
        mv[i] = min(mv[i] + 1.0, dyn[2])
    elif lo[i] > dyn[1]:
        mv[i] = max(mv[i] - 1.0, 0.0)


@njit(cache=True, inline="always")
def _free_ray(lo, mv, seen, stamp, i, du, dv, step_u, step_v, steps, out_last, d_miss, l_min, l_max, dyn):
    """Bresenham walk over flat cell indices; both ends inside the grid, so every cell is.

    The per-cell update is written out here, not called: numba does not
    reduce an inlined call taking ``mv`` to plain loads and stores (it ran 4x slower).
    """
    err = du
    for j in range(steps + 1):
        if seen[i] != stamp:
            seen[i] = stamp
            l = lo[i]
            if mv is not None and l > dyn[1] and j <= out_last:  # moved out (hslam.mapping.dynamic)
                mv[i] = min(mv[i] + 1.0, dyn[2])
            lo[i] = min(l_max, max(l_min, l + d_miss))
        err += 2 * dv
        i += step_u
        if err >= 2 * du:
            err -= 2 * du
            i += step_v


@njit(cache=True)
def _free_ray_clipped(lo, mv, seen, stamp, x, y, nx, ny, x_major, stx, sty, du, dv, steps, out_last, d_miss, l_min,
                      l_max, dyn):
    """The same walk in ``(x, y)`` with a bounds check per cell, for rays leaving a fixed grid."""
    err = du
    for j in range(steps + 1):
        i = y * nx + x
        if 0 <= x < nx and 0 <= y < ny and seen[i] != stamp:
            seen[i] = stamp
            l = lo[i]
            if mv is not None and l > dyn[1] and j <= out_last:  # moved out
                mv[i] = min(mv[i] + 1.0, dyn[2])
            lo[i] = min(l_max, max(l_min, l + d_miss))
        err += 2 * dv
        bump = err >= 2 * du
        if bump:
            err -= 2 * du
        if x_major:
            x += stx
            y += sty if bump else 0
        else:
            y += sty
            x += stx if bump else 0


@njit(cache=True)
def _end_cells(x, y, c, s, hits, misses, x0, y0, res):
    """Cells ``(ix, iy)`` (int64) of laser-frame ``hits`` then ``misses`` seen from pose ``(x, y)`` with
    heading cosine and sine ``(c, s)``: ``transform_points`` then ``world_to_cell``, operation for operation."""
    nh = hits.shape[0]
    out = np.empty((nh + misses.shape[0], 2), np.int64)
    for k in range(out.shape[0]):
        if k < nh:
            px, py = hits[k, 0], hits[k, 1]
        else:
            px, py = misses[k - nh, 0], misses[k - nh, 1]
        out[k, 0] = math.floor(((x + c * px - s * py) - x0) / res)
        out[k, 1] = math.floor(((y + s * px + c * py) - y0) / res)
    return out


def _prepare(grid: OccupancyGrid, T_grid_laser, hits, misses):
    """World points -> (laser cell, stacked end cells, number of hits); grows a growable grid.
    A fixed grid's cells come from one kernel (``_end_cells``), a growable one's from NumPy."""
    hits = np.asarray(hits, dtype=float).reshape(-1, 2)
    misses = np.asarray(misses, dtype=float).reshape(-1, 2)
    if grid.growable:
        return _prepare_numpy(grid, T_grid_laser, hits, misses)
    x, y, theta = (float(v) for v in np.asarray(T_grid_laser, dtype=float))
    ox, oy, res = float(grid.origin[0]), float(grid.origin[1]), grid.resolution
    ends = _end_cells(x, y, float(np.cos(theta)), float(np.sin(theta)), hits, misses, ox, oy, res)
    start = np.array([math.floor((x - ox) / res), math.floor((y - oy) / res)], dtype=np.int64)
    return start, ends, hits.shape[0]


def _prepare_numpy(grid: OccupancyGrid, T_grid_laser, hits, misses):
    """:func:`_prepare` in NumPy: ``transform_points`` and ``world_to_cell`` (after growing the grid)."""
    hits_g = transform_points(T_grid_laser, hits)
    misses_g = transform_points(T_grid_laser, misses)
    pts = np.concatenate([hits_g, misses_g, np.asarray(T_grid_laser, dtype=float)[None, :2]])
    if grid.growable:
        grid.grow_to(pts.min(axis=0), pts.max(axis=0))
    cells = grid.world_to_cell(pts)
    return cells[-1], np.ascontiguousarray(cells[:-1]), hits_g.shape[0]


def insert_scan(grid: OccupancyGrid, T_grid_laser, hits, misses, dynamic=None) -> tuple[int, int, int, int]:
    """Insert laser-frame ``hits`` (n, 2) and ``misses`` (m, 2) seen from pose ``T_grid_laser``; returns the box
    ``(ix0, iy0, ix1, iy1)`` of cells (half-open, inside the grid after it, empty when ``ix1 <= ix0`` or
    ``iy1 <= iy0``) outside which no cell of the grid changed.

    ``dynamic`` (a ``hslam.mapping.dynamic.DynamicConfig``, or None) also
    updates the grid's moving-object layer ``grid.moving``, created on first use.
    """
    start, ends, n_hits = _prepare(grid, T_grid_laser, hits, misses)
    grid.scans_inserted += 1
    cfg = grid.cfg
    moving, dyn = _moving_layer(grid, dynamic)
    deltas = (np.float64(v) for v in (cfg.l_hit - cfg.l0, cfg.l_miss - cfg.l0, cfg.l_min, cfg.l_max))
    return _kernel(grid.logodds, moving, grid.last_scan, np.int32(grid.scans_inserted), int(start[0]), int(start[1]),
                   ends, n_hits, *deltas, dyn, np.float64(cfg.hit_margin / grid.resolution))


def _moving_layer(grid: OccupancyGrid, dynamic):
    """``(grid.moving or None, (free_below, occupied_above, moving_max, noise_radius in cells, tan noise_angle,
    l0))`` for the kernel."""
    if dynamic is None:
        return None, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if grid.moving is None:
        grid.moving = np.zeros(grid.shape, dtype=np.float32)
    return grid.moving.reshape(-1), (float(dynamic.free_below), float(dynamic.occupied_above),
                                     float(dynamic.moving_max), float(dynamic.noise_radius / grid.resolution),
                                     math.tan(math.radians(dynamic.noise_angle_deg)), float(grid.cfg.l0))


def bresenham_cells(start, ends, steps: bool = False):
    """Closed-form Bresenham cells of rays ``start -> ends[k]``: ``(cells (N, 2), ray index (N,))``,
    and with ``steps`` the major-axis step of each cell and each ray's ``(du, dv)`` as well.

    Every ray includes both its start and its end cell.
    """
    ends = np.asarray(ends, dtype=np.int64).reshape(-1, 2)
    d = ends - np.asarray(start, dtype=np.int64)
    ad = np.abs(d)
    x_major = ad[:, 0] >= ad[:, 1]
    du = np.where(x_major, ad[:, 0], ad[:, 1])
    dv = np.where(x_major, ad[:, 1], ad[:, 0])
    ray = np.repeat(np.arange(ends.shape[0]), du + 1)
    k = np.arange(ray.size) - np.repeat(np.cumsum(du + 1) - (du + 1), du + 1)
    off = (2 * k * dv[ray] + du[ray]) // np.maximum(2 * du[ray], 1)
    sgn = np.where(d > 0, 1, -1)
    xm = x_major[ray]
    cx = start[0] + sgn[ray, 0] * np.where(xm, k, off)
    cy = start[1] + sgn[ray, 1] * np.where(xm, off, k)
    if steps:
        return np.stack([cx, cy], axis=1), ray, k, np.stack([du, dv], axis=1)
    return np.stack([cx, cy], axis=1), ray


def insert_scan_reference(grid: OccupancyGrid, T_grid_laser, hits, misses, dynamic=None) -> None:
    """Plain-NumPy twin of :func:`insert_scan` (same cells, same rule), for tests."""
    start, ends, n_hits = _prepare(grid, T_grid_laser, hits, misses)
    grid.scans_inserted += 1
    cfg = grid.cfg
    moving, (free_below, occupied_above, m_max, noise, noise_tan, l0) = _moving_layer(grid, dynamic)
    cells, ray, k, dudv = bresenham_cells(start, ends, steps=True)
    skip = _margin_steps_reference(dudv, cfg.hit_margin / grid.resolution)
    steps = np.where(np.arange(ends.shape[0]) < n_hits, dudv[:, 0] - 1 - skip, dudv[:, 0])  # the last freed step
    out_last = np.where(np.arange(ends.shape[0]) < n_hits, steps - _margin_steps_reference(dudv, noise), steps)
    freed = k <= steps[ray]
    hit = ends[:n_hits]
    hit_idx, first_hit = _flat_inside(grid, hit, first=True)
    flat = grid.logodds.reshape(-1)
    inside = grid.contains(cells) & freed
    free_flat = cells[inside, 1] * grid.shape[1] + cells[inside, 0]
    free_idx, first = np.unique(free_flat, return_index=True)  # the first ray (in order) that frees each cell
    keep = ~np.isin(free_idx, hit_idx)
    free_idx, first = free_idx[keep], first[keep]
    if moving is not None:
        mv = moving
        radius = noise + noise_tan * np.sqrt(((hit[first_hit] - start) ** 2).sum(axis=1).astype(np.float64))
        inward = _moved_in_reference(grid, hit_idx, free_below, radius, l0)
        l, m = flat[hit_idx].astype(np.float64), mv[hit_idx].astype(np.float64)
        m = np.where(inward, np.minimum(m + 1.0, m_max), np.where(l > occupied_above, np.maximum(m - 1.0, 0), m))
        mv[hit_idx] = m
        out = free_idx[(flat[free_idx].astype(np.float64) > occupied_above)
                       & (k[inside][first] <= out_last[ray[inside][first]])]
        mv[out] = np.minimum(mv[out].astype(np.float64) + 1.0, m_max)
    for idx, delta in ((hit_idx, cfg.l_hit - cfg.l0), (free_idx, cfg.l_miss - cfg.l0)):
        flat[idx] = np.clip(flat[idx].astype(np.float64) + delta, cfg.l_min, cfg.l_max)
        grid.last_scan.reshape(-1)[idx] = grid.scans_inserted


def _margin_steps_reference(dudv: np.ndarray, margin: float) -> np.ndarray:
    """``_margin_steps`` of each ray ``(du, dv)``."""
    length = np.maximum(np.hypot(dudv[:, 0], dudv[:, 1]), 1.0)
    return np.where((margin > 0) & (dudv[:, 0] > 0), np.ceil(margin * dudv[:, 0] / length - 1e-9), 0).astype(np.int64)


def _moved_in_reference(grid: OccupancyGrid, flat_idx: np.ndarray, free_below: float, radius: np.ndarray,
                        l0: float) -> np.ndarray:
    """``_moved_in`` of each flat cell index with its own radius (cells), on the grid as it is."""
    ny, nx = grid.shape
    flat = grid.logodds.reshape(-1)
    out = np.empty(flat_idx.size, dtype=bool)
    for n, (i, rad) in enumerate(zip(flat_idx, radius)):
        r = int(np.floor(rad))
        dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
        disc = dx * dx + dy * dy <= rad * rad
        x, y = i % nx + dx[disc], i // nx + dy[disc]
        inside = (x >= 0) & (x < nx) & (y >= 0) & (y < ny)
        near = grid.logodds[np.clip(y, 0, ny - 1), np.clip(x, 0, nx - 1)].astype(np.float64)
        out[n] = float(flat[i]) < free_below and inside.all() and bool((near <= l0).all())
    return out


def _flat_inside(grid: OccupancyGrid, cells: np.ndarray, first: bool = False):
    """Sorted unique flat indices of the ``cells`` inside the grid; with ``first`` also, for each, the index
    into ``cells`` of its first occurrence."""
    ok = np.flatnonzero(grid.contains(cells))
    flat, at = np.unique(cells[ok, 1] * grid.shape[1] + cells[ok, 0], return_index=True)
    return (flat, ok[at]) if first else flat
