"""TUM / KITTI trajectory formats: round trips, format guessing, malformed rows."""

from __future__ import annotations

import io

import numpy as np
import pytest

from hslam.errors import FormatError
from hslam.io.trajectory import TumWriter, read_kitti, read_trajectory, read_tum, write_kitti, write_tum
from hslam.types import Trajectory


def _traj(n=50, seed=0):
    rng = np.random.default_rng(seed)
    stamps = 1134864645.90321 + np.cumsum(rng.uniform(0.05, 0.5, n))
    poses = np.column_stack([rng.uniform(-600, 600, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    return Trajectory(stamps, poses)


def _wrap_diff(a, b):
    return np.angle(np.exp(1j * (a - b)))


def test_tum_round_trip_stringio():
    t = _traj()
    buf = io.StringIO()
    write_tum(buf, t)
    buf.seek(0)
    r = read_tum(buf)
    np.testing.assert_allclose(r.stamps, t.stamps, atol=1e-6, rtol=0)  # %.6f keeps microseconds at 1e9 s
    np.testing.assert_allclose(r.poses[:, :2], t.poses[:, :2], atol=1e-5)
    np.testing.assert_allclose(_wrap_diff(r.poses[:, 2], t.poses[:, 2]), 0, atol=1e-8)


def test_tum_rows_are_planar_with_yaw_quaternion():
    buf = io.StringIO()
    write_tum(buf, Trajectory(np.array([12.5]), np.array([[1.0, 2.0, np.pi / 2]])))
    v = [float(x) for x in buf.getvalue().split()]
    assert v[0] == 12.5 and v[1:4] == [1.0, 2.0, 0.0]
    np.testing.assert_allclose(v[4:], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-9)


def test_kitti_round_trip_and_matrix_layout():
    t = _traj(seed=1)
    buf = io.StringIO()
    write_kitti(buf, t)
    first = [float(x) for x in buf.getvalue().splitlines()[0].split()]
    x, y, th = t.poses[0]
    np.testing.assert_allclose(first, [np.cos(th), -np.sin(th), 0, x, np.sin(th), np.cos(th), 0, y, 0, 0, 1, 0],
                               rtol=1e-8, atol=1e-8)
    buf.seek(0)
    r = read_kitti(buf, stamps=t.stamps)
    np.testing.assert_array_equal(r.stamps, t.stamps)
    np.testing.assert_allclose(r.poses[:, :2], t.poses[:, :2], atol=1e-5)
    np.testing.assert_allclose(_wrap_diff(r.poses[:, 2], t.poses[:, 2]), 0, atol=1e-7)
    buf.seek(0)
    np.testing.assert_array_equal(read_kitti(buf).stamps, np.arange(len(t)))


def test_kitti_with_stamps_file_and_guess(tmp_path):
    t = _traj(n=7, seed=2)
    write_kitti(tmp_path / "p.txt", t.poses)
    (tmp_path / "times.txt").write_text("".join(f"{s:.6f}\n" for s in t.stamps))
    r = read_trajectory(tmp_path / "p.txt", stamps=tmp_path / "times.txt")
    np.testing.assert_allclose(r.stamps, t.stamps, atol=1e-6)
    (tmp_path / "short.txt").write_text("1\n2\n")
    with pytest.raises(FormatError, match="7 poses but 2 stamps"):
        read_kitti(tmp_path / "p.txt", stamps=tmp_path / "short.txt")


def test_path_write_is_atomic_and_guessed(tmp_path):
    t = _traj(n=5)
    path = tmp_path / "sub" / "t.tum"
    write_tum(path, t)
    assert [p.name for p in path.parent.iterdir()] == ["t.tum"]  # no temporary left behind
    np.testing.assert_allclose(read_trajectory(path).poses[:, :2], t.poses[:, :2], atol=1e-5)


def test_comments_and_blank_lines_are_skipped():
    r = read_tum(io.StringIO("# t x y z qx qy qz qw\n\n1 0 0 0 0 0 0 1\n  \n2 1 0 0 0 0 0 1\n"))
    np.testing.assert_array_equal(r.stamps, [1, 2])


@pytest.mark.parametrize("text, match", [
    ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", r"<stream>:2: 7 fields; TUM rows are 8 numbers"),
    ("1 0 0 0 0 0 0 1\n# c\n2 a 0 0 0 0 0 1\n", r":3: not a number .*TUM rows are 8 numbers"),
    ("1 0 0 0 0 0 0 1\n2 nan 0 0 0 0 0 1\n", r":2: non-finite"),
    ("1 0 0 0 0 0 0 1\n3 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n", r":3: stamp 2.000000 is before .*non-decreasing"),
])
def test_malformed_tum_rows(text, match):
    with pytest.raises(FormatError, match=match):
        read_tum(io.StringIO(text))


def test_malformed_kitti_row_names_file(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"bad.txt:2: 11 fields; KITTI rows are 12 numbers"):
        read_kitti(p)


def test_guess_rejects_other_column_counts(tmp_path):
    p = tmp_path / "x.txt"
    p.write_text("# header\n1 2 3\n")
    with pytest.raises(FormatError, match="first row has 3 fields"):
        read_trajectory(p)


def test_streamed_tum_rows_are_write_tums():
    t = _traj(n=20, seed=4)
    whole, streamed = io.StringIO(), io.StringIO()
    write_tum(whole, t)
    w = TumWriter(streamed)
    for stamp, pose in zip(t.stamps, t.poses):
        w.write(float(stamp), pose)
    assert streamed.getvalue() == whole.getvalue()
