"""Mosaic blending: the numba kernel == the NumPy reference to the bit, and a no-JIT run."""

import dataclasses

import numpy as np
import pytest

from conftest import run_without_jit
from hslam.mapping import mosaic as mosaic_mod
from hslam.mapping.grid import GridConfig, OccupancyGrid

CFG = GridConfig(resolution=0.1)


def _random_submaps(seed, n):
    """``n`` submaps with random log-odds, a random observed patch and random world poses."""
    rng = np.random.default_rng(seed)
    grids, poses = [], []
    for _ in range(n):
        ny, nx = rng.integers(20, 70, size=2)
        g = OccupancyGrid(CFG, rng.uniform(-3, 0, size=2), (ny, nx))
        g.logodds[:] = rng.uniform(CFG.l_min, CFG.l_max, g.shape).astype(np.float32)
        g.last_scan[:] = rng.random(g.shape) < 0.7
        grids.append(g)
        poses.append([rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-np.pi, np.pi)])
    return grids, np.array(poses)


def _blend_all(blend, grids, poses, resolution):
    boxes = [mosaic_mod._footprint(g.extent, T) for g, T in zip(grids, poses)]
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    origin = np.floor(lo / resolution) * resolution
    shape = (int(np.ceil((hi[1] - origin[1]) / resolution)) + 1, int(np.ceil((hi[0] - origin[0]) / resolution)) + 1)
    out = OccupancyGrid(GridConfig(resolution=resolution), origin, shape)
    acc, seen = np.zeros(shape, np.float32), np.zeros(shape, bool)
    for g, T, (blo, bhi) in zip(grids, poses, boxes):
        blend(acc, seen, out, g, T, blo, bhi, g.logodds)
    return acc, seen


def test_kernel_matches_reference_bit_for_bit():
    grids, poses = _random_submaps(3, 12)
    for resolution in (0.1, 0.07, 0.25):
        a, sa = _blend_all(mosaic_mod._blend, grids, poses, resolution)
        b, sb = _blend_all(mosaic_mod._blend_reference, grids, poses, resolution)
        assert sa.any() and np.array_equal(sa, sb)
        assert np.array_equal(a, b)  # same float32 sums, not merely close
        assert np.count_nonzero(sa) < sa.size  # some cells unseen: the bounds and the mask were exercised


def test_kernel_without_jit():
    code = ("import numpy as np\n"
            "from tests.test_mosaic import _random_submaps, _blend_all\n"
            "from hslam.mapping import mosaic as m\n"
            "assert not hasattr(m._blend_kernel, 'py_func'), 'jit active'\n"
            "grids, poses = _random_submaps(5, 3)\n"
            "a, sa = _blend_all(m._blend, grids, poses, 0.1)\n"
            "b, sb = _blend_all(m._blend_reference, grids, poses, 0.1)\n"
            "assert np.array_equal(a, b) and np.array_equal(sa, sb), 'mismatch'\n")
    run_without_jit(code)


def test_mosaics_of_two_pose_sets_equal_two_mosaics_and_load_each_grid_once():
    grids, poses = _random_submaps(4, 6)
    other = poses + np.random.default_rng(1).normal(0, 0.3, poses.shape)
    loads = []

    class Lazy:  # counts loads, as the SubmapStore would load from disk
        def __len__(self):
            return len(grids)

        def __getitem__(self, k):
            loads.append(k)
            return grids[k]

    visited = []
    extents = [g.extent for g in grids]
    a, b = mosaic_mod.mosaics(Lazy(), [poses, other], CFG, 0.1, extents=extents, visit=lambda k, g: visited.append(k))
    assert loads == visited == list(range(len(grids)))
    for got, P in ((a, poses), (b, other)):
        want = mosaic_mod.mosaic(grids, P, CFG, 0.1)
        assert np.array_equal(got.logodds, want.logodds) and np.array_equal(got.last_scan, want.last_scan)
        assert np.array_equal(got.origin, want.origin)


def test_mosaics_take_a_view_and_a_config_per_pose_set_and_compute_a_shared_view_once():
    """The moving-object layer blends a stationary view and a moving one (with its own clamps) in one
    pass; each mosaic equals its own :func:`mosaic`, and a view two mosaics share runs once per grid."""
    grids, poses = _random_submaps(4, 6)
    other = poses + np.random.default_rng(2).normal(0, 0.3, poses.shape)
    calls = []

    def halved(g):
        calls.append("halved")
        return (CFG.l0 + 0.5 * (g.logodds - CFG.l0)).astype(np.float32)

    wide = dataclasses.replace(CFG, l_min=-50.0, l_max=50.0)
    got = mosaic_mod.mosaics(grids, [poses, other, poses], [CFG, wide, wide], 0.1, [halved, None, halved])
    assert calls == ["halved"] * len(grids)
    for g, P, c, v in zip(got, (poses, other, poses), (CFG, wide, wide), (halved, None, halved)):
        want = mosaic_mod.mosaic(grids, P, c, 0.1, view=v)
        assert np.array_equal(g.logodds, want.logodds) and np.array_equal(g.last_scan, want.last_scan)
        assert g.cfg.l_max == c.l_max
    with pytest.raises(ValueError, match="2 pose sets, 1 views"):
        mosaic_mod.mosaics(grids, [poses, other], CFG, 0.1, [halved])
