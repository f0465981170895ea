"""Numba kernels of the correlative matchers. Private: use the wrappers in
``likelihood``, ``correlative`` and ``branch_bound``.

Grid convention: ``values[iy, ix]``; a world point ``(x, y)`` falls in cell
``ix = floor((x - x0) / res)``; a cell's value stands for its centre. Cells
outside the grid read as 0. Scores sum float32 cell values into a float64
accumulator over the points *in their given order* and divide by ``n``, in
every kernel, so that exhaustive search and branch and bound produce
bit-identical scores for the same candidate (``float()`` keeps the pure-Python
path, ``NUMBA_DISABLE_JIT=1``, in float64 too).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _lookup_nearest(values, x0, y0, res, pts):
    """Value of the cell holding each point (nearest-cell lookup), 0 outside the grid."""
    h, w = values.shape
    out = np.zeros(pts.shape[0])
    for i in range(pts.shape[0]):
        ix = math.floor((pts[i, 0] - x0) / res)
        iy = math.floor((pts[i, 1] - y0) / res)
        if 0 <= ix < w and 0 <= iy < h:
            out[i] = values[iy, ix]
    return out


@njit(cache=True)
def _bilinear(values, u, v):
    """Bilinear interpolation at continuous cell-centre coordinates ``(u, v)``
    (``u = ix`` at the centre of column ``ix``); outside cells count as 0."""
    h, w = values.shape
    i0 = math.floor(u)
    j0 = math.floor(v)
    fu = u - i0
    fv = v - j0
    if 0 <= i0 and i0 + 1 < w and 0 <= j0 and j0 + 1 < h:  # all four inside: the loop below, unrolled
        s = 0.0
        s += (1.0 - fv) * (1.0 - fu) * float(values[j0, i0])
        s += (1.0 - fv) * fu * float(values[j0, i0 + 1])
        s += fv * (1.0 - fu) * float(values[j0 + 1, i0])
        s += fv * fu * float(values[j0 + 1, i0 + 1])
        return s
    s = 0.0
    for dj in range(2):
        j = j0 + dj
        if j < 0 or j >= h:
            continue
        wv = fv if dj else 1.0 - fv
        for di in range(2):
            i = i0 + di
            if 0 <= i < w:
                s += wv * (fu if di else 1.0 - fu) * float(values[j, i])
    return s


@njit(cache=True)
def _lookup_bilinear(values, x0, y0, res, pts):
    """Bilinearly interpolated value at each point (cell values at cell centres)."""
    out = np.empty(pts.shape[0])
    for i in range(pts.shape[0]):
        out[i] = _bilinear(values, (pts[i, 0] - x0) / res - 0.5, (pts[i, 1] - y0) / res - 0.5)
    return out


@njit(cache=True)
def _score_pose_bilinear(values, x0, y0, res, pts, x, y, theta):
    """Mean bilinear likelihood of the scan ``pts`` (scan frame) at pose ``(x, y, theta)``
    of the grid frame: the continuous score of sub-cell refinement."""
    c = math.cos(theta)
    s = math.sin(theta)
    acc = 0.0
    for i in range(pts.shape[0]):
        px = x + c * pts[i, 0] - s * pts[i, 1]
        py = y + s * pts[i, 0] + c * pts[i, 1]
        acc += _bilinear(values, (px - x0) / res - 0.5, (py - y0) / res - 0.5)
    return acc / pts.shape[0]


@njit(cache=True)
def _refine(values, x0, y0, res, pts, start, step, levels, prior, inv_var, weight):
    """Pattern search for the best off-lattice pose: from ``start`` try the 26
    neighbours at ``step`` (x, y, theta), move to the best, halve the step, ``levels`` times.

    Objective: bilinear mean likelihood ``- weight / 2 * sum(inv_var * (pose - prior)^2)``
    (heading difference wrapped), the continuous form of the lattice total.
    """
    px, py, pt = start[0], start[1], start[2]
    sx, sy, st = step[0], step[1], step[2]
    for _ in range(levels):
        bx, by, bt = px, py, pt
        best_f = -np.inf
        for k in range(27):
            # Move 0 is "stay" (wins ties); the rest enumerate {-1, 0, 1}^3. Scalars, not a
            # 3-vector per candidate: the same products and sums without an allocation each.
            m = (k + 13) % 27
            cx = px + (m // 9 - 1) * sx
            cy = py + ((m // 3) % 3 - 1) * sy
            ct = pt + (m % 3 - 1) * st
            f = _score_pose_bilinear(values, x0, y0, res, pts, cx, cy, ct)
            if weight > 0.0:
                dt = (ct - prior[2] + math.pi) % (2.0 * math.pi) - math.pi
                f -= 0.5 * weight * (inv_var[0] * (cx - prior[0]) ** 2
                                     + inv_var[1] * (cy - prior[1]) ** 2 + inv_var[2] * dt * dt)
            if f > best_f:
                bx, by, bt, best_f = cx, cy, ct, f
        px, py, pt = bx, by, bt
        sx, sy, st = sx * 0.5, sy * 0.5, st * 0.5
    return np.array([px, py, pt])


@njit(cache=True)
def _discretize(pts, angles, tx, ty, x0, y0, res):
    """Cells ``(ix, iy)`` of the scan rotated by each heading and moved by ``(tx, ty)``:
    ``(A, n, 2)`` int32, the scan rotated once per heading (Olson 2009, sec. IV-A)."""
    out = np.empty((angles.shape[0], pts.shape[0], 2), np.int32)
    for a in range(angles.shape[0]):
        c = math.cos(angles[a])
        s = math.sin(angles[a])
        for i in range(pts.shape[0]):
            u = (c * pts[i, 0] - s * pts[i, 1] + tx - x0) / res
            v = (s * pts[i, 0] + c * pts[i, 1] + ty - y0) / res
            out[a, i, 0] = math.floor(min(max(u, -1e9), 1e9))  # far outside stays outside in int32
            out[a, i, 1] = math.floor(min(max(v, -1e9), 1e9))
    return out


@njit(cache=True)
def _score_volume(values, cells, nx, ny):
    """Exhaustive correlation (Olson 2009, sec. III): mean cell value of every
    candidate ``(angle a, offset oy, offset ox)``.

    ``cells[a, i] = (ix, iy)`` is the cell of point ``i`` rotated by angle ``a``
    and translated to the window centre; a candidate adds integer offsets
    ``ox in [-nx, nx]``, ``oy in [-ny, ny]``. Returns ``(A, 2ny+1, 2nx+1)``.
    A point whose whole patch of offsets lies inside the grid (nearly all) adds its
    patch row by row without bounds tests; every candidate still sums its points in
    their given order (bit-identical to the checked form, 2.5-3x faster).
    """
    h, w = values.shape
    na, n = cells.shape[0], cells.shape[1]
    W = 2 * nx + 1
    H = 2 * ny + 1
    out = np.zeros((na, H, W))
    for a in range(na):
        oa = out[a]
        for i in range(n):
            cx = cells[a, i, 0] - nx  # the patch's first column and row
            cy = cells[a, i, 1] - ny
            if cx >= 0 and cx + W <= w and cy >= 0 and cy + H <= h:
                for j in range(H):
                    vr = values[cy + j]
                    orow = oa[j]
                    for k in range(W):
                        orow[k] += float(vr[cx + k])
            else:
                klo = max(0, -cx)
                khi = min(W, w - cx)
                for j in range(H):
                    row = cy + j
                    if row < 0 or row >= h:
                        continue
                    for k in range(klo, khi):
                        oa[j, k] += float(values[row, cx + k])
    return out / n


@njit(cache=True)
def _bound(pooled, level, h, w, cells, a, ox, oy):
    """Mean of ``pooled[level]`` over the scan at angle ``a`` for the block of
    offsets ``[ox, ox + 2^level) x [oy, oy + 2^level)`` (Hess et al. 2016, eq. 14).

    ``pooled[level][j + 2^level - 1] = max(values[j : j + 2^level])`` per axis,
    so this never under-estimates any candidate of the block; at level 0 it is
    the candidate's exact score.
    """
    width = 1 << level
    hp = h + width - 1
    wp = w + width - 1
    acc = 0.0
    for i in range(cells.shape[1]):
        r = cells[a, i, 1] + oy + width - 1
        c = cells[a, i, 0] + ox + width - 1
        if 0 <= r < hp and 0 <= c < wp:
            acc += float(pooled[level, r, c])
    return acc / cells.shape[1]


@njit(cache=True)
def _excluded(a, ox, oy, width, nx, ny, excl):
    """Whether every candidate of a block lies inside the exclusion zone
    ``excl = (a, ox, oy, radius^2 in cells^2, angle half-width in steps)``; off when ``excl[4] <= 0``."""
    if excl[4] <= 0.0 or abs(a - excl[0]) >= excl[4]:
        return False
    far_x = max(abs(ox - excl[1]), abs(min(ox + width - 1, nx) - excl[1]))
    far_y = max(abs(oy - excl[2]), abs(min(oy + width - 1, ny) - excl[2]))
    return far_x * far_x + far_y * far_y < excl[3]


@njit(cache=True)
def _push(stack, sp, a, ox, oy, level):
    """Write node ``(a, ox, oy, level)`` at stack slot ``sp``."""
    stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3] = a, ox, oy, level


@njit(cache=True)
def _top_nodes(pooled, h, w, cells, nx, ny, top):
    """The coarsest nodes: blocks of ``2^top`` x ``2^top`` offsets tiling ``[-nx, nx] x [-ny, ny]``
    at every heading, as ``(a, ox, oy)`` rows sorted by ascending bound, and those bounds."""
    na = cells.shape[0]
    tw = 1 << top
    nbx = (2 * nx + tw) // tw
    nby = (2 * ny + tw) // tw
    nodes = np.empty((na * nbx * nby, 3), np.int64)
    bounds = np.empty(na * nbx * nby)
    m = 0
    for a in range(na):
        for by in range(nby):
            for bx in range(nbx):
                ox, oy = -nx + bx * tw, -ny + by * tw
                nodes[m, 0], nodes[m, 1], nodes[m, 2] = a, ox, oy
                bounds[m] = _bound(pooled, top, h, w, cells, a, ox, oy)
                m += 1
    order = np.argsort(bounds)
    return nodes[order], bounds[order]


@njit(cache=True)
def _bnb(pooled, h, w, cells, nx, ny, top, top_nodes, top_bounds, threshold, excl):
    """Depth-first branch and bound over ``(a, ox, oy)`` (Hess et al. 2016, Algorithm 3).

    The nodes of ``_top_nodes`` (level ``top``) are visited best first and split
    into four children until level 0; a node whose bound does not exceed the
    best score so far (initially ``threshold``) is pruned, so the result equals
    the exhaustive maximum. Candidates inside the exclusion zone ``excl`` (see
    ``_excluded``) are skipped: the distinct-peak search. Returns
    ``(score, a, ox, oy)``, with ``a = -1`` when nothing beats ``threshold``.
    """
    size = top_nodes.shape[0] + 4 * (top + 1)
    stack = np.empty((size, 4), np.int64)
    stack_bound = np.empty(size)
    sp = 0
    for k in range(top_nodes.shape[0]):
        _push(stack, sp, top_nodes[k, 0], top_nodes[k, 1], top_nodes[k, 2], top)
        stack_bound[sp] = top_bounds[k]
        sp += 1
    best, best_a, best_ox, best_oy = threshold, -1, 0, 0
    child = np.empty((4, 3), np.int64)
    child_bound = np.empty(4)
    while sp > 0:
        sp -= 1
        a, ox, oy, level = stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3]
        if stack_bound[sp] <= best or _excluded(a, ox, oy, 1 << level, nx, ny, excl):
            continue
        if level == 0:
            best, best_a, best_ox, best_oy = stack_bound[sp], a, ox, oy
            continue
        cw = 1 << (level - 1)
        nc = 0
        for dy in range(2):
            for dx in range(2):
                cx, cy = ox + dx * cw, oy + dy * cw
                if cx <= nx and cy <= ny:
                    child[nc, 0], child[nc, 1], child[nc, 2] = a, cx, cy
                    child_bound[nc] = _bound(pooled, level - 1, h, w, cells, a, cx, cy)
                    nc += 1
        for k in np.argsort(child_bound[:nc]):
            if child_bound[k] > best:
                _push(stack, sp, child[k, 0], child[k, 1], child[k, 2], level - 1)
                stack_bound[sp] = child_bound[k]
                sp += 1
    return best, best_a, best_ox, best_oy


@njit(cache=True)
def _max_pool_level(prev, half, out):
    """``out[r, c] = max(prev[r - i, c - j] for i, j in {0, half}^2)``, terms outside ``prev`` left out:
    one doubling step of the branch-and-bound max-pooled levels (Hess et al. 2016, sec. V-B)."""
    h, w = prev.shape
    for r in range(h):
        for c in range(w):
            m = prev[r, c]
            if c >= half:
                m = max(m, prev[r, c - half])
            if r >= half:
                m = max(m, prev[r - half, c])
                if c >= half:
                    m = max(m, prev[r - half, c - half])
            out[r, c] = m


@njit(cache=True)
def _taps(kernel, radius):
    """The nonzero taps of a ``(2 radius + 1)^2`` kernel as offsets ``ty, tx`` from its centre and values ``tk``,
    row by row."""
    taps = 0
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            taps += kernel[dy, dx] > 0
    ty = np.empty(taps, np.int64)
    tx = np.empty(taps, np.int64)
    tk = np.empty(taps, kernel.dtype)
    t = 0
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            if kernel[dy, dx] > 0:
                ty[t], tx[t], tk[t] = dy - radius, dx - radius, kernel[dy, dx]
                t += 1
    return ty, tx, tk


@njit(cache=True)
def _splat_likelihood(log_odds, kernel, radius, out):
    """``out[c] = max over obstacle cells o (log-odds > 0) of kernel[o - c]``.

    With ``kernel = exp(-d^2 / (2 sigma^2))`` cut at ``radius`` cells this is
    the likelihood of the nearest obstacle (Olson 2009, sec. III-A), at a cost
    proportional to the obstacle cells rather than the whole grid. Only the
    kernel's nonzero taps are visited (a zero never raises ``out >= 0``), and an
    obstacle ``radius`` cells inside the grid skips the bounds checks.
    """
    h, w = log_odds.shape
    ty, tx, tk = _taps(kernel, radius)
    taps = tk.shape[0]
    for iy in range(h):
        inner_y = radius <= iy < h - radius
        for ix in range(w):
            if log_odds[iy, ix] <= 0.0:
                continue
            if inner_y and radius <= ix < w - radius:
                for t in range(taps):
                    y, x, k = iy + ty[t], ix + tx[t], tk[t]
                    if k > out[y, x]:
                        out[y, x] = k
                continue
            for t in range(taps):
                y, x, k = iy + ty[t], ix + tx[t], tk[t]
                if 0 <= y < h and 0 <= x < w and k > out[y, x]:
                    out[y, x] = k


@njit(cache=True)
def _update_obstacles(log_odds, mask, y0, y1, x0, x1, changed):
    """Set ``mask`` to the obstacle cells of ``log_odds`` (not ``<= 0``, as ``_splat_likelihood`` reads them) in
    rows ``[y0, y1)`` and columns ``[x0, x1)`` and write the flat indices of the cells that switched into
    ``changed``, as many as it holds. Returns how many switched (more than ``changed`` holds: the caller splats
    afresh). A row is first compared whole, in a loop the compiler vectorises, and only a row that differs is
    walked cell by cell."""
    w = log_odds.shape[1]
    cap = changed.shape[0]
    n = 0
    for iy in range(y0, y1):
        differs = False
        for ix in range(x0, x1):
            differs |= (not log_odds[iy, ix] <= 0.0) ^ mask[iy, ix]
        if not differs:
            continue
        for ix in range(x0, x1):
            obstacle = not log_odds[iy, ix] <= 0.0
            if obstacle != mask[iy, ix]:
                mask[iy, ix] = obstacle
                if n < cap:
                    changed[n] = iy * w + ix
                n += 1
    return n


@njit(cache=True)
def _gather(mask, ty, tx, tk, y, x, y0, y1, x0, x1):
    """``max over taps t of tk[t]`` (float32) for the obstacles ``mask[y - ty[t], x - tx[t]]`` inside rows ``[y0, y1)`` and
    columns ``[x0, x1)``, 0 without any: one cell of ``_splat_likelihood``'s output, read instead of written."""
    m = np.float32(0.0)
    for t in range(tk.shape[0]):
        oy, ox = y - ty[t], x - tx[t]
        if y0 <= oy < y1 and x0 <= ox < x1 and mask[oy, ox] and tk[t] > m:
            m = tk[t]
    return m


