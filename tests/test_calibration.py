"""Odometry time-offset estimation."""

import numpy as np
import pytest

from hslam.runner.calibration import best_offset, estimate_time_offset
from hslam.config import Config
from hslam.io import open_log


def _turning(tau: float, n: int = 400, seed: int = 0):
    """Heading of a robot turning back and forth, and its odometry delayed by ``tau``."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.1, 0.3, n))
    yaw = lambda s: 0.8 * np.sin(0.7 * s) + 0.3 * np.sin(2.3 * s)  # noqa: E731
    return t, yaw(t) + rng.normal(0, 1e-3, n), yaw(t - tau)


@pytest.mark.parametrize("tau", [-0.15, -0.05, 0.0, 0.08, 0.2])
def test_planted_offset_is_recovered(tau):
    t, slam, odom = _turning(tau)
    # odometry read at stamp + offset should match: offset = +tau undoes a delay of tau
    found, ratio = best_offset(t, slam, odom, max_offset=0.3)
    assert found == pytest.approx(tau, abs=0.015)
    assert (ratio < 0.9) == (tau != 0.0)


def test_no_gain_means_no_offset():
    t, slam, _ = _turning(0.0)
    found, ratio = best_offset(t, slam, slam.copy(), max_offset=0.3)
    assert found == 0.0 and ratio == pytest.approx(1.0)


@pytest.mark.realdata
@pytest.mark.parametrize("name, expected", [("fr079", -0.12), ("intel", 0.0)])
def test_real_logs(datasets, name, expected):
    cfg = Config()
    reader = open_log(datasets / "freiburg" / f"{name}.bag", cfg.reader)
    tau, _ = estimate_time_offset(reader, cfg, seconds=120.0, max_offset=0.3)
    assert tau == pytest.approx(expected, abs=0.02)  # measured: fr079's odometry lags ~0.12 s
