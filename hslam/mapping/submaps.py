"""Submaps: fixed-extent local log-odds grids and the rule that starts the next one.

Wang 2004's rule (section 3.5: 160 m x 200 m grids at 0.2 m outdoors,
a new grid when the robot comes within 40 m of the boundary) is the
``boundary`` policy; ``distance`` (path length) and ``scan_count`` are the
usual alternatives. A submap's frame is the laser pose at which it started;
its grid is axis-aligned in that frame and centred on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import ConfigError
from ..options import opt
from .grid import GridConfig, OccupancyGrid


@dataclass(frozen=True)
class SubmapConfig:
    policy: Literal["boundary", "distance", "scan_count"] = opt(
        "boundary", "when a new submap starts: near the grid's boundary (Wang 2004), after a path length, or a scan count")
    width: float = opt(40.0, "submap extent along its x axis (m)")
    height: float = opt(40.0, "submap extent along its y axis (m)")
    margin: float = opt(12.0, "boundary policy: start a new submap when the robot is this close to the boundary (m)")
    max_distance: float = opt(20.0, "distance policy: path length per submap (m)")
    max_scans: int = opt(400, "scan_count policy: scans per submap")
    max_path: float = opt(15.0, "any policy: also start a new submap after this path length (m), bounding the drift "
                               "a rigid submap carries; 0 = off")
    seed_path: float = opt(2.0, "the scans of the last this many metres of path are re-inserted into a new submap, "
                                "so the matcher never faces an empty grid")
    drift_trans_per_sqrt_m: float = opt(
        0.012, "translation std between consecutive submaps per square root of the metres travelled in the first "
               "(m/sqrt(m)): local SLAM's drift is a random walk, so a chain of submaps accumulates the same "
               "variance over a path whatever the submaps' size")
    drift_rot_deg_per_sqrt_m: float = opt(0.15, "rotation std between consecutive submaps per square root of the metres "
                                                "travelled (deg/sqrt(m))")
    drift_rot_deg_per_rad: float = opt(0.25, "rotation std between consecutive submaps per radian turned (deg/rad)")
    drift_floor: float = opt(0.01, "floor of the translation std between consecutive submaps (m)")
    drift_odometry_scale: float = opt(
        0.02, "the wheel odometry's scale error as a fraction (wheel odometry is calibrated to 1-3 %): where the "
              "scans do not fix the position (along a featureless corridor) the odometry does, and its scale error "
              "grows with the path so travelled, not as a random walk; the link to the next submap gets this "
              "fraction of that part of the motion as std along it (0 = off)")

    def validate(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ConfigError("submaps.width and submaps.height must be positive")
        if self.policy == "boundary" and 2 * self.margin >= min(self.width, self.height):
            raise ConfigError(f"submaps.margin {self.margin} leaves no room inside a "
                              f"{self.width} x {self.height} m submap (submaps.width x submaps.height)")
        if not (self.seed_path >= 0 and self.max_scans >= 1 and self.max_distance > 0):
            raise ConfigError("submaps.seed_path >= 0, max_scans >= 1, max_distance > 0 required")


class Submap:
    """A local grid in its own frame plus what the policy needs to know."""

    def __init__(self, index: int, cfg: SubmapConfig, grid_cfg: GridConfig):
        self.index = index
        self.cfg = cfg
        nx = int(np.ceil(cfg.width / grid_cfg.resolution))
        ny = int(np.ceil(cfg.height / grid_cfg.resolution))
        origin = (-(nx // 2) * grid_cfg.resolution, -(ny // 2) * grid_cfg.resolution)
        self.grid = OccupancyGrid(grid_cfg, origin, (ny, nx))
        self.n_scans = 0          # scans localised in this submap
        self.distance = 0.0       # path length travelled in it (m)
        self.rotation = 0.0       # absolute rotation turned in it (rad)
        # variance (x m^2, y m^2, theta rad^2) of the poses local SLAM could not tell apart (lidar-only: positions)
        self.ambiguity = np.zeros(3)
        # the part of the motion (x, y m, this submap's frame) the odometry decided, not the scans (add_prior_motion)
        self.prior_motion = np.zeros(2)
        self.first_scan = -1
        self.last_scan = -1

    def record(self, scan_index: int, step: np.ndarray) -> None:
        """Note that scan ``scan_index`` was localised here after moving ``step``."""
        if self.first_scan < 0:
            self.first_scan = scan_index
        self.last_scan = scan_index
        self.n_scans += 1
        self.distance += float(np.hypot(step[0], step[1]))
        self.rotation += abs(float(step[2]))

    def is_finished(self, T_submap_laser: np.ndarray) -> bool:
        """True when the policy says the robot at ``T_submap_laser`` should start a new submap."""
        c = self.cfg
        if c.max_path > 0 and self.distance >= c.max_path:
            return True
        if c.policy == "boundary":
            return (abs(T_submap_laser[0]) > c.width / 2 - c.margin
                    or abs(T_submap_laser[1]) > c.height / 2 - c.margin)
        if c.policy == "distance":
            return self.distance >= c.max_distance
        return self.n_scans >= c.max_scans

    def add_ambiguity(self, variance) -> None:
        """A scan's match was one of several poses the scan could not tell apart: their spread ``variance``
        (x, y, theta) joins the drift to the next submap."""
        self.ambiguity += np.asarray(variance, dtype=float).reshape(3)

    def add_prior_motion(self, motion) -> None:
        """Part of a step ``motion`` (x, y, m, in this submap's frame) was the odometry's, not the scan's: where
        along it the scan could not place the robot (:func:`hslam.matching.correlative.prior_share`)."""
        self.prior_motion += np.asarray(motion, dtype=float).reshape(2)

    def successor_covariance(self) -> np.ndarray:
        """Covariance of the next submap's pose in this one's frame: the drift over the path, the spread
        of the poses local SLAM could not tell apart on the way (:meth:`add_ambiguity`), and the odometry's scale
        error over the motion it decided (:meth:`add_prior_motion`: ``drift_odometry_scale`` times that motion,
        along it)."""
        c = self.cfg
        root = np.sqrt(self.distance)
        st = max(c.drift_trans_per_sqrt_m * root, c.drift_floor)
        sr = np.radians(c.drift_rot_deg_per_sqrt_m * root + c.drift_rot_deg_per_rad * self.rotation)
        sr = max(sr, np.radians(0.05))
        cov = np.diag([st * st, st * st, sr * sr]) + np.diag(self.ambiguity)
        if c.drift_odometry_scale > 0.0 and self.prior_motion.any():
            d = c.drift_odometry_scale * self.prior_motion
            cov[:2, :2] += np.outer(d, d)
        return cov

    # --- checkpoints (hslam.runner.checkpoint) ---------------------------------------------------
    def to_state(self) -> dict:
        return {"index": self.index, "grid": self.grid.to_state(), "n_scans": self.n_scans,
                "distance": self.distance, "rotation": self.rotation, "ambiguity": self.ambiguity,
                "prior_motion": self.prior_motion,
                "first_scan": self.first_scan,
                "last_scan": self.last_scan}

    @classmethod
    def from_state(cls, cfg: SubmapConfig, grid_cfg: GridConfig, f) -> "Submap":
        sub = cls.__new__(cls)
        sub.index, sub.cfg = f.integer("index"), cfg
        sub.grid = OccupancyGrid.from_state(grid_cfg, f.section("grid"))
        sub.n_scans = f.integer("n_scans")
        sub.distance, sub.rotation = f.number("distance"), f.number("rotation")
        sub.ambiguity = f.array("ambiguity", np.float64, (3,)) if f.has("ambiguity") else np.zeros(3)  # older: none
        f.check(bool(np.all(np.isfinite(sub.ambiguity)) and np.all(sub.ambiguity >= 0)), "ambiguity",
                "a negative or non-finite variance")
        sub.prior_motion = f.array("prior_motion", np.float64, (2,)) if f.has("prior_motion") else np.zeros(2)
        f.check(bool(np.all(np.isfinite(sub.prior_motion))), "prior_motion", "a non-finite motion")
        sub.first_scan, sub.last_scan = f.integer("first_scan", low=-1), f.integer("last_scan", low=-1)
        return sub

