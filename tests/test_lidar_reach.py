"""Lidar-only local SLAM on scans a metre apart (Radish's logs keep a scan per metre or so of path, and the step
jumps between 0 and 1 m): the robot gets beyond every motion hypothesis's window, and only the search over
local.lidar_reach (at most local.lidar_max_speed times the time since the last scan) finds it."""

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


def track(poses, period: float, cfg: LocalConfig):
    """The last pose error (m, deg) of lidar-only local SLAM over scans at ``poses``, ``period`` seconds apart."""
    from test_correlative import room_segments
    from test_odometry import _room_scan

    segs = room_segments()
    local = LocalSLAM(cfg, SubmapConfig(), GridConfig(), MatcherConfig(), PreprocessConfig(),
                      make_odometry(OdometryConfig(source="constant_velocity"), has_odometry=False))
    for i, pose in enumerate(poses):
        rec, start = local.process(dataclasses.replace(_room_scan(i, pose, segs), stamp=period * i))
        assert start is None  # one submap: its frame is the first scan's
    est = rec.T_submap_laser + np.asarray(poses[0])[None][0] * [1, 1, 0]
    err = np.asarray(poses[-1]) - est
    return float(np.hypot(err[0], err[1])), abs(float(np.degrees(wrap(err[2]))))


POSES = [np.array([3.3, 2.9, 0.0])] * 12 + [np.array([4.3, 2.9, 0.0]), np.array([4.3, 3.8, 0.3])]


def test_a_step_beyond_every_hypothesis_is_found_within_the_reach():
    xy, deg = track(POSES, 2.0, LocalConfig())
    assert xy < 0.05 and deg < 0.5, (xy, deg)


def test_the_reach_is_bounded_by_the_top_speed():
    # the same steps 0.2 s apart would be 5 m/s: beyond lidar_max_speed, so no search over a metre
    xy, _ = track(POSES, 0.2, LocalConfig())
    assert xy > 0.5
