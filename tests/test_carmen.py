"""CARMEN reader and writer: round trips, malformed input, RAWLASER odometry interpolation, real logs."""

from __future__ import annotations

import gzip
import io
import logging

import numpy as np
import pytest

from hslam.errors import LogFormatError
from hslam.io import ReaderConfig, guess_format, open_log
from hslam.io.base import OdomSync
from hslam.io.carmen import carmen_stamps, flaser_line, odom_line, write_carmen_flaser
from hslam.types import Scan


def _scans(n=12, beams=180, seed=3, given=True):
    rng = np.random.default_rng(seed)
    odom = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    pose = odom + (rng.normal(0, 0.05, (n, 3)) if given else 0.0)
    return [Scan(index=i, stamp=100.0 + 0.2 * i, ranges=np.round(rng.uniform(0.2, 30, beams), 3),
                 angles=np.zeros(beams), range_max=80.0, odom=odom[i], pose=pose[i],
                 T_base_laser=np.array([0.12, 0.0, 0.0])) for i in range(n)]


def _write(path, scans, gz=False):
    buf = io.StringIO()
    write_carmen_flaser(buf, scans)
    data = buf.getvalue().encode()
    path.write_bytes(gzip.compress(data) if gz else data)
    return path


def _lines(scans):
    buf = io.StringIO()
    write_carmen_flaser(buf, scans)
    return buf.getvalue().splitlines(keepends=True)


@pytest.mark.parametrize("gz", [False, True])
def test_flaser_round_trip(tmp_path, gz):
    src = _scans()
    path = _write(tmp_path / "log.dat", src, gz)  # the name says nothing: the magic decides
    assert guess_format(path) == "carmen"
    reader = open_log(path)
    got = list(reader.scans())
    assert len(got) == len(src)
    for a, b in zip(src, got):
        np.testing.assert_allclose(b.ranges, a.ranges, atol=1e-9)
        np.testing.assert_allclose(b.odom, a.odom, atol=1e-6)
        np.testing.assert_allclose(b.pose, a.pose, atol=1e-6)
        np.testing.assert_allclose(b.T_base_laser, [0.12, 0.0, 0.0])
        assert abs(b.stamp - a.stamp) < 1e-6
    np.testing.assert_allclose(got[0].angles, np.deg2rad(np.arange(-90.0, 90.0)))
    assert [s.index for s in got] == list(range(len(src)))
    info = reader.info().to_json()
    assert info["scans"] == 12 and info["beams"] == 180 and info["has_poses"] and info["has_odometry"]
    assert info["duration_s"] == pytest.approx(2.2)


def test_beam_angle_conventions(tmp_path):
    path = _write(tmp_path / "log", _scans(n=2, beams=361))
    carmen = next(open_log(path).scans()).angles
    np.testing.assert_allclose(carmen, np.deg2rad(np.arange(361) * 0.5 - 90.0))
    spread = next(open_log(path, ReaderConfig(beam_angles="spread", fov_deg=100.0)).scans()).angles
    np.testing.assert_allclose(spread[[0, -1]], np.deg2rad([-50.0, 50.0]))


def test_poses_equal_to_odometry_are_not_given(tmp_path):
    path = _write(tmp_path / "log", _scans(given=False))
    assert not open_log(path).info().has_poses
    assert open_log(path, ReaderConfig(given_poses="yes")).info().has_poses
    with open(path, "a") as f:
        f.write("NEFF 12.5\n")
    info = open_log(path).info()
    assert info.has_poses and info.skipped["NEFF"] == 1


