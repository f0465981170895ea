"""Motion priors without wheel odometry: the constant-velocity model's timing, the
velocity candidate of local SLAM, its wide heading search, and a lidar-only run on a real log."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hslam.config import Config
from hslam.eval.metrics import relations_error
from hslam.io import open_log
from hslam.io.relations import read_relations
from hslam.local_slam import LocalConfig, LocalSLAM
from hslam.mapping.grid import GridConfig
from hslam.mapping.submaps import SubmapConfig
from hslam.matching.search import MatcherConfig
from hslam.odometry import ConstantVelocity, OdometryConfig, make_odometry
from hslam.runner.slam import run_slam
from hslam.preprocess import PreprocessConfig
from hslam.se2 import wrap
from hslam.types import Scan, Trajectory

STEP = np.array([0.1, 0.0, np.radians(3.0)])


def _scan(i: int, stamp: float) -> Scan:
    return Scan(i, stamp, np.full(4, 5.0), np.linspace(-1, 1, 4), 30.0)


def _deltas(stamps, timing="auto"):
    cv = ConstantVelocity(OdometryConfig(velocity_timing=timing))
    return [cv.step(_scan(i, t), None if i == 0 else STEP)[0] for i, t in enumerate(stamps)]


def test_first_scan_and_unknown_motion_predict_standstill():
    cv = ConstantVelocity(OdometryConfig())
    delta, cov = cv.step(_scan(0, 0.0), STEP)
    np.testing.assert_array_equal(delta, STEP)  # a motion is given: it is repeated
    delta, cov = cv.step(_scan(1, 0.2), None)   # after a rejected match there is none
    np.testing.assert_array_equal(delta, np.zeros(3))
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_regular_stamps_scale_by_the_gap():
    stamps = list(np.arange(10) * 0.2) + [1.8 + 0.4]  # the last scan comes after a dropped one
    deltas = _deltas(stamps)
    np.testing.assert_allclose(deltas[5], STEP, atol=1e-9)
    np.testing.assert_allclose(deltas[-1], 2 * STEP, atol=1e-9)


def test_jittering_stamps_repeat_the_step_per_scan():
    # Intel's stamps: 1 ms and 0.3-0.6 s apart while the scans come at a steady rate
    rng = np.random.default_rng(0)
    gaps = np.where(np.arange(30) % 2 == 0, 0.001, rng.uniform(0.3, 0.6, 30))
    stamps = np.concatenate([[0.0], np.cumsum(gaps)])
    for delta in _deltas(stamps)[1:]:
        np.testing.assert_array_equal(delta, STEP)
    scaled = _deltas(stamps, timing="stamps")  # told to trust the stamps, it scales
    assert not all(np.allclose(d, STEP) for d in scaled[6:])


def test_the_guessed_translation_is_smoothed_over_seconds_not_the_last_step():
    """In a corridor the matches wander along it (0.3, 0.1, 0.3 m ...) while the robot drives on at 0.2 m a
    scan: the guess stays near 0.2 m with velocity_smoothing_s, and is the last step without. Its heading
    is the last step's. After the robot stops, the guess decays within a few time constants."""
    period, tau = 0.5, 3.0
    wander = [np.array([0.3 if i % 2 else 0.1, 0.0, np.radians(i % 3)]) for i in range(40)]
    for smoothing in (tau, 0.0):
        cv = ConstantVelocity(OdometryConfig(velocity_smoothing_s=smoothing, velocity_timing="scans"))
        guesses = [cv.step(_scan(i, i * period), m)[0] for i, m in enumerate(wander)]
        late = np.array(guesses[20:])
        np.testing.assert_allclose(late[:, 2], [m[2] for m in wander[20:]])  # heading: the last step's
        if smoothing:
            assert np.abs(late[:, 0] - 0.2).max() < 0.03
        else:
            np.testing.assert_allclose(late[:, 0], [m[0] for m in wander[20:]])
    cv = ConstantVelocity(OdometryConfig(velocity_smoothing_s=tau, velocity_timing="scans"))
    for i in range(20):
        cv.step(_scan(i, i * period), np.array([0.2, 0.0, 0.0]))
    stops = [cv.step(_scan(20 + i, (20 + i) * period), np.zeros(3))[0][0] for i in range(int(4 * tau / period))]
    assert stops[0] > 0.15 and stops[-1] < 0.2 * np.exp(-3.0)  # a robot does not stop in one scan period


@pytest.mark.parametrize("name", ["wheel", "constant_velocity", "kiss_icp"])
def test_every_source_declares_the_interface(name):
    """Every source in SOURCES is an OdometrySource and declares each of its flags itself (local SLAM and the
    pipeline read them without a default); the flags have the declared types."""
    import typing

    from hslam.odometry import SOURCES, OdometrySource

    assert set(SOURCES) == {"wheel", "constant_velocity", "kiss_icp"}  # a new source: add it above
    if name == "kiss_icp":
        pytest.importorskip("kiss_icp")
    cls = SOURCES[name]
    source = cls(OdometryConfig())
    assert isinstance(source, OdometrySource)
    flags = {k: v for k, v in typing.get_type_hints(OdometrySource).items() if k != "cfg"}
    assert {"name", "lidar_only", "measures_standstill", "repeats_last_motion", "velocity_candidate",
            "checkpointable"} <= set(flags)
    for flag in flags:
        assert flag in vars(cls), f"{cls.__name__} does not declare {flag}"
    assert source.name == name and isinstance(source.cfg, OdometryConfig)
    for flag in ("lidar_only", "measures_standstill", "repeats_last_motion", "checkpointable"):
        assert isinstance(getattr(source, flag), bool), flag
    assert source.velocity_candidate in typing.get_args(flags["velocity_candidate"])
    for method in ("step", "to_state", "restore"):
        assert callable(getattr(source, method))


