"""The ``reader`` config section: how log readers turn records into ``Scan``s."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import ConfigError
from ..options import opt


@dataclass(frozen=True)
class ReaderConfig:
    """Options shared by every log reader (CARMEN text, ROS1/ROS2 bags)."""

    format: Literal["auto", "carmen", "rosbag"] = opt(
        "auto", "log format; auto = guess from the file's content (gzip/text CARMEN, ROS1 magic, ROS2 dir/.db3/.mcap)")
    on_error: Literal["skip", "strict"] = opt(
        "skip", "bad records: skip = warn, count in stats and go on; strict = raise at the first one")
    beam_angles: Literal["log", "carmen", "spread"] = opt(
        "log", "beam angles: log = from the message (FLASER has none: means carmen); carmen = 180/181 beams "
               "1 deg apart, 360/361 beams 0.5 deg apart, from -90 deg; spread = evenly over fov_deg")
    fov_deg: float = opt(180.0, "field of view in degrees for beam_angles=spread (and carmen with other beam counts)")
    no_return_range: float = opt(
        80.0, "readings at or above this (or at/above the message's range_max) are no-return misses: free space "
              "up to preprocess.free_cap, no hit; it sets each scan's range_max, metres")
    detect_no_return: bool = opt(
        True, "look in the log's first no_return_probe_s for a no-return value below no_return_range (readings "
              "piling up at the log's largest value on many beams: hslam.io.no_return) and read those readings as "
              "no-returns, with a warning naming it; false = every reading below no_return_range is a return")
    no_return_probe_s: float = opt(120.0, "... the seconds of the log's start that search reads")
    scan_topic: str | None = opt(None, "bags: LaserScan topic; null = the only one (an error lists them if several)")
    odom_topic: str | None = opt(
        None, "bags: nav_msgs/Odometry topic; null = the only one, or /odom among several (a warning names the "
              "others: a filter's output such as /odometry/filtered is often in another frame); an error lists "
              "them when several and none is /odom")
    laser: Literal["front", "rear"] = opt(
        "front", "CARMEN: which laser to yield; front = FLASER/ROBOTLASER1/RAWLASER1, rear = RLASER/ROBOTLASER2/RAWLASER2")
    odom_source: Literal["auto", "odom", "tf"] = opt(
        "auto", "bags: odometry from nav_msgs/Odometry (odom), from /tf odom->base (tf), or auto = odom if present")
    odom_time_offset: float = opt(0.0, "seconds added to a scan's stamp before odometry is looked up there")
    laser_offset: list[float] | None = opt(
        None, "T_base_laser [x, y, theta]; null = from the log (bags: the scan's frame looked up in the /tf_static "
              "tree; CARMEN: PARAM robot_frontlaser_offset)")
    base_frame: str = opt("base_link", "bags: the robot base frame the laser offset and the odometry refer to")
    odom_frame: str = opt(
        "auto", "bags: the odometry frame (parent of the base in /tf when odom_source is tf); auto = odom, or where "
                "/tf has no transform from odom, the one frame whose /tf transform moves the base (robot_pose_ekf's "
                "odom_combined), with a warning")
    given_poses: Literal["auto", "yes", "no"] = opt(
        "auto", "CARMEN: are FLASER pose fields a given (corrected) path? auto = yes if they differ from the "
                "odometry fields somewhere or the log carries NEFF records (written by SLAM, not by robots)")
    max_pending: int = opt(
        2000, "scans buffered while waiting for odometry past their stamp; beyond it the oldest gets the last odometry")

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        if self.fov_deg <= 0.0 or self.fov_deg > 360.0:
            raise ConfigError(f"reader.fov_deg: {self.fov_deg} is not in (0, 360]")
        if self.no_return_range <= 0.0:
            raise ConfigError(f"reader.no_return_range: {self.no_return_range} must be positive")
        if self.no_return_probe_s <= 0.0:
            raise ConfigError(f"reader.no_return_probe_s: {self.no_return_probe_s} must be positive")
        if self.laser_offset is not None and len(self.laser_offset) != 3:
            raise ConfigError(f"reader.laser_offset: expected [x, y, theta], got {self.laser_offset!r}")
        for key in ("base_frame", "odom_frame"):
            if not getattr(self, key).strip("/ "):
                raise ConfigError(f"reader.{key}: must name a frame, got {getattr(self, key)!r}")
        if self.max_pending < 1:
            raise ConfigError(f"reader.max_pending: {self.max_pending} must be at least 1")