def test_truncated_flaser_line(tmp_path, caplog):
    lines = _lines(_scans(n=5))
    bad = next(i for i, ln in enumerate(lines) if ln.startswith("FLASER") and i > 6)
    lines[bad] = " ".join(lines[bad].split()[:100]) + "\n"
    path = tmp_path / "cut.log"
    path.write_text("".join(lines))
    with pytest.raises(LogFormatError) as e:
        list(open_log(path, ReaderConfig(on_error="strict")).scans())
    assert str(path) in str(e.value) and f":{bad + 1}:" in str(e.value) and "expected 191 fields" in str(e.value)
    reader = open_log(path)
    with caplog.at_level(logging.WARNING, "hslam.io"):
        assert len(list(reader.scans())) == 4
    assert reader.stats.bad["FLASER"] == 1 and f"{path}:{bad + 1}" in caplog.text


def test_cut_last_line(tmp_path):
    text = "".join(_lines(_scans(n=3)))
    path = tmp_path / "cut.log"
    path.write_text(text[: text.rstrip().rfind(" ") - 30])  # the last FLASER loses its tail
    reader = open_log(path)
    assert len(list(reader.scans())) == 2 and reader.stats.bad["FLASER"] == 1


def test_non_numeric_and_garbage_lines(tmp_path):
    lines = _lines(_scans(n=4))
    i = next(i for i, ln in enumerate(lines) if ln.startswith("FLASER"))
    f = lines[i].split()
    f[7] = "abc"
    lines.insert(i + 1, " ".join(f) + "\n")
    lines.insert(0, "hello world 1 2 3\n")
    lines.insert(3, "\x00\x01\x02 ?? garbage\n")
    lines.append("FLASER lots of readings\n")
    path = tmp_path / "g.log"
    path.write_text("# header\n" + "".join(lines))
    with pytest.raises(LogFormatError, match=r"g\.log:\d+: non-numeric field .*'abc'"):
        list(open_log(path, ReaderConfig(on_error="strict")).scans())
    reader = open_log(path)
    assert len(list(reader.scans())) == 4
    assert reader.stats.bad["FLASER"] == 2
    assert reader.stats.skipped["hello"] == 1 and reader.stats.skipped["#comment"] == 3


def test_empty_random_and_laserless_files(tmp_path):
    empty = tmp_path / "empty.log"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        open_log(empty)
    noise = tmp_path / "noise.log"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(LogFormatError, match="unknown log format") as e:
        open_log(noise)
    assert str(noise) in str(e.value)
    odom_only = tmp_path / "odom.log"
    odom_only.write_text("# c\nODOM 0 0 0 0 0 0 1.0 h 1.0\nSYNC x\n")
    with pytest.raises(LogFormatError, match="no FLASER/ROBOTLASER1/RAWLASER1 laser messages"):
        list(open_log(odom_only).scans())


