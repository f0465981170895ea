"""``hslam sim perturb``: real laser, synthetic odometry (``hslam.sim.perturb``): determinism by seed,
the drift model's statistics, re-stamping, and the output read back as a raw log with odometry."""

from __future__ import annotations

import numpy as np
import pytest

from hslam import se2
from hslam.cli import main
from hslam.io import open_log
from hslam.io.carmen import write_carmen_flaser
from hslam.io.trajectory import read_tum
from hslam.sim.perturb import RESTAMP_BASE, DriftModel, drift
from hslam.sim.writer import open_text
from hslam.types import Scan

ZERO = ["--trans", "0", "--xy-per-rad", "0", "--rot", "0", "--walk-deg", "0", "--bias-deg", "0", "--scale", "0"]


def square_path(n: int) -> np.ndarray:
    """A path around a 4 m square: 0.5 m steps along the sides, 90 deg turns in place at the corners."""
    poses, p = [], np.zeros(3)
    for i in range(n):
        poses.append(p.copy())
        p = se2.compose(p, [0.0, 0.0, np.pi / 2] if i % 9 == 8 else [0.5, 0.0, 0.0])
    return np.array(poses)


def write_corrected(path, poses: np.ndarray, stamps: np.ndarray, neff: bool = True) -> list[Scan]:
    """A corrected CARMEN log as the Radish ones are: FLASER pose = odometry fields = ``poses``, NEFF records."""
    rng = np.random.default_rng(3)
    scans = [Scan(index=i, stamp=float(t), ranges=np.round(rng.uniform(0.5, 20.0, 181), 2),
                  angles=np.zeros(181), range_max=80.0, odom=p, pose=p) for i, (t, p) in enumerate(zip(stamps, poses))]
    with open_text(path) as f:
        write_carmen_flaser(f, scans)
        f.write("NEFF 30\n" if neff else "")
    return scans


@pytest.fixture
def corrected(tmp_path):
    poses = square_path(60)
    path = tmp_path / "corrected.log.gz"
    return path, write_corrected(path, poses, 10.0 + 0.5 * np.arange(len(poses)))


def steps_of(odom: np.ndarray) -> np.ndarray:
    """Each odometry step in its previous pose's frame: the noisy steps the model drew."""
    return se2.between(odom[:-1], odom[1:])


def assert_poses_close(a, b, atol: float = 1e-6) -> None:
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[:, 2] = se2.wrap(d[:, 2])
    np.testing.assert_allclose(d, 0.0, atol=atol)


def perturb(log, out, *extra) -> int:
    return main(["sim", "perturb", str(log), "-o", str(out), *extra])


def read_back(path):
    reader = open_log(path)
    scans = list(reader.scans())
    return reader, scans


def test_same_seed_same_file_other_seed_other_file(corrected, tmp_path):
    log, _ = corrected
    for name, seed in (("a", "4"), ("b", "4"), ("c", "5")):
        assert perturb(log, tmp_path / name, "--seed", seed) == 0
    data = {n: (tmp_path / n / "log.clf.gz").read_bytes() for n in "abc"}
    assert data["a"] == data["b"] and data["a"] != data["c"]
    assert (tmp_path / "a" / "ground_truth.tum").read_bytes() == (tmp_path / "c" / "ground_truth.tum").read_bytes()


def test_output_is_a_raw_log_with_the_laser_kept(corrected, tmp_path):
    log, given = corrected
    assert perturb(log, tmp_path / "p", "--seed", "1") == 0
    reader, scans = read_back(tmp_path / "p" / "log.clf.gz")
    assert not reader.has_given_poses and len(scans) == len(given)
    assert all(s.odom is not None and np.array_equal(s.pose, s.odom) for s in scans)
    _, original = read_back(log)
    for a, b in zip(original, scans):
        assert a.stamp == b.stamp
        np.testing.assert_array_equal(a.ranges, b.ranges)
        np.testing.assert_array_equal(a.angles, b.angles)
        np.testing.assert_array_equal(b.T_base_laser, 0.0)
    truth = read_tum(tmp_path / "p" / "ground_truth.tum")
    assert_poses_close(truth.poses, [s.pose for s in given])
    odom = np.array([s.odom for s in scans])
    assert np.hypot(*(odom[-1, :2] - truth.poses[-1, :2])) > 0.01  # it drifted


