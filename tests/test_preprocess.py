"""Scan -> hit/miss points: classification, caps, cropping, subsampling."""

import numpy as np
import pytest

from conftest import run_without_jit
from hslam.errors import ConfigError
from hslam.options import from_dict
from hslam.preprocess import (PreprocessConfig, classify, matcher_points, scan_points, subsample, subsample_reference,
                              to_frame)
from hslam.types import Scan


def _scan(ranges, range_max=30.0, range_min=0.1):
    r = np.asarray(ranges, dtype=float)
    return Scan(index=0, stamp=0.0, ranges=r, angles=np.linspace(-np.pi / 2, np.pi / 2, r.size),
                range_max=range_max, range_min=range_min)


def test_readings_are_hits_misses_or_dropped():
    s = _scan([1.0, 30.0, 81.9, np.inf, np.nan, -np.inf, -1.0, 0.05, 0.1, 29.99])
    hit, miss = classify(s, PreprocessConfig())
    assert hit.tolist() == [True, False, False, False, False, False, False, False, False, True]
    assert miss.tolist() == [False, True, True, True, False, False, False, False, False, False]


def test_hit_endpoints_and_miss_caps_in_laser_frame():
    s = Scan(index=0, stamp=0.0, ranges=np.array([2.0, 50.0, 3.0]), angles=np.array([0.0, np.pi / 2, np.pi]),
             range_max=40.0)
    pts = scan_points(s, PreprocessConfig(free_cap=7.0))
    np.testing.assert_allclose(pts.hits, [[2.0, 0.0], [-3.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(pts.misses, [[0.0, 7.0]], atol=1e-12)


def test_reader_no_return_range_sets_where_misses_begin(tmp_path):
    """One key says where no-returns begin: reader.no_return_range lowers the scans' range_max, and the
    readings at or above it are misses."""
    import io

    from hslam.io import ReaderConfig, open_log
    from hslam.io.carmen import write_carmen_flaser

    buf = io.StringIO()
    write_carmen_flaser(buf, [Scan(index=0, stamp=1.0, ranges=np.array([5.0, 20.0, 25.0]), angles=np.zeros(3),
                                   range_max=80.0, odom=np.zeros(3), pose=np.zeros(3))])
    (tmp_path / "log.clf").write_text(buf.getvalue())
    (s,) = open_log(tmp_path / "log.clf", ReaderConfig(no_return_range=20.0)).scans()
    assert s.range_max == 20.0
    hit, miss = classify(s, PreprocessConfig())
    assert hit.tolist() == [True, False, False] and miss.tolist() == [False, True, True]
    with pytest.raises(ConfigError, match=r"^config key preprocess\.no_return was merged into reader\.no_return_range"):
        from_dict(PreprocessConfig, {"no_return": 20.0}, "preprocess")


def test_max_range_crops_returns_to_misses_capped_at_max_range():
    s = Scan(index=0, stamp=0.0, ranges=np.array([2.0, 6.0, 50.0]), angles=np.zeros(3), range_max=40.0)
    pts = scan_points(s, PreprocessConfig(max_range=5.0, free_cap=10.0))
    np.testing.assert_allclose(pts.hits, [[2.0, 0.0]])
    np.testing.assert_allclose(pts.misses, [[5.0, 0.0], [5.0, 0.0]])


def test_subsample_kernel_equals_numpy_reference():
    rng = np.random.default_rng(9)
    for n, spread, cell in ((1, 1.0, 0.2), (50, 3.0, 0.5), (2000, 60.0, 0.2), (500, 0.3, 0.1)):
        pts = rng.normal(0, spread, (n, 2)) + rng.uniform(-100, 100, 2)
        pts = np.concatenate([pts, pts[rng.integers(0, n, n // 3)]])  # repeats: ties within a voxel
        got, want = subsample(pts, cell), subsample_reference(pts, cell)
        assert np.array_equal(got, want)


def test_subsample_keeps_one_point_per_voxel_in_order():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2, 2, (500, 2))
    out = subsample(pts, 0.5)
    keys = np.floor(out / 0.5)
    assert len(np.unique(keys, axis=0)) == len(out) == len(np.unique(np.floor(pts / 0.5), axis=0))
    idx = [np.flatnonzero((pts == p).all(axis=1))[0] for p in out]
    assert idx == sorted(idx)  # input order kept
    # every kept point is the first of its voxel
    first = {tuple(k): i for i, k in reversed(list(enumerate(np.floor(pts / 0.5))))}
    assert sorted(first.values()) == idx
    assert subsample(pts, 0.0).shape == pts.shape


def test_matcher_points_are_thinned_hits():
    s = _scan(np.full(361, 1.0))
    assert len(matcher_points(s, PreprocessConfig(matcher_subsample=0.0))) == 361
    assert len(matcher_points(s, PreprocessConfig(matcher_subsample=0.2))) < 40


def test_to_frame_applies_pose():
    out = to_frame(np.array([1.0, 2.0, np.pi / 2]), np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(out, [[1.0, 3.0]], atol=1e-12)


def test_config_rejects_unknown_keys_and_bad_values():
    assert from_dict(PreprocessConfig, {"free_cap": 5}).free_cap == 5.0
    with pytest.raises(ConfigError, match="unknown config key"):
        from_dict(PreprocessConfig, {"freecap": 5})
    with pytest.raises(ConfigError):
        from_dict(PreprocessConfig, {"free_cap": -1.0})


def test_subsample_kernel_without_jit():
    code = ("import numpy as np\n"
            "from hslam import preprocess as p\n"
            "assert not hasattr(p._first_per_voxel, 'py_func'), 'jit active'\n"
            "pts = np.random.default_rng(1).normal(0, 2, (300, 2))\n"
            "assert np.array_equal(p.subsample(pts, 0.3), p.subsample_reference(pts, 0.3)), 'mismatch'\n")
    run_without_jit(code)
