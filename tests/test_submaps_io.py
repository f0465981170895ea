"""A run's submap files (hslam.io.submaps): round trip, with and without the moving layer, as the run writes them."""

from __future__ import annotations

import numpy as np
import pytest

from hslam.io.submaps import SubmapFile, read_submap, read_submaps, submap_path, write_submap


def _submap(seed=0, moving=False) -> SubmapFile:
    rng = np.random.default_rng(seed)
    shape = (7, 11)
    return SubmapFile(logodds=rng.normal(size=shape).astype(np.float32), observed=rng.random(shape) > 0.3,
                      origin=rng.normal(size=2), resolution=0.05, T_world_submap=rng.normal(size=3),
                      T_world_submap_open_loop=rng.normal(size=3),
                      moving=rng.random(shape).astype(np.float32) if moving else None)


@pytest.mark.parametrize("moving", [False, True])
def test_round_trip(tmp_path, moving):
    src = _submap(moving=moving)
    path = submap_path(tmp_path, 3)
    path.parent.mkdir()
    write_submap(path, src)
    assert path.name == "0003.npz" and [p.name for p in path.parent.iterdir()] == ["0003.npz"]  # no temporary
    back = read_submap(path)
    for name in ("logodds", "observed", "origin", "T_world_submap", "T_world_submap_open_loop"):
        a, b = getattr(back, name), getattr(src, name)
        assert a.dtype == b.dtype and (a == b).all(), name
    assert back.resolution == 0.05
    assert (back.moving is None) if not moving else (back.moving == src.moving).all()


def test_read_submaps_in_index_order(tmp_path):
    (tmp_path / "submaps").mkdir()
    for k in (10, 2, 0):
        write_submap(submap_path(tmp_path, k), _submap(seed=k))
    assert [m.resolution for m in read_submaps(tmp_path)] == [0.05] * 3
    assert [float(m.origin[0]) for m in read_submaps(tmp_path)] == [float(_submap(seed=k).origin[0]) for k in (0, 2, 10)]