@pytest.mark.parametrize("source, mode", [("kiss_icp", "always"), ("wheel", "never"),
                                          ("constant_velocity", "never")])
def test_velocity_candidate_auto(source, mode):
    odometry = make_odometry(OdometryConfig(source=source), has_odometry=True)
    local = LocalSLAM(LocalConfig(), SubmapConfig(), GridConfig(), MatcherConfig(), PreprocessConfig(), odometry)
    assert local._velocity_mode == mode
    forced = LocalSLAM(LocalConfig(velocity_candidate="on_failure"), SubmapConfig(), GridConfig(),
                       MatcherConfig(), PreprocessConfig(), odometry)
    assert forced._velocity_mode == ("never" if source == "constant_velocity" else "on_failure")


@pytest.mark.realdata
def test_lidar_only_mit_csail(datasets):
    """The default config with the wheel odometry ignored (constant velocity, the lidar-only default), loops on.

    Issue 15: all relations within 1.5x of the wheel-odometry run (0.0305 m; <= 10 s 0.0275 m). Measured
    at 96266ee: 0.0272 m, <= 10 s 0.0253 m."""
    cfg = Config()
    cfg = dataclasses.replace(cfg, odometry=dataclasses.replace(cfg.odometry, source="constant_velocity"))
    folder = datasets / "freiburg"
    result = run_slam(open_log(folder / "mit-csail.bag", cfg.reader), cfg)
    relations = read_relations(folder / "mit-csail.relations")
    traj = Trajectory(result.stamps, result.world_poses())
    local = relations_error(traj, relations, max_span=10.0)
    every = relations_error(traj, relations)
    assert local.missing == 0 and every.missing == 0
    assert local.trans_abs_mean <= 0.032, local.to_json()
    assert every.trans_abs_mean <= 1.5 * 0.0305, every.to_json()


def _room_scan(i: int, pose, segs) -> Scan:
    """A 180-beam, 1 deg laser (Intel's) at ``pose`` in the test room, no-returns at its 8 m range."""
    from test_correlative import ray_cast

    pts = ray_cast(segs, pose, n_beams=360, max_range=8.0)
    angles = np.radians(np.arange(-90.0, 90.0))
    ang = np.arctan2(pts[:, 1], pts[:, 0])
    ranges = np.full(angles.shape, 8.0)
    for a, r in zip(ang, np.hypot(pts[:, 0], pts[:, 1])):
        k = int(round(np.degrees(a))) + 90
        if 0 <= k < 180 and abs(np.degrees(a) - (k - 90)) < 1e-6:
            ranges[k] = r
    return Scan(i, 0.2 * i, ranges, angles, 8.0)


def _track(headings_deg, wide_deg, stale=()):
    """Heading errors (deg) of lidar-only local SLAM (constant velocity) on a robot turning in place in the room;
    the scans at ``stale`` indices are taken at the heading of the scan two before (delivered late)."""
    from test_correlative import room_segments

    segs = room_segments()
    cfg = LocalConfig(lidar_heading_window_deg=wide_deg)
    local = LocalSLAM(cfg, SubmapConfig(), GridConfig(), MatcherConfig(), PreprocessConfig(),
                      make_odometry(OdometryConfig(source="constant_velocity"), has_odometry=False))
    start, errors = np.array([3.3, 2.9, 0.0]), []
    for i, h in enumerate(headings_deg):
        true = np.radians(headings_deg[i - 2] if i in stale else h)
        rec, _ = local.process(_room_scan(i, start + [0.0, 0.0, true], segs))
        errors.append(np.degrees(abs(wrap(rec.T_submap_laser[2] - (true - start[2])))))
    return np.array(errors)


# turns of 5-25 deg between scans, starting and stopping abruptly (as Intel's robot does)
TURNS = np.cumsum([0, 0, 0, 25, 25, 25, 0, 0, -20, -20, 5, 25, 0, 0])


def test_lidar_only_follows_turns_in_place():
    """A constant-velocity prior is 25 deg wrong at each start and stop of a turn: the wide heading search
    around the zero-motion and constant-velocity hypotheses follows; the plain window around the prior does not."""
    assert _track(TURNS, 30.0).max() < 1.0
    assert _track(TURNS, 0.0).max() > 5.0


def test_lidar_only_recovers_from_a_late_scan():
    """A scan taken two scans earlier (Intel delivers some late): matched where it was taken, and the next one
    found again from the pose before it."""
    errors = _track(TURNS, 30.0, stale=(5,))
    assert errors.max() < 1.0
