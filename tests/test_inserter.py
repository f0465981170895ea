"""Ray-casting inserter: numba kernel == NumPy reference, the update rule, clipping, growth, no-JIT run."""

import numpy as np
import pytest

from conftest import run_without_jit
from hslam.mapping.dynamic import DynamicConfig
from hslam.mapping.grid import GridConfig, OccupancyGrid
from hslam.mapping.inserter import bresenham_cells, insert_scan, insert_scan_reference
from hslam.se2 import inverse, transform_points

CFG = GridConfig(resolution=0.1, grow_chunk=2.0)
WALL = np.stack([np.linspace(0.0, 3.0, 31), np.full(31, 2.0)], axis=1)


def _random_scans(seed, n):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        pose = np.array([rng.uniform(-4, 8), rng.uniform(-4, 8), rng.uniform(-np.pi, np.pi)])
        wall = transform_points(inverse(pose), WALL + rng.normal(0, 0.02, WALL.shape))  # seen again and again
        hits = np.concatenate([rng.normal(0, 3, (rng.integers(0, 80), 2)), wall])
        yield pose, rng.permutation(hits), rng.normal(0, 5, (rng.integers(0, 10), 2))


@pytest.mark.parametrize("margin", [0.0, 0.1, 0.25])
@pytest.mark.parametrize("growable", [False, True])
def test_kernel_matches_reference_on_random_scans(growable, margin):
    cfg = GridConfig(resolution=0.1, grow_chunk=2.0, hit_margin=margin)
    a = OccupancyGrid(cfg, (-5.0, -5.0), (100, 120), growable)
    b = OccupancyGrid(cfg, (-5.0, -5.0), (100, 120), growable)
    for pose, hits, misses in _random_scans(7, 150):
        insert_scan(a, pose, hits, misses)
        insert_scan_reference(b, pose, hits, misses)
    assert a.shape == b.shape and (a.shape != (100, 120)) == growable
    assert np.array_equal(a.logodds, b.logodds) and np.array_equal(a.last_scan, b.last_scan)
    assert (a.logodds == cfg.l_max).any() and (a.logodds == cfg.l_min).any()  # the clamps were exercised



@pytest.mark.parametrize("dynamic", [None, DynamicConfig(enabled=True)])
def test_insert_returns_a_box_holding_every_changed_cell(dynamic):
    g = OccupancyGrid(CFG, (-2.0, -1.0), (60, 70))  # 7 x 6 m: poses and rays leave it, some scans miss it
    boxes, changes = [], 0
    for pose, hits, misses in _random_scans(13, 120):
        before = (g.logodds.copy(), g.last_scan.copy(), None if g.moving is None else g.moving.copy())
        ix0, iy0, ix1, iy1 = insert_scan(g, pose, hits * 0.3, misses * 0.3, dynamic)
        assert 0 <= ix0 and 0 <= iy0 and ix1 <= g.shape[1] and iy1 <= g.shape[0]
        changed = (g.logodds != before[0]) | (g.last_scan != before[1])
        if before[2] is not None:
            changed |= g.moving != before[2]
        outside = np.ones(g.shape, bool)
        outside[iy0:iy1, ix0:ix1] = False
        assert not (changed & outside).any()
        boxes.append(max(ix1 - ix0, 0) * max(iy1 - iy0, 0) / g.logodds.size)
        changes += changed.any()
    assert np.median(boxes) < 0.3 and changes > 80  # tight boxes, most scans changed something
    assert boxes.count(0.0) > 5  # and some scans missed the grid

def test_end_cells_kernel_equals_numpy():
    from hslam.mapping.inserter import _prepare, _prepare_numpy

    grid = OccupancyGrid(CFG, (-5.0, -5.0), (100, 120))
    for pose, hits, misses in _random_scans(3, 40):
        got, want = _prepare(grid, pose, hits, misses), _prepare_numpy(grid, pose, hits, misses)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and got[2] == want[2]
        assert got[1].dtype == want[1].dtype == np.int64


def test_bresenham_closed_form_is_8_connected_and_ends_right():
    rng = np.random.default_rng(1)
    start = np.array([3, -2])
    ends = rng.integers(-30, 30, (200, 2))
    cells, ray = bresenham_cells(start, ends)
    for k in range(len(ends)):
        c = cells[ray == k]
        assert (c[0] == start).all() and (c[-1] == ends[k]).all()
        steps = np.abs(np.diff(c, axis=0))
        assert (steps.max(axis=1) == 1).all()  # one cell per step along the major axis
        assert len(c) == np.abs(ends[k] - start).max() + 1
    line = bresenham_cells(np.array([0, 0]), np.array([[4, 2]]))[0]
    assert line.tolist() == [[0, 0], [1, 1], [2, 1], [3, 2], [4, 2]]  # minor offset rounded half up


