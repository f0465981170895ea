"""Likelihood grid and lookup kernels against plain NumPy / SciPy references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from conftest import run_without_jit
from hslam.matching import _kernels
from hslam.matching.likelihood import LikelihoodGrid

RES = 0.1
ORIGIN = np.array([-1.3, 0.7])


def _random_log_odds(rng, shape=(23, 31), frac=0.05):
    lo = rng.normal(-1.0, 0.5, shape)
    hits = rng.random(shape) < frac
    lo[hits] = rng.uniform(0.1, 3.0, hits.sum())
    return lo


def _reference_likelihood(lo, sigma, cap_sigmas=3.0):
    """Brute force: distance from every cell centre to every obstacle cell centre.

    Returns the unweighted likelihood and the least and greatest occupancy
    probability among the equidistant nearest obstacles (either may be chosen)."""
    iy, ix = np.indices(lo.shape)
    obs_y, obs_x = np.nonzero(lo > 0)
    d2 = (iy[..., None] - obs_y) ** 2 + (ix[..., None] - obs_x) ** 2
    nearest = d2 == d2.min(axis=-1, keepdims=True)
    p = 1.0 / (1.0 + np.exp(-lo[obs_y, obs_x]))
    d = np.sqrt(d2.min(axis=-1)) * RES
    lik = np.exp(-0.5 * (d / sigma) ** 2) * (d <= cap_sigmas * sigma)
    return lik, np.where(nearest, p, np.inf).min(axis=-1), np.where(nearest, p, -np.inf).max(axis=-1)


def test_from_log_odds_matches_brute_force():
    rng = np.random.default_rng(3)
    lo = _random_log_odds(rng)
    lik, p_lo, p_hi = _reference_likelihood(lo, 0.15)
    plain = LikelihoodGrid.from_log_odds(lo, ORIGIN, RES, sigma=0.15)
    assert plain.values.dtype == np.float32
    np.testing.assert_allclose(plain.values, lik, atol=1e-6)
    weighted = LikelihoodGrid.from_log_odds(lo, ORIGIN, RES, sigma=0.15, weighted=True).values
    assert np.all(weighted >= lik * p_lo - 1e-6) and np.all(weighted <= lik * p_hi + 1e-6)
    assert np.abs(weighted - lik).max() > 0.1  # weighting changes something
    assert plain.values.min() >= 0.0 and plain.values.max() <= 1.0


def test_obstacles_are_one_and_far_cells_zero():
    lo = np.full((30, 30), -2.0)
    lo[15, 15] = 2.0
    grid = LikelihoodGrid.from_log_odds(lo, (0.0, 0.0), RES, sigma=0.1)
    assert grid.values[15, 15] == 1.0
    assert grid.values[15, 16] == pytest.approx(np.exp(-0.5))
    assert grid.values[15, 19] == 0.0  # 4 cells = 4 sigma > cap


def test_unknown_and_empty_grids_are_zero():
    grid = LikelihoodGrid.from_log_odds(np.zeros((5, 7)), (0.0, 0.0), RES, sigma=0.1)
    assert not grid.values.any()


def test_from_probability_equals_from_log_odds():
    rng = np.random.default_rng(4)
    lo = _random_log_odds(rng)
    p = 1.0 / (1.0 + np.exp(-lo))
    a = LikelihoodGrid.from_log_odds(lo, ORIGIN, RES, 0.2, weighted=True)
    b = LikelihoodGrid.from_probability(p, ORIGIN, RES, 0.2, weighted=True)
    np.testing.assert_allclose(a.values, b.values, atol=1e-5)


def test_malformed_input_raises():
    with pytest.raises(ValueError):
        LikelihoodGrid.from_log_odds(np.zeros(5), (0, 0), RES, 0.1)
    with pytest.raises(ValueError):
        LikelihoodGrid.from_log_odds(np.zeros((5, 5)), (0, 0), RES, 0.0)
    with pytest.raises(ValueError):
        LikelihoodGrid(np.zeros((2, 2, 2)), (0, 0), RES)


def _grid_and_points(seed=5, n=500):
    rng = np.random.default_rng(seed)
    values = rng.random((17, 13)).astype(np.float32)
    grid = LikelihoodGrid(values, ORIGIN, RES)
    lo = ORIGIN - 0.3
    hi = ORIGIN + np.array([13, 17]) * RES + 0.3
    return grid, rng.uniform(lo, hi, (n, 2))


def test_nearest_lookup_matches_numpy():
    grid, pts = _grid_and_points()
    ix = np.floor((pts[:, 0] - ORIGIN[0]) / RES).astype(int)
    iy = np.floor((pts[:, 1] - ORIGIN[1]) / RES).astype(int)
    inside = (ix >= 0) & (ix < 13) & (iy >= 0) & (iy < 17)
    ref = np.zeros(len(pts))
    ref[inside] = grid.values[iy[inside], ix[inside]]
    np.testing.assert_array_equal(grid.lookup(pts), ref)
    assert (~inside).sum() > 20  # the test covers out-of-grid points


def test_bilinear_lookup_matches_scipy():
    grid, pts = _grid_and_points()
    u = (pts[:, 0] - ORIGIN[0]) / RES - 0.5
    v = (pts[:, 1] - ORIGIN[1]) / RES - 0.5
    ref = map_coordinates(grid.values.astype(float), [v, u], order=1, mode="grid-constant", cval=0.0)
    np.testing.assert_allclose(grid.interpolate(pts), ref, atol=1e-6)


def test_score_pose_bilinear_matches_scipy():
    grid, _ = _grid_and_points()
    rng = np.random.default_rng(6)
    scan = rng.uniform(-0.6, 0.6, (40, 2))
    poses = np.c_[rng.uniform(-0.8, -0.1, (9, 1)), rng.uniform(1.0, 1.9, (9, 1)), rng.uniform(-3, 3, (9, 1))]
    for pose in poses:
        g = _kernels._score_pose_bilinear(grid.values, ORIGIN[0], ORIGIN[1], RES, scan, *pose)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        world = scan @ np.array([[c, s], [-s, c]]) + pose[:2]
        assert g == pytest.approx(grid.interpolate(world).mean(), abs=1e-12)


def _bilinear_loop(values, u, v):
    """The bilinear kernel's general form in plain Python (every corner checked), the same operations."""
    h, w = values.shape
    i0, j0 = math.floor(u), math.floor(v)
    fu, fv = u - i0, v - j0
    s = 0.0
    for dj in range(2):
        if not 0 <= j0 + dj < h:
            continue
        wv = fv if dj else 1.0 - fv
        for di in range(2):
            if 0 <= i0 + di < w:
                s += wv * (fu if di else 1.0 - fu) * float(values[j0 + dj, i0 + di])
    return s


