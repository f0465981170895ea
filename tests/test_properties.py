"""Property-based tests (hypothesis): the SE(2) algebra, and the CARMEN reader on random valid
logs (round trip) and on randomly corrupted ones (only ``HslamError`` in strict mode, nothing in skip mode)."""

from __future__ import annotations

import io

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hslam import se2
from hslam.errors import HslamError
from hslam.io import ReaderConfig, open_log
from hslam.io.carmen import write_carmen_flaser
from hslam.types import Scan

SETTINGS = settings(max_examples=60, deadline=None)
coord = st.floats(-1e3, 1e3, allow_nan=False)
angle = st.floats(-20.0, 20.0, allow_nan=False)
pose = st.tuples(coord, coord, angle).map(np.array)


def _close(a, b, tol=1e-6):
    d = np.asarray(a, float) - np.asarray(b, float)
    d[..., 2] = se2.wrap(d[..., 2])
    return np.max(np.abs(d)) <= tol


@SETTINGS
@given(pose, pose, pose)
def test_compose_is_associative(a, b, c):
    assert _close(se2.compose(se2.compose(a, b), c), se2.compose(a, se2.compose(b, c)), 1e-6)


@SETTINGS
@given(pose, pose)
def test_inverse_and_between(a, b):
    assert _close(se2.compose(a, se2.inverse(a)), np.zeros(3), 1e-9)
    assert _close(se2.compose(se2.inverse(a), a), np.zeros(3), 1e-9)
    assert _close(se2.inverse(se2.inverse(a)), a, 1e-9)
    assert _close(se2.between(a, b), se2.compose(se2.inverse(a), b), 1e-9)
    assert _close(se2.compose(a, se2.between(a, b)), b, 1e-9)
    assert _close(se2.between(a, b), se2.inverse(se2.between(b, a)), 1e-9)


@SETTINGS
@given(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=1, max_size=20))
def test_wrap_range(thetas):
    t = np.array(thetas + [np.pi, -np.pi, 3 * np.pi, -3 * np.pi])
    w = se2.wrap(t)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    assert np.allclose(np.sin(w), np.sin(t), atol=1e-9) and np.allclose(np.cos(w), np.cos(t), atol=1e-9)
    assert se2.wrap(-np.pi) == np.pi and all(se2.wrap(float(x)) == v for x, v in zip(t, w))


@SETTINGS
@given(angle)
def test_quaternion_round_trip(theta):
    q = se2.quaternion_from_yaw(theta)
    assert abs(sum(float(c) ** 2 for c in q) - 1.0) < 1e-12
    assert abs(se2.wrap(se2.yaw_from_quaternion(*q) - theta)) < 1e-9
    neg = [-float(c) for c in q]  # q and -q are one rotation
    assert abs(se2.wrap(se2.yaw_from_quaternion(*neg) - theta)) < 1e-9


# --- readers ------------------------------------------------------------------------------------
@st.composite
def valid_logs(draw, n: int | None = None):
    """``n`` (default 1-12) scans with increasing stamps, plausible odometry steps, ranges in (0, 80) m."""
    n = draw(st.integers(1, 12)) if n is None else n
    beams = draw(st.sampled_from([1, 5, 180, 181, 361]))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    stamps = draw(st.floats(0, 1e9)) + np.cumsum(rng.uniform(0.01, 1.0, n))
    odom = np.cumsum(rng.uniform(-0.3, 0.3, (n, 3)), axis=0)
    odom[:, 2] = se2.wrap(odom[:, 2])
    return [Scan(index=i, stamp=float(stamps[i]), ranges=np.round(rng.uniform(0.01, 79.9, beams), 3),
                 angles=np.zeros(beams), range_max=80.0, odom=odom[i], pose=odom[i] + 0.01,
                 T_base_laser=np.array([draw(st.floats(-1, 1)), 0.0, 0.0])) for i in range(n)]


def _text(scans) -> str:
    buf = io.StringIO()
    write_carmen_flaser(buf, scans)
    return buf.getvalue()


@SETTINGS
@given(valid_logs())
def test_flaser_round_trip(tmp_path_factory, scans):
    path = tmp_path_factory.mktemp("rt") / "log"
    path.write_text(_text(scans))
    reader = open_log(path, ReaderConfig(on_error="strict"))
    got = list(reader.scans())
    assert len(got) == len(scans) and [s.index for s in got] == list(range(len(scans)))
    for a, b in zip(scans, got):
        assert b.stamp == float(f"{a.stamp:.6f}")
        np.testing.assert_allclose(b.ranges, a.ranges, atol=5e-4)
        assert _close(b.odom, a.odom, 1e-6) and _close(b.pose, a.pose, 1e-6)
        assert abs(b.T_base_laser[0] - round(scans[0].T_base_laser[0], 6)) < 1e-9
    assert not reader.stats.bad and not reader.stats.notes


@st.composite
def corruptions(draw):
    """A valid 12-scan log and up to 5 edits: a byte replaced, a byte deleted, or the last 5 % cut."""
    text = _text(draw(valid_logs(n=12)))  # drawn at 12, not filtered to 12: Hypothesis fails a test that discards most draws
    data = bytearray(text.encode())
    for _ in range(draw(st.integers(1, 5))):
        i = draw(st.integers(0, len(data) - 1))
        op = draw(st.sampled_from(["replace", "delete", "cut"]))
        if op == "replace":
            data[i] = draw(st.sampled_from(b" \n\x00-.e+9xn#\xff")) if draw(st.booleans()) else draw(st.integers(0, 255))
        elif op == "delete":
            del data[i]
        else:
            del data[max(i, len(data) * 19 // 20):]
    return bytes(data)


@settings(max_examples=80, deadline=None)
@given(corruptions())
def test_corrupt_logs_raise_only_hslam_errors(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("bad") / "log"
    path.write_bytes(data)
    try:
        list(open_log(path, ReaderConfig(format="carmen", on_error="strict")).scans())
    except HslamError:
        pass
    reader = open_log(path, ReaderConfig(format="carmen"))
    scans = list(reader.scans())  # skip mode: 5 edits break a few of the 12 scans, so it never raises
    assert len(scans) >= 2
    assert np.all(np.diff([s.stamp for s in scans]) > 0)
    assert all(np.isfinite(s.odom).all() and s.n_beams > 0 for s in scans)
