"""SubmapStore: compact storage, spilling past the memory budget, loading back."""

import dataclasses

import numpy as np
import pytest

from hslam.config import Config
from hslam.errors import HslamError
from hslam.io import open_log
from hslam.mapping.grid import GridConfig, OccupancyGrid
from hslam.mapping.store import SubmapStore
from hslam.runner.slam import run_slam


def _grid(seed: int) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    g = OccupancyGrid(GridConfig(), (rng.uniform(-5, 5), rng.uniform(-5, 5)), (120, 150))
    g.logodds[:] = rng.uniform(-2.0, 3.5, g.shape).astype(np.float32)
    g.last_scan[rng.random(g.shape) < 0.6] = 3
    if seed % 2 == 0:  # a moving-object layer (hslam.mapping.dynamic) on some of them
        g.moving = rng.integers(0, 11, g.shape).astype(np.float32)
    return g


def test_spilled_submaps_come_back_the_same():
    grids = [_grid(k) for k in range(6)]
    store = SubmapStore(GridConfig(), budget_mb=0.1)  # room for about one grid
    for g in grids:
        store.append(g)
    assert store.spills >= 4 and len(store) == 6
    for k in [0, 5, 2, 2, 4, 1]:
        back = store[k]
        np.testing.assert_array_equal(back.observed, grids[k].observed)
        np.testing.assert_allclose(back.logodds, grids[k].logodds, atol=2e-3)  # float16
        np.testing.assert_array_equal(back.origin, grids[k].origin)
        if grids[k].moving is None:
            assert back.moving is None
        else:
            np.testing.assert_array_equal(back.moving, grids[k].moving)
    assert store.loads > 0
    assert store.get(0, moving=False).moving is None  # the loop closer's load: log-odds only
    np.testing.assert_array_equal(store.get(0, moving=False).logodds, store[0].logodds)


def test_a_sparse_moving_layer_counts_little_against_the_budget():
    """A moving layer with evidence in a few cells costs their indices and values, not a dense grid."""
    g = _grid(1)
    g.moving = np.zeros(g.shape, np.float32)
    g.moving[5, 7], g.moving[100, 149] = 3.0, 10.0
    store = SubmapStore(GridConfig(), budget_mb=10.0)
    store.append(g)
    plain = g.logodds.size * 3  # float16 log-odds + observed mask
    assert store.resident_nbytes <= plain + 2 * 10
    np.testing.assert_array_equal(store[0].moving, g.moving)


def test_a_checkpointed_dense_moving_layer_is_read(tmp_path):
    """Submap files of a checkpoint written while the layer was stored dense still load."""
    g = _grid(2)
    store = SubmapStore(GridConfig(), budget_mb=0.0, directory=tmp_path)
    store.append(g)
    store.append(_grid(4))  # pushes grid 0 out of memory: the next read of it is its file's
    path = tmp_path / "00000.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in ("logodds", "observed")}
    np.savez(path, **arrays, moving=g.moving.astype(np.float16))
    loads = store.loads
    np.testing.assert_array_equal(store[0].moving, g.moving)
    assert store.loads == loads + 1
    np.savez(path, **arrays, moving=g.moving.astype(np.float32))  # not as any hslam stored it
    store.append(_grid(6))
    with pytest.raises(HslamError, match="not submap 0 as this run stored it"):
        store[0]


def test_observed_queries_without_loading():
    g = _grid(3)
    store = SubmapStore(GridConfig(), budget_mb=0.0)
    store.append(g)
    store.append(_grid(4))  # pushes grid 0 out of memory
    loads = store.loads
    meta = store.meta[0]
    pts = g.cell_to_world(np.array([[10, 20], [149, 119], [0, 0], [77, 3]]))
    np.testing.assert_array_equal(meta.observed_at(pts), g.observed[[20, 119, 0, 3], [10, 149, 0, 77]])
    assert not meta.observed_at(np.array([[1e3, 1e3]]))[0]
    assert meta.observed_near(pts[0], 0.2) and store.loads == loads


def test_memory_budget_does_not_change_the_result(datasets):
    base = Config()
    tight = dataclasses.replace(base, store=dataclasses.replace(base.store, budget_mb=1.0))
    log = datasets / "freiburg" / "mit-csail.bag"
    a = run_slam(open_log(log, base.reader), base)
    b = run_slam(open_log(log, tight.reader), tight)
    assert b.counts["submaps_spilled"] > 0 and a.counts["submaps_spilled"] == 0
    np.testing.assert_array_equal(a.world_poses(), b.world_poses())


def test_observed_within_widens_the_screen_by_the_slack():
    """Loop screening under an uncertain prediction: a point counts when an observed cell lies within
    about ``slack`` of it; below one block the answer is the exact cell test, and it never says no
    where a point is within ``slack`` (chessboard) of an observed cell."""
    import numpy as np

    from hslam.mapping.store import SubmapMeta

    obs = np.zeros((100, 120), bool)
    obs[40:50, 60:70] = True  # observed: x in [3.0, 3.5), y in [2.0, 2.5) at 0.05 m
    meta = SubmapMeta(np.zeros(2), obs.shape, 0.05, np.packbits(obs, axis=1))
    pts = np.array([[3.2, 2.2], [4.2, 2.2], [5.2, 2.2], [10.0, 10.0], [-1.0, 2.2]])  # 0, 0.7, 1.7, ~8.6, 4.0 m away
    np.testing.assert_array_equal(meta.observed_within(pts, 0.1), meta.observed_at(pts))
    np.testing.assert_array_equal(meta.observed_within(pts, 1.0), [True, True, False, False, False])
    np.testing.assert_array_equal(meta.observed_within(pts, 2.5), [True, True, True, False, False])
    np.testing.assert_array_equal(meta.observed_within(pts, 5.0), [True, True, True, False, True])