def test_zero_noise_gives_the_truth(corrected, tmp_path):
    log, given = corrected
    assert perturb(log, tmp_path / "p", "--seed", "2", *ZERO) == 0
    _, scans = read_back(tmp_path / "p" / "log.clf.gz")
    assert_poses_close([s.odom for s in scans], [s.pose for s in given], atol=2e-6)


def test_drift_statistics_match_the_model():
    n = 20000
    model = DriftModel()
    straight = np.column_stack([0.8 * np.arange(n), np.zeros(n), np.zeros(n)])   # 0.8 m steps
    steps = steps_of(drift(straight, model, seed=11))
    d = 0.8
    xy_std, th_std = model.trans * d, np.radians(model.walk_deg) * d
    assert np.std(steps[:, 0]) == pytest.approx(xy_std, rel=0.1)
    assert np.std(steps[:, 1]) == pytest.approx(xy_std, rel=0.1)
    assert np.mean(steps[:, 0]) == pytest.approx((1 + model.scale) * d, abs=3 * xy_std / np.sqrt(n))
    assert np.std(steps[:, 2]) == pytest.approx(th_std, rel=0.1)
    assert np.mean(steps[:, 2]) == pytest.approx(np.radians(model.bias_deg) * d, abs=3 * th_std / np.sqrt(n))
    turn = 0.3                                                                     # turning in place
    spin = np.column_stack([np.zeros(n), np.zeros(n), se2.wrap(turn * np.arange(n))])
    steps = steps_of(drift(spin, model, seed=12))
    assert np.std(steps[:, 0]) == pytest.approx(0.01 * turn, rel=0.1)
    assert np.std(se2.wrap(steps[:, 2] - turn)) == pytest.approx(model.rot * turn, rel=0.1)
    assert np.mean(steps[:, 0]) == pytest.approx(0.0, abs=3 * 0.01 * turn / np.sqrt(n))


def test_non_increasing_stamps_are_restamped(tmp_path, capsys):
    poses = square_path(20)
    stamps = np.full(len(poses), 7.0)
    stamps[10:] = 3.0
    log = tmp_path / "same.log"
    write_corrected(log, poses, stamps)
    assert perturb(log, tmp_path / "p") == 0
    assert "re-stamped" in capsys.readouterr().out
    _, scans = read_back(tmp_path / "p" / "log.clf.gz")
    want = RESTAMP_BASE + np.arange(len(poses))
    np.testing.assert_array_equal([s.stamp for s in scans], want)
    np.testing.assert_array_equal(read_tum(tmp_path / "p" / "ground_truth.tum").stamps, want)


def test_a_log_without_given_poses_is_one_clear_error(tmp_path, capsys):
    log = tmp_path / "raw.log"
    write_corrected(log, square_path(10), np.arange(10.0), neff=False)
    assert perturb(log, tmp_path / "p") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no given poses" in err[0], err
    assert not (tmp_path / "p" / "log.clf.gz").exists()


def test_modes_do_not_mix(tmp_path, corrected):
    assert main(["sim", "office", "-o", str(tmp_path / "o"), "--trans", "0.1"]) == 2
    assert main(["sim", "office", str(corrected[0]), "-o", str(tmp_path / "o")]) == 2
    assert main(["sim", "perturb", str(corrected[0]), "-o", str(tmp_path / "o"), "--scans", "5"]) == 2
    assert main(["sim", "perturb", "-o", str(tmp_path / "o")]) == 2


def test_real_radish_log(datasets, tmp_path):
    log = datasets / "radish" / "edmonton-corrected.log.gz"
    assert perturb(log, tmp_path / "p", "--seed", "0") == 0
    given_reader, given = read_back(log)
    reader, scans = read_back(tmp_path / "p" / "log.clf.gz")
    assert given_reader.has_given_poses and not reader.has_given_poses
    assert len(scans) == len(given) == 340
    assert sum(reader.stats.bad.values()) == 0
    for a, b in zip(given, scans):
        np.testing.assert_array_equal(a.ranges, b.ranges)
        np.testing.assert_array_equal(a.angles, b.angles)
    truth = read_tum(tmp_path / "p" / "ground_truth.tum")
    assert_poses_close(truth.poses, [s.pose for s in given])
    odom = np.array([s.odom for s in scans])
    end = np.hypot(*(odom[-1, :2] - truth.poses[-1, :2]))
    assert 0.5 < end < 50.0, end   # drift of metres over 324 m, as wheel odometry does
