"""Lidar-only local SLAM in an open hall: most returns lie beyond match_range, off the likelihood grid, and
score 0 at every pose. The real-time matches score the returns within match_range alone, so such a scan is
judged by what the map can judge (fr-clinic: the far returns had scaled the mean likelihood down below
min_score and the margins)."""

from __future__ import annotations

import dataclasses

import numpy as np

from hslam.local_slam import LocalConfig, LocalSLAM
from hslam.mapping.grid import GridConfig
from hslam.mapping.submaps import SubmapConfig
from hslam.matching.search import MatcherConfig
from hslam.odometry import OdometryConfig, make_odometry
from hslam.preprocess import PreprocessConfig
from hslam.se2 import wrap


def test_returns_beyond_match_range_do_not_water_down_the_score():
    from test_correlative import room_segments
    from test_odometry import _room_scan

    segs = room_segments()
    cfg = LocalConfig()
    local = LocalSLAM(cfg, SubmapConfig(), GridConfig(), MatcherConfig(), PreprocessConfig(),
                      make_odometry(OdometryConfig(source="constant_velocity"), has_odometry=False))
    pose = np.array([3.3, 2.9, 0.0])
    for i in range(5):  # the room, mapped from one place
        local.process(_room_scan(i, pose, segs))
    scan = _room_scan(5, pose, segs)
    ranges = np.array(scan.ranges, dtype=float)
    far = np.degrees(scan.angles) > -50.0  # 140 of the 180 beams see a hall's far wall, 40 m away
    ranges[far] = 2.0 * cfg.match_range
    rec, _ = local.process(dataclasses.replace(scan, ranges=ranges, range_max=80.0))
    assert rec.matched
    assert rec.score > 0.6  # over all 180 returns the mean could not exceed 40 / 180
    assert np.hypot(*rec.T_submap_laser[:2]) < 0.05 and abs(np.degrees(wrap(rec.T_submap_laser[2]))) < 0.5
