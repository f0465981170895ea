"""Log-odds grid: config math, cell convention, growth keeping data, crop."""

import numpy as np
import pytest

from hslam.errors import ConfigError
from hslam.mapping.grid import GridConfig, OccupancyGrid, cells_of, grid_extent, world_corners
from hslam.options import from_dict


def test_config_log_odds_and_validation():
    cfg = GridConfig()
    assert cfg.l0 == 0.0
    assert cfg.l_hit == pytest.approx(np.log(0.7 / 0.3))
    assert cfg.l_miss == pytest.approx(np.log(0.4 / 0.6))
    assert GridConfig(p0=0.6, p_hit=0.8).l0 == pytest.approx(np.log(1.5))
    for bad in ({"p_hit": 0.3}, {"p_miss": 0.6}, {"resolution": 0.0}, {"l_min": 0.5}):
        with pytest.raises(ConfigError):
            from_dict(GridConfig, bad)
    with pytest.raises(ConfigError, match="unknown config key"):
        from_dict(GridConfig, {"res": 0.1})


def test_cell_convention_and_round_trip():
    g = OccupancyGrid(GridConfig(resolution=0.5), (-1.0, 2.0), (4, 6))
    cells = g.world_to_cell([[-1.0, 2.0], [-0.51, 2.49], [-0.5, 2.5], [1.99, 3.99], [-1.01, 1.99]])
    assert cells.tolist() == [[0, 0], [0, 0], [1, 1], [5, 3], [-1, -1]]
    assert g.contains(cells).tolist() == [True, True, True, True, False]
    rng = np.random.default_rng(0)
    c = rng.integers(-5, 10, (50, 2))
    assert (g.world_to_cell(g.cell_to_world(c)) == c).all()
    assert g.extent == (-1.0, 2.0, 2.0, 4.0)


def test_probability_prior_and_clamped_values():
    cfg = GridConfig(p0=0.4, p_miss=0.3)
    g = OccupancyGrid(cfg, (0, 0), (2, 2))
    np.testing.assert_allclose(g.probability(), 0.4, rtol=1e-6)
    g.logodds[0, 0] = cfg.l_max
    assert g.probability()[0, 0] == pytest.approx(1 / (1 + np.exp(-3.5)), rel=1e-6)


def test_growth_keeps_data_at_the_same_world_place():
    cfg = GridConfig(resolution=0.1, grow_chunk=1.0)
    g = OccupancyGrid(cfg, (0.0, 0.0), (10, 10), growable=True)
    g.logodds[3, 7] = 1.25
    g.last_scan[3, 7] = 1
    where = g.cell_to_world([[7, 3]])
    assert not g.grow_to([0.0, 0.0], [0.95, 0.95])
    assert g.grow_to([-0.35, 0.2], [2.05, 0.5])
    ix, iy = g.world_to_cell(where)[0]
    assert g.logodds[iy, ix] == np.float32(1.25) and g.observed.sum() == 1
    assert g.world_to_cell([[-0.35, 0.2], [2.05, 0.5]]).min() >= 0
    assert g.contains(g.world_to_cell([[-0.35, 0.2], [2.05, 0.5]])).all()
    assert g.shape == (10, 10 + 4 + 10 + 11 + 10)  # 4 and 11 cells needed, plus a 10-cell chunk each side
    assert np.allclose(g.origin / 0.1, np.round(g.origin / 0.1))  # origin stays on the lattice


def test_crop_returns_observed_box_with_moved_origin():
    g = OccupancyGrid(GridConfig(resolution=0.25), (1.0, -2.0), (20, 30))
    g.logodds[4, 5], g.last_scan[4, 5] = 2.0, 3
    g.logodds[9, 12], g.last_scan[9, 12] = -1.0, 3
    c = g.crop()
    assert c.shape == (6, 8)
    np.testing.assert_allclose(c.origin, [1.0 + 5 * 0.25, -2.0 + 4 * 0.25])
    assert c.logodds[0, 0] == 2.0 and c.logodds[5, 7] == -1.0
    assert c.observed.sum() == 2 and not c.growable
    m = g.crop(margin=100)
    assert m.shape == g.shape and np.array_equal(m.origin, g.origin)
    g.moving = np.zeros(g.shape, np.float32)
    v, c = g.crop(copy=False), g.crop()  # views for a picture of a city's mosaic; copies by default
    for a, b, whole in ((v.logodds, c.logodds, g.logodds), (v.last_scan, c.last_scan, g.last_scan),
                        (v.moving, c.moving, g.moving)):
        assert np.array_equal(a, b) and np.shares_memory(a, whole) and not np.shares_memory(b, whole)
    assert np.array_equal(v.origin, c.origin)
    # nothing observed (a stretch of scans without returns): the centre cell, unobserved
    e = OccupancyGrid(GridConfig(), (0, 0), (3, 5)).crop(margin=0)
    assert e.shape == (1, 1) and not e.observed.any()
    np.testing.assert_allclose(e.origin, [2 * 0.05, 1 * 0.05])


def test_around_centres_the_grid():
    g = OccupancyGrid.around(GridConfig(resolution=0.05), (3.02, -7.01), 4.0)
    assert g.shape == (80, 80)
    x0, y0, x1, y1 = g.extent
    assert x0 < 3.02 < x1 and y0 < -7.01 < y1 and abs((x0 + x1) / 2 - 3.02) < 0.1


def test_from_arrays_takes_the_arrays_and_checks_them():
    cfg = GridConfig(resolution=0.5)
    lo, seen = np.full((3, 4), 1.5, np.float32), np.ones((3, 4), np.int32)
    g = OccupancyGrid.from_arrays(cfg, (1.0, 2.0), lo, seen)
    assert g.logodds is lo and g.last_scan is seen and g.shape == (3, 4) and not g.growable
    assert g.extent == (1.0, 2.0, 3.0, 3.5) and g.moving is None and g.scans_inserted == 0
    with pytest.raises(ValueError):
        OccupancyGrid.from_arrays(cfg, (0, 0), lo.astype(np.float64), seen)
    with pytest.raises(ValueError):
        OccupancyGrid.from_arrays(cfg, (0, 0), lo, seen[:2])


def test_extent_corners_and_cells_are_the_grids():
    g = OccupancyGrid(GridConfig(resolution=0.5), (-1.0, 2.0), (4, 6))
    assert grid_extent(g.origin, g.shape, g.resolution) == g.extent
    pts = np.random.default_rng(1).uniform(-3, 5, (40, 2))
    assert (cells_of(pts, g.origin, g.resolution) == g.world_to_cell(pts)).all()
    np.testing.assert_allclose(world_corners(g.extent, [0.0, 0.0, 0.0]), [[-1, 2], [2, 2], [2, 4], [-1, 4]])
    T = np.array([10.0, -5.0, np.pi / 2])  # a quarter turn: (x, y) -> (10 - y, -5 + x)
    np.testing.assert_allclose(world_corners(g.extent, T), [[8, -6], [8, -3], [6, -3], [6, -6]], atol=1e-12)