def test_cut_gzip(tmp_path):
    big = _write(tmp_path / "full.gz", _scans(n=200, seed=5), gz=True)
    cut = tmp_path / "cut.gz"
    cut.write_bytes(big.read_bytes()[: big.stat().st_size // 2])
    with pytest.raises(LogFormatError, match="gzip"):
        list(open_log(cut, ReaderConfig(on_error="strict")).scans())
    reader = open_log(cut)
    n = len(list(reader.scans()))
    assert 0 < n < 200 and reader.stats.bad["gzip"] == 1


def _rawlaser(t, n=5, start=-0.5, res=0.25):
    ranges = " ".join(["1.5"] * n)
    return f"RAWLASER1 0 {start} {n * res} {res} 30.0 0.01 0 {n} {ranges} 0 {t} h {t}\n"


def test_rawlaser_odometry_is_interpolated(tmp_path):
    odom = [(0.0, 0.0, 0.0, 3.0), (1.0, 1.0, 2.0, -3.0), (2.0, 3.0, 2.0, -2.5)]
    text = _rawlaser(-1.0)  # before any odometry: waits, then gets the first one
    for t, x, y, yaw in odom:
        text += f"ODOM {x} {y} {yaw} 0 0 0 {t} h {t}\n" + _rawlaser(t + 0.5)
    path = tmp_path / "raw.log"
    path.write_text(text)
    got = list(open_log(path).scans())
    assert [s.stamp for s in got] == [-1.0, 0.5, 1.5, 2.5]
    np.testing.assert_allclose(got[0].odom, [0, 0, 3.0])
    yaw = 3.0 + 0.5 * (2 * np.pi - 6.0)  # unwrapped through pi
    np.testing.assert_allclose(got[1].odom, [0.5, 1.0, yaw - 2 * np.pi * (yaw > np.pi)], atol=1e-12)
    np.testing.assert_allclose(got[2].odom, [2.0, 2.0, -2.75], atol=1e-12)
    np.testing.assert_allclose(got[3].odom, [3.0, 2.0, -2.5])  # after the last: held
    np.testing.assert_allclose(got[1].angles, -0.5 + 0.25 * np.arange(5))
    assert got[1].range_max == 30.0 and got[1].pose is None


def test_odom_sync_buffer_is_bounded():
    sync = OdomSync(max_pending=3)
    released = [p for i in range(5) for p in sync.add_scan(float(i), i)]
    assert [item for item, odom in released] == [0, 1] and all(o is None for _, o in released)
    released = sync.add_odom(10.0, 1.0, 2.0, 0.5)
    assert [item for item, _ in released] == [2, 3, 4]
    np.testing.assert_allclose(released[0][1], [1.0, 2.0, 0.5])


def test_robotlaser_and_rear_laser_choice(tmp_path):
    rl = ("ROBOTLASER1 0 -1.0 2.0 0.5 40.0 0.01 0 5 1 2 3 4 5 0 "
          "1.1 2.0 0.3 1.0 2.0 0.3 0 0 0 0 0 7.0 h 7.0\n")
    rear = "RLASER 3 4 5 6 1 2 3 1 2 3 8.0 h 8.0\n"
    path = tmp_path / "rl.log"
    path.write_text(rl + rear)
    reader = open_log(path)
    (s,) = list(reader.scans())
    np.testing.assert_allclose(s.angles, [-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(s.odom, [1.0, 2.0, 0.3])
    np.testing.assert_allclose(s.T_base_laser, [0.1 * np.cos(0.3), -0.1 * np.sin(0.3), 0.0], atol=1e-12)
    assert s.range_max == 40.0 and reader.stats.skipped["RLASER"] == 1
    (r,) = list(open_log(path, ReaderConfig(laser="rear")).scans())
    np.testing.assert_allclose(r.ranges, [4, 5, 6])
    np.testing.assert_allclose(r.T_base_laser, [0.0, 0.0, np.pi])


def test_corrected_logs(datasets):
    for name, n, beams in [("intel-corrected.log.gz", 910, 180), ("freiburg-079-corrected.log.gz", 4791, 360)]:
        info = open_log(datasets / "corrected" / name).info()
        assert (info.scans, info.beams, info.has_poses, info.format) == (n, [beams], True, "carmen")
        assert sum(v for k, v in info.skipped.items() if k.startswith("bad")) == 0
    s = next(open_log(datasets / "corrected" / "freiburg-079-corrected.log.gz").scans())
    np.testing.assert_allclose(s.T_base_laser, [-0.04, 0.0, 0.0])  # PARAM robot_frontlaser_offset


def test_line_formats():
    ts = carmen_stamps(12.5, "h", 0.25)
    assert ts == "12.500000 h 0.250000"
    assert odom_line([1, 2, 0.5], ts) == "ODOM 1.000000 2.000000 0.500000 0 0 0 12.500000 h 0.250000\n"
    assert odom_line([1, 2, 0.5], ts, velocity=(0.3, -0.1)).split()[4:7] == ["0.300000", "-0.100000", "0.000000"]
    line = flaser_line(np.array([1.0, np.inf, 2.0004]), [1, 2, 3], [4, 5, 6], ts)
    assert line.split()[:5] == ["FLASER", "3", "1.000", "inf", "2.000"] and line.endswith(" 6.000000 " + ts + "\n")