def test_single_beam_updates():
    cfg = GridConfig(resolution=1.0, hit_margin=0.0)
    g = OccupancyGrid(cfg, (0.0, 0.0), (3, 10))
    insert_scan(g, np.array([0.5, 1.5, 0.0]), np.array([[5.0, 0.0]]), np.zeros((0, 2)))
    row = g.logodds[1]
    np.testing.assert_allclose(row[:5], cfg.l_miss, rtol=1e-6)
    assert row[5] == pytest.approx(cfg.l_hit) and (row[6:] == 0).all()
    assert g.observed.sum() == 6
    g2 = OccupancyGrid(cfg, (0.0, 0.0), (3, 10))
    insert_scan(g2, np.array([0.5, 1.5, 0.0]), np.zeros((0, 2)), np.array([[5.0, 0.0]]))
    np.testing.assert_allclose(g2.logodds[1, :6], cfg.l_miss, rtol=1e-6)  # a miss frees its cap cell too


def test_hit_margin_spares_the_cells_before_a_return():
    cfg = GridConfig(resolution=1.0, hit_margin=2.0)
    for insert in (insert_scan, insert_scan_reference):
        g = OccupancyGrid(cfg, (0.0, 0.0), (3, 10))
        insert(g, np.array([0.5, 1.5, 0.0]), np.array([[6.0, 0.0]]), np.zeros((0, 2)))
        row = g.logodds[1]
        np.testing.assert_allclose(row[:4], cfg.l_miss, rtol=1e-6)  # cells 0-3 free
        assert (row[4:6] == 0).all() and row[6] == pytest.approx(cfg.l_hit)  # 4, 5 within 2 m of the return
        g = OccupancyGrid(cfg, (0.0, 0.0), (3, 10))
        insert(g, np.array([0.5, 1.5, 0.0]), np.zeros((0, 2)), np.array([[6.0, 0.0]]))
        np.testing.assert_allclose(g.logodds[1, :7], cfg.l_miss, rtol=1e-6)  # a miss has no surface: all free
        # a diagonal ray: 2 m of its length is ceil(2 / sqrt(2)) = 2 major-axis steps
        g = OccupancyGrid(cfg, (0.0, 0.0), (10, 10))
        insert(g, np.array([0.5, 0.5, 0.0]), np.array([[6.0, 6.0]]), np.zeros((0, 2)))
        d = np.diag(g.logodds)
        np.testing.assert_allclose(d[:4], cfg.l_miss, rtol=1e-6)
        assert (d[4:6] == 0).all() and d[6] == pytest.approx(cfg.l_hit)


def test_each_cell_once_per_scan_and_hit_wins():
    cfg = GridConfig(resolution=1.0, hit_margin=0.0)
    g = OccupancyGrid(cfg, (0.0, 0.0), (3, 10))
    pose = np.array([0.5, 1.5, 0.0])
    # two returns in cell 3, one in cell 6 whose beam crosses cell 3
    insert_scan(g, pose, np.array([[2.6, 0.0], [2.9, 0.0], [6.0, 0.0]]), np.zeros((0, 2)))
    row = g.logodds[1]
    assert row[3] == pytest.approx(cfg.l_hit) and row[6] == pytest.approx(cfg.l_hit)
    np.testing.assert_allclose(row[[0, 1, 2, 4, 5]], cfg.l_miss, rtol=1e-6)


def test_fixed_grid_clips_and_growable_grid_grows():
    cfg = GridConfig(resolution=0.5, grow_chunk=1.0)
    fixed = OccupancyGrid(cfg, (0.0, 0.0), (4, 4))
    insert_scan(fixed, np.array([1.0, 1.0, 0.0]), np.array([[10.0, 0.0]]), np.zeros((0, 2)))
    assert fixed.shape == (4, 4) and (fixed.logodds == cfg.l_max).sum() == 0
    np.testing.assert_allclose(fixed.logodds[2, 2:], cfg.l_miss, rtol=1e-6)  # freed up to the edge
    grow = OccupancyGrid(cfg, (0.0, 0.0), (4, 4), growable=True)
    insert_scan(grow, np.array([1.0, 1.0, 0.0]), np.array([[10.0, 0.0]]), np.zeros((0, 2)))
    ix, iy = grow.world_to_cell([[11.0, 1.0]])[0]
    assert grow.contains([[ix, iy]]).all() and grow.logodds[iy, ix] == pytest.approx(cfg.l_hit)


def test_repeated_hits_saturate_at_clamp():
    cfg = GridConfig(resolution=1.0)
    g = OccupancyGrid(cfg, (0.0, 0.0), (3, 10))
    for _ in range(20):
        insert_scan(g, np.array([0.5, 1.5, 0.0]), np.array([[5.0, 0.0]]), np.zeros((0, 2)))
    assert g.logodds[1, 5] == np.float32(cfg.l_max) and g.logodds[1, 0] == np.float32(cfg.l_min)


def test_kernel_runs_without_jit():
    code = ("import numpy as np\n"
            "from tests.test_inserter import _random_scans, CFG\n"
            "from hslam.mapping.grid import OccupancyGrid\n"
            "from hslam.mapping.inserter import insert_scan, insert_scan_reference\n"
            "a = OccupancyGrid(CFG, (-5, -5), (60, 60)); b = OccupancyGrid(CFG, (-5, -5), (60, 60))\n"
            "for s in _random_scans(11, 5):\n"
            "    insert_scan(a, *s); insert_scan_reference(b, *s)\n"
            "assert np.array_equal(a.logodds, b.logodds), 'mismatch'\n"
            "import hslam.mapping.inserter as m; assert not hasattr(m._kernel, 'py_func'), 'jit active'\n")
    run_without_jit(code)