def test_bilinear_inside_fast_path_is_the_general_form_to_the_bit():
    rng = np.random.default_rng(12)
    values = rng.random((13, 17)).astype(np.float32)
    for u, v in rng.uniform(-2, 19, (3000, 2)):
        assert _kernels._bilinear(values, u, v) == _bilinear_loop(values, u, v)


def _splat_numpy(lo, kernel, radius):
    """Max-splat of the whole kernel around every obstacle with NumPy slices (reference of the kernel)."""
    h, w = lo.shape
    out = np.zeros(lo.shape, np.float32)
    for iy, ix in zip(*np.nonzero(lo > 0)):
        y0, y1, x0, x1 = max(iy - radius, 0), min(iy + radius + 1, h), max(ix - radius, 0), min(ix + radius + 1, w)
        k = kernel[y0 - iy + radius:y1 - iy + radius, x0 - ix + radius:x1 - ix + radius]
        np.maximum(out[y0:y1, x0:x1], k, out=out[y0:y1, x0:x1])
    return out


@pytest.mark.parametrize("sigma, shape, frac", [(0.15, (23, 31), 0.05), (0.3, (40, 9), 0.2), (0.05, (5, 5), 0.3)])
def test_splat_kernel_equals_numpy_splat_to_the_bit(sigma, shape, frac):
    from hslam.matching.likelihood import _splat

    rng = np.random.default_rng(8)
    lo = _random_log_odds(rng, shape, frac).astype(np.float32)
    radius = int(np.floor(3.0 * sigma / RES + 1e-9))
    d = np.arange(-radius, radius + 1) * RES
    d2 = d[None, :] ** 2 + d[:, None] ** 2
    kernel = np.exp(-0.5 * d2 / sigma ** 2)
    kernel[d2 > (3.0 * sigma) ** 2 * (1 + 1e-9)] = 0.0
    want = _splat_numpy(lo, kernel.astype(np.float32), radius)
    assert np.array_equal(_splat(lo, RES, sigma, 3.0), want)
    strided = lo[1:, ::2]  # a window of a grid, read in place
    assert np.array_equal(_splat(strided, RES, sigma, 3.0), _splat_numpy(strided, kernel.astype(np.float32), radius))


