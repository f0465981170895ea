"""Local SLAM's search beyond the window's heading edge (wheel odometry): taken where the odometry has
disagreed with the matches by more than its model says, not where it has agreed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hslam.local_slam import Disagreement, LocalConfig, LocalSLAM
from hslam.mapping.grid import GridConfig
from hslam.mapping.submaps import SubmapConfig
from hslam.matching.search import MatcherConfig
from hslam.odometry import OdometryConfig, make_odometry
from hslam.preprocess import PreprocessConfig
from hslam.se2 import compose, wrap


def test_disagreement_is_a_robust_std_in_prior_stds_over_the_recent_path():
    d = Disagreement(keep=10.0)
    cov = np.diag([0.02, 0.02, np.radians(1.0)]) ** 2
    for k in range(Disagreement.MIN_SAMPLES - 1):
        d.add(0.1 * k, [0.0, 0.0, np.radians(2.0)], cov)
    assert d.scale() is None  # too few corrections to say anything
    d.add(1.0, [0.0, 0.0, -np.radians(2.0)], cov)
    assert d.scale() == pytest.approx(1.4826 * 2.0)
    for k in range(30):  # 3 m later, agreeing odometry: the median follows
        d.add(1.1 + 0.1 * k, [0.0, 0.0, np.radians(0.2)], cov)
    assert d.scale() == pytest.approx(1.4826 * 0.2)
    d.add(30.0, [0.0, 0.0, np.radians(3.0)], cov)  # 26 m on: everything before has left the window
    assert len(d._items) == 1 and d.scale() is None


def _after_turn_error(edge_searches: int, disagreement_deg: float, odometry_error_deg: float) -> float:
    """Heading error (deg) of the scan after a turn whose odometry is ``odometry_error_deg`` wrong, once the
    odometry has disagreed with the matches by ``disagreement_deg`` per scan (its model says 1 deg)."""
    from test_correlative import room_segments
    from test_odometry import _room_scan

    segs = room_segments()
    local = LocalSLAM(LocalConfig(edge_searches=edge_searches), SubmapConfig(), GridConfig(), MatcherConfig(),
                      PreprocessConfig(),
                      make_odometry(OdometryConfig(source="wheel", estimate_time_offset=False), has_odometry=True))
    start = np.array([2.0, 1.0, 0.3])
    true, odom = start.copy(), start.copy()
    for i in range(12):  # map the room from exact odometry
        if i:
            true = odom = compose(true, [0.05, 0.0, np.radians(2.0)])
        local.process(dataclasses.replace(_room_scan(i, true, segs), odom=odom.copy()))
    cov = np.diag([0.02, 0.02, np.radians(1.0)]) ** 2
    for k in range(20):
        local._disagreement.add(float(local.travelled[0]), [0.0, 0.0, np.radians(disagreement_deg)], cov)
    true = compose(true, [0.05, 0.0, np.radians(10.0)])
    odom = compose(odom, [0.05, 0.0, np.radians(10.0 + odometry_error_deg)])
    rec, _ = local.process(dataclasses.replace(_room_scan(12, true, segs), odom=odom.copy()))
    return float(np.degrees(abs(wrap(rec.T_submap_laser[2] - (true[2] - start[2])))))


def test_a_match_at_the_heading_edge_follows_the_scan_where_the_odometry_disagrees():
    # the robot turns 10 deg, the odometry says 19: its window is 3 sigma = 5.7 deg
    assert _after_turn_error(2, disagreement_deg=2.5, odometry_error_deg=9.0) < 0.5
    assert _after_turn_error(0, disagreement_deg=2.5, odometry_error_deg=9.0) > 2.0


def test_no_search_beyond_the_window_where_the_odometry_agrees():
    # the same scan, but the odometry has agreed with the matches (0.3 deg): the window stands
    assert _after_turn_error(2, disagreement_deg=0.3, odometry_error_deg=9.0) > 2.0