@njit(cache=True)
def _resplat_changed(mask, kernel, radius, changed, out):
    """Bring ``out``, the splat (``_splat_likelihood``) of the obstacles before, to that of ``mask`` after the cells
    ``changed`` (flat indices) switched. A new obstacle raises the cells it reaches to its taps (max only grows);
    around one that went, every cell it reached is gathered again from ``mask``. Either way a cell ends as the max
    over the same taps as a fresh splat, so bit for bit equal to it."""
    h, w = mask.shape
    ty, tx, tk = _taps(kernel, radius)
    for i in range(changed.shape[0]):
        cy, cx = changed[i] // w, changed[i] % w
        gone = not mask[cy, cx]
        for t in range(tk.shape[0]):
            y, x = cy + ty[t], cx + tx[t]
            if not (0 <= y < h and 0 <= x < w):
                continue
            if gone:
                out[y, x] = _gather(mask, ty, tx, tk, y, x, 0, h, 0, w)
            elif tk[t] > out[y, x]:
                out[y, x] = tk[t]


@njit(cache=True)
def _clip_window(mask, kernel, radius, iy0, iy1, ix0, ix1, out):
    """``out`` holds the cells ``[iy0:iy1, ix0:ix1]`` of the splat of the whole ``mask``: make it the splat of the
    window's obstacles alone. Only the band of cells within ``radius`` of a window edge that cuts the grid can
    differ: it is zeroed and the window's obstacles within ``radius`` of it are splatted again, clipped to the
    window (the other cells already hold the max over those obstacles, so raising them with it changes nothing)."""
    h, w = mask.shape
    ty, tx, tk = _taps(kernel, radius)
    r = radius
    # the band: rows [iy0, top) and [bottom, iy1), columns [ix0, left) and [right, ix1); empty where not cut
    top = min(iy0 + r, iy1) if iy0 > 0 else iy0
    bottom = max(iy1 - r, top) if iy1 < h else iy1
    left = min(ix0 + r, ix1) if ix0 > 0 else ix0
    right = max(ix1 - r, left) if ix1 < w else ix1
    for y in range(iy0, iy1):
        whole = not top <= y < bottom
        for x in range(ix0, ix1 if whole else left):
            out[y - iy0, x - ix0] = 0.0
        for x in range(ix1 if whole else right, ix1):
            out[y - iy0, x - ix0] = 0.0
    # the window's obstacles that reach the band: rows and columns within r of it
    near_top = min(top + r, iy1) if top > iy0 else iy0
    near_bottom = max(bottom - r, near_top) if bottom < iy1 else iy1
    near_left = min(left + r, ix1) if left > ix0 else ix0
    near_right = max(right - r, near_left) if right < ix1 else ix1
    for y in range(iy0, iy1):
        whole = not near_top <= y < near_bottom
        _splat_into_window(mask, ty, tx, tk, y, ix0, ix1 if whole else near_left, iy0, iy1, ix0, ix1, out)
        _splat_into_window(mask, ty, tx, tk, y, ix1 if whole else near_right, ix1, iy0, iy1, ix0, ix1, out)


@njit(cache=True, inline="always")
def _splat_into_window(mask, ty, tx, tk, y, xa, xb, iy0, iy1, ix0, ix1, out):
    """Max-splat the obstacles of row ``y``, columns ``[xa, xb)``, into ``out``, the window ``[iy0:iy1, ix0:ix1]``."""
    for x in range(xa, xb):
        if mask[y, x]:
            for t in range(tk.shape[0]):
                yy, xx = y + ty[t], x + tx[t]
                if iy0 <= yy < iy1 and ix0 <= xx < ix1 and tk[t] > out[yy - iy0, xx - ix0]:
                    out[yy - iy0, xx - ix0] = tk[t]
