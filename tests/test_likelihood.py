"""Likelihood grid and lookup kernels against plain NumPy / SciPy references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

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
