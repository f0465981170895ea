"""A log's raw odometry as a trajectory: what "no SLAM at all" scores (the odometry baseline)."""

from __future__ import annotations

import numpy as np

from .. import se2
from ..types import Trajectory
from . import ReaderConfig, open_log


def odometry_trajectory(log_path, laser: bool = False, config: ReaderConfig | None = None) -> tuple[Trajectory, int]:
    """The odometry pose at every scan of ``log_path`` and the count of scans without odometry (left out).

    The poses are the robot base's; ``laser`` gives the laser's instead (odometry composed with the
    mounting offset ``T_base_laser``).
    """
    stamps, poses, without = [], [], 0
    for scan in open_log(log_path, config or ReaderConfig()).scans():
        if scan.odom is None:
            without += 1
            continue
        stamps.append(scan.stamp)
        poses.append(se2.compose(scan.odom, scan.T_base_laser) if laser else scan.odom)
    return Trajectory(np.array(stamps, dtype=float), np.array(poses, dtype=float).reshape(-1, 3)), without