def _cache_windows(rng, shape, n):
    """``n`` random windows ``(ix0, iy0, ix1, iy1)`` of a grid of ``shape``, as local SLAM clips them: some cut the
    grid on one side or several, some hold all of it, some are empty (beyond it), a few narrower than the kernel."""
    h, w = shape
    out = []
    for _ in range(n):
        cx, cy = rng.integers(-w // 2, w + w // 2), rng.integers(-h // 2, h + h // 2)
        rx, ry = rng.integers(1, w), rng.integers(1, h)
        ix0, iy0, ix1, iy1 = max(cx - rx, 0), max(cy - ry, 0), min(cx + rx + 1, w), min(cy + ry + 1, h)
        out.append((ix0, iy0, ix1, iy1))
    return out + [(0, 0, w, h), (2, 0, 4, h), (0, h - 1, w, h), (w + 3, 0, w, h)]


def _change(rng, lo, n, frac_obstacles=0.6):
    """Flip ``n`` random cells' obstacle status, most of them near existing obstacles (as a scan does); returns
    the box ``(ix0, iy0, ix1, iy1)`` of the flips."""
    h, w = lo.shape
    obs_y, obs_x = np.nonzero(lo > 0)
    ys, xs = [], []
    for _ in range(n):
        if len(obs_y) and rng.random() < frac_obstacles:
            k = rng.integers(len(obs_y))
            y, x = np.clip(obs_y[k] + rng.integers(-3, 4), 0, h - 1), np.clip(obs_x[k] + rng.integers(-3, 4), 0, w - 1)
        else:
            y, x = rng.integers(h), rng.integers(w)
        lo[y, x] = -rng.uniform(0.1, 2.0) if lo[y, x] > 0 else rng.uniform(0.1, 3.0)
        ys.append(y)
        xs.append(x)
    return min(xs), min(ys), max(xs) + 1, max(ys) + 1


@pytest.mark.parametrize("sigma, shape, seed", [(0.15, (47, 61), 1), (0.3, (40, 29), 2), (0.05, (33, 90), 3),
                                                (0.1, (64, 64), 4)])
def test_cache_equals_a_fresh_splat_of_the_window_to_the_bit(sigma, shape, seed):
    from hslam.matching.likelihood import LikelihoodCache

    rng = np.random.default_rng(seed)
    lo = _random_log_odds(rng, shape, 0.04).astype(np.float32)
    cache = LikelihoodCache(RES, sigma)
    handed = []
    for step in range(40):
        n = [1, 5, 30, lo.size // 10][step % 4]  # a few switches, and now and then too many (a fresh splat)
        box = _change(rng, lo, n)
        if step == 25:
            lo[0, 0] = np.nan  # read as an obstacle by the splat
            box = (0, 0, box[2], box[3])
        # the box of the changes, a larger one, none (compare everywhere); then nothing changed
        changed = [box, (box[0] - 3, box[1] - 2, box[2] + 50, box[3] + 1), None][step % 3]
        for k, (ix0, iy0, ix1, iy1) in enumerate(_cache_windows(rng, shape, 3)):
            origin = ORIGIN + np.array([ix0, iy0]) * RES
            got = cache.window(lo, ix0, iy0, ix1, iy1, origin, changed if k == 0 else (0, 0, 0, 0))
            want = LikelihoodGrid.from_log_odds(lo[iy0:iy1, ix0:ix1], origin, RES, sigma)
            assert got.values.shape == want.values.shape
            assert np.array_equal(got.values, want.values), (step, ix0, iy0, ix1, iy1)
            assert np.array_equal(got.origin, want.origin) and got.resolution == want.resolution
            handed.append((got, want.values))
    for got, want in handed:  # later calls never change a grid handed out
        assert np.array_equal(got.values, want)


def test_cache_follows_a_new_grid_of_another_shape_or_a_reset():
    from hslam.matching.likelihood import LikelihoodCache

    rng = np.random.default_rng(9)
    cache = LikelihoodCache(RES, 0.15)
    for shape in [(30, 40), (30, 40), (41, 17), (41, 17)]:
        lo = _random_log_odds(rng, shape, 0.05)  # float64: read as float32, as from_log_odds does
        for reset in (False, True):
            if reset:
                cache.reset()
            got = cache.window(lo, 3, 2, shape[1] - 4, shape[0], ORIGIN)
            want = LikelihoodGrid.from_log_odds(lo[2:, 3:shape[1] - 4], ORIGIN, RES, 0.15)
            assert np.array_equal(got.values, want.values)


def test_cache_with_a_moving_object_layer_equals_the_stationary_window():
    from hslam.mapping.dynamic import DynamicConfig, stationary_view
    from hslam.matching.likelihood import LikelihoodCache

    rng = np.random.default_rng(10)
    cfg = DynamicConfig(enabled=True)
    lo = _random_log_odds(rng, (50, 70), 0.08).astype(np.float32)
    moving = np.zeros(lo.shape, np.float32)
    cache = LikelihoodCache(RES, 0.1)
    moved = 0
    for _ in range(15):
        _change(rng, lo, 20)
        cells = rng.integers(0, lo.size, 40)
        moving.flat[cells] = rng.choice([0.0, 1.0, 3.0], cells.size)  # moving evidence comes and goes
        view = stationary_view(lo, moving, cfg, 0.0)
        moved += int(((view > 0) != (lo > 0)).sum())
        for ix0, iy0, ix1, iy1 in _cache_windows(rng, lo.shape, 2):
            origin = ORIGIN + np.array([ix0, iy0]) * RES
            window = stationary_view(lo[iy0:iy1, ix0:ix1], moving[iy0:iy1, ix0:ix1], cfg, 0.0)
            want = LikelihoodGrid.from_log_odds(window, origin, RES, 0.1)
            assert np.array_equal(cache.window(view, ix0, iy0, ix1, iy1, origin).values, want.values)
    assert moved > 50  # the layer hid obstacles


def test_cache_kernels_run_without_jit():
    code = ("import numpy as np\n"
            "from hslam.matching import _kernels\n"
            "from hslam.matching.likelihood import LikelihoodCache, LikelihoodGrid\n"
            "from test_likelihood import _random_log_odds, _change, _cache_windows, RES, ORIGIN\n"
            "assert not hasattr(_kernels._resplat_changed, 'py_func'), 'jit active'\n"
            "rng = np.random.default_rng(11)\n"
            "lo = _random_log_odds(rng, (20, 26), 0.05).astype(np.float32)\n"
            "cache = LikelihoodCache(RES, 0.15)\n"
            "for _ in range(4):\n"
            "    _change(rng, lo, 4)\n"
            "    for ix0, iy0, ix1, iy1 in _cache_windows(rng, lo.shape, 2):\n"
            "        got = cache.window(lo, ix0, iy0, ix1, iy1, ORIGIN).values\n"
            "        want = LikelihoodGrid.from_log_odds(lo[iy0:iy1, ix0:ix1], ORIGIN, RES, 0.15).values\n"
            "        assert np.array_equal(got, want), 'mismatch'\n")
    run_without_jit(code)
