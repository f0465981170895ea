"""Where the scans do not fix the position (a featureless corridor), local SLAM follows the wheel odometry there,
and the odometry's scale error grows with that path: the link to the next submap carries it
(``submaps.drift_odometry_scale``; the share from ``hslam.matching.correlative.prior_share``)."""

from __future__ import annotations

import numpy as np

from hslam.mapping.grid import GridConfig
from hslam.mapping.submaps import Submap, SubmapConfig
from hslam.runner import checkpoint


def _walked(cfg: SubmapConfig) -> Submap:
    sub = Submap(0, cfg, GridConfig(resolution=0.5))
    for k in range(11):
        sub.record(k, np.array([1.0 if k else 0.0, 0.0, 0.0]))
    return sub


def test_the_motion_the_odometry_decided_widens_the_link_along_it(tmp_path):
    sub = _walked(SubmapConfig())
    before = sub.successor_covariance()
    for _ in range(10):  # ten 1 m steps along x, the scans deciding none of x and all of y
        sub.add_prior_motion([1.0, 0.0])
    added = sub.successor_covariance() - before
    # 2 % of the 10 m the odometry decided, as a std along x: a scale error, not a random walk
    np.testing.assert_allclose(added, np.diag([(0.02 * 10.0) ** 2, 0.0, 0.0]), atol=1e-12)
    # back and forth: a scale error cancels over a motion that returns
    sub.add_prior_motion([-10.0, 0.0])
    np.testing.assert_allclose(sub.successor_covariance(), before, atol=1e-12)
    sub.add_prior_motion([3.0, 4.0])
    checkpoint.write(tmp_path, {"submap": sub.to_state()}, 2)
    _, fields = checkpoint.read(tmp_path)
    back = Submap.from_state(SubmapConfig(), GridConfig(resolution=0.5), fields.section("submap"))
    assert np.array_equal(back.prior_motion, sub.prior_motion)
    assert np.array_equal(back.successor_covariance(), sub.successor_covariance())


def test_zero_turns_it_off():
    sub = _walked(SubmapConfig(drift_odometry_scale=0.0))
    before = sub.successor_covariance()
    sub.add_prior_motion([10.0, 0.0])
    assert np.array_equal(sub.successor_covariance(), before)
