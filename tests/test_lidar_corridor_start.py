"""Lidar-only local SLAM of a robot that is already moving at its first scan, down a corridor whose walls run
along the motion. A wall seen at a grazing angle is a dotted line in a map of one scan (beams 1 deg apart hit it
up to a metre apart), and a scan taken anywhere along that wall puts its own returns on the same dots: without
filling the gaps between adjacent returns, the matches held the robot still along the whole corridor (sim office
and corridor lidar-only: 0.4 m of path estimated over the first 15 m, ATE 2.2 m and 24 m)."""

from __future__ import annotations

import numpy as np

from hslam.local_slam import LocalConfig, LocalSLAM
from hslam.mapping.grid import GridConfig
from hslam.mapping.submaps import SubmapConfig
from hslam.matching.search import MatcherConfig
from hslam.odometry import OdometryConfig, make_odometry
from hslam.preprocess import PreprocessConfig
from hslam.sim.raycast import SegmentGrid, cast
from hslam.types import Scan

ANGLES = np.radians(np.arange(-90.0, 90.0))  # 180 beams, 1 deg
MAX_RANGE = 30.0


def corridor():
    """A 3 m wide corridor along x, 60 m long: a pillar on the right wall every 8 m, a door every 7.5 m on the
    left wall opening onto a room 6 m deep."""
    segs = [((0.0, 0.0), (60.0, 0.0)), ((0.0, 0.0), (0.0, 3.0)), ((0.0, 9.0), (60.0, 9.0))]
    for x in np.arange(5.0, 60.0, 8.0):  # pillars 0.5 m wide, 0.4 m deep
        segs += [((x, 0.0), (x, 0.4)), ((x, 0.4), (x + 0.5, 0.4)), ((x + 0.5, 0.4), (x + 0.5, 0.0))]
    edges = [0.0]
    for x in np.arange(6.25, 60.0, 7.5):  # 1 m doors, room walls between them
        edges += [x, x + 1.0]
    edges.append(60.0)
    for a, b in zip(edges[::2], edges[1::2]):
        segs.append(((a, 3.0), (b, 3.0)))
    for x in np.arange(10.5, 60.0, 7.5):  # partitions between the rooms
        segs.append(((x, 3.0), (x, 9.0)))
    return np.array(segs, dtype=float)


def scan_at(i: int, pose, segs) -> Scan:
    """The scan at ``pose``, cast by the simulator's own ray caster (no noise; no return at the laser's range)."""
    r, _ = cast(segs, pose, ANGLES, MAX_RANGE)
    return Scan(i, 0.25 * i, np.where(np.isfinite(r), r, MAX_RANGE), ANGLES, MAX_RANGE)


def run(n: int, step: float, cfg: LocalConfig) -> LocalSLAM:
    segs = SegmentGrid.build(corridor().reshape(-1, 4), cell=2.0, pad=MAX_RANGE)
    local = LocalSLAM(cfg, SubmapConfig(), GridConfig(), MatcherConfig(), PreprocessConfig(),
                      make_odometry(OdometryConfig(source="constant_velocity"), has_odometry=False))
    for i in range(n):
        local.process(scan_at(i, np.array([2.5 + step * i, 1.5, 0.0]), segs))
    return local


def test_a_robot_moving_from_its_first_scan_keeps_its_speed_down_a_corridor():
    n, step = 60, 0.15  # 0.6 m/s at 4 Hz, as sim office
    local = run(n, step, LocalConfig())
    assert local.n_unmatched <= 1  # the first scan is inserted at the prior
    truth = (n - 1) * step
    assert abs(local.travelled[0] - truth) < 0.05 * truth, local.travelled


def test_fill_gaps_joins_a_wall_but_not_a_depth_edge():
    import math

    from hslam.preprocess import fill_gaps

    wall = np.array([[1.0, -1.5], [1.6, -1.5], [2.4, -1.5], [3.3, -1.5]])  # a wall seen at a grazing angle
    filled = fill_gaps(wall, 1.0, 0.05, math.radians(10.0))
    assert np.allclose(filled[:, 1], -1.5) and filled[:, 0].min() == 1.0 and filled[:, 0].max() == 3.3
    assert np.diff(np.sort(filled[:, 0])).max() <= 0.05 + 1e-9  # no gap left wider than the spacing
    # an object's edge at 2 m, then the background 0.8 m behind it: the same gap, but not a surface
    edge = np.array([[2.0, 0.0], [2.0, 0.05], [2.0, 0.1], [2.8, 0.14], [2.8, 0.19], [2.8, 0.24]])
    filled = fill_gaps(edge, 1.0, 0.05, math.radians(10.0))
    assert not any(2.05 < x < 2.75 for x in filled[:, 0])
    assert len(fill_gaps(wall, 0.5, 0.05, math.radians(10.0))) == len(wall)  # every gap above 0.5 m
