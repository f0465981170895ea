"""Motion priors for the local matcher: where the laser went since the last scan.

Each source turns the scan stream into ``(T_prev_cur, covariance)``, the
laser's motion since the previous scan in the previous laser frame, with a
noise model. Sources:

* ``wheel``: the log's odometry (``Scan.odom`` composed with ``T_base_laser``);
  noise grows with translation and rotation (a Thrun et al. style model).
* ``constant_velocity``: the last corrected motion, scaled to the time gap.
* ``kiss_icp``: lidar-only odometry from kiss-icp on the 2D points (z = 0),
  for logs without wheel odometry.

Every source is an :class:`OdometrySource`: local SLAM and the pipeline read
its declared flags, never a guessed default.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from . import se2
from .errors import HslamError
from .options import opt
from .types import Scan


@dataclass(frozen=True)
class OdometryConfig:
    source: Literal["auto", "wheel", "constant_velocity", "kiss_icp"] = opt(
        "auto", "motion prior: auto = wheel odometry when the log has it, else constant_velocity (lidar-only: with "
        "local SLAM's wide heading search it matches kiss_icp's accuracy on the Freiburg logs, faster)")
    trans_noise_per_m: float = opt(0.05, "std of translation error per metre travelled")
    rot_noise_per_rad: float = opt(0.1, "std of rotation error per radian turned")
    rot_noise_per_m: float = opt(0.02, "std of rotation error (rad) per metre travelled")
    min_trans_sigma: float = opt(0.02, "floor of the translation std per step (m)")
    min_rot_sigma_deg: float = opt(1.0, "floor of the rotation std per step (deg)")
    estimate_time_offset: bool = opt(
        True, "wheel odometry: estimate its time offset to the laser from the first scans (sets reader.odom_time_offset)")
    calibration_s: float = opt(120.0, "the log's first this many seconds of local SLAM estimate the odometry time offset")
    max_time_offset: float = opt(0.3, "largest odometry time offset considered (s)")
    velocity_timing: Literal["auto", "stamps", "scans"] = opt(
        "auto", "constant_velocity: scale the last motion by the time since the last scan (stamps) or repeat it per "
        "scan (scans); auto = stamps while the recent scan intervals are regular, else scans (Intel's stamps jitter "
        "from 1 ms to 0.9 s while its scans come at a steady rate)")
    velocity_smoothing_s: float = opt(
        3.0, "constant_velocity: the translation guessed is the exponential average of the corrected ones over this "
             "time constant (s), the heading the last step's; 0 = the last step alone (in a featureless corridor "
             "that is a random walk: fr-clinic lidar-only lost track on 559 scans, 7 with 3 s)")
    scale_warning: float = opt(
        0.05, "wheel odometry: warn when, over the run's straight steps, the matches moved this fraction further or "
        "less far than the odometry said (report.json odom_scale: matched metres per odometry metre); the map "
        "follows the laser. The Freiburg logs read 0.97 (intel, fr079), 1.01 (fr-clinic), 1.02 (mit-csail); a "
        "wrong wheel diameter or a laser range in the wrong unit reads further off; 0 = never")
    kiss_voxel_size: float = opt(0.1, "kiss-icp voxel size (m)")
    kiss_max_range: float = opt(30.0, "kiss-icp max range (m)")


@runtime_checkable
class OdometrySource(Protocol):
    """What local SLAM and the pipeline ask of a motion source (one of :data:`SOURCES`)."""

    name: str                  # its odometry.source value
    cfg: OdometryConfig        # its noise model (local SLAM's velocity candidate uses it too)
    lidar_only: bool           # the prior says little about heading: local SLAM searches a wide heading window
    measures_standstill: bool  # a zero step means the robot stood still: local SLAM keeps the pose, inserts nothing
    repeats_last_motion: bool  # the prior is the last corrected motion: a velocity candidate would only repeat it
    velocity_candidate: Literal["never", "on_failure", "always"]  # what local.velocity_candidate auto means for it
    checkpointable: bool       # to_state / restore carry its whole state (else checkpoints are refused)

    def step(self, scan: Scan, last_motion: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(T_prev_cur, covariance)``: the laser's motion since the previous scan; ``last_motion`` is
        local SLAM's last corrected step (None after a rejected match)."""

    def to_state(self) -> dict:
        """Its state for a checkpoint (``hslam.runner.checkpoint``)."""

    def restore(self, f) -> None:
        """Take back :meth:`to_state`'s tree (``f``: a ``hslam.runner.checkpoint.Fields``)."""


def motion_covariance(delta: np.ndarray, cfg: OdometryConfig) -> np.ndarray:
    """Diagonal covariance of a motion step ``delta = (dx, dy, dtheta)``."""
    d = float(np.hypot(delta[0], delta[1]))
    a = abs(float(delta[2]))
    st = max(cfg.trans_noise_per_m * d, cfg.min_trans_sigma)
    sr = max(cfg.rot_noise_per_rad * a + cfg.rot_noise_per_m * d, np.radians(cfg.min_rot_sigma_deg))
    return np.diag([st * st, st * st, sr * sr])


# what repeating the last motion adds to a step's uncertainty: the robot may speed up, slow down or turn
_GUESS_COV = np.diag([0.05**2, 0.05**2, np.radians(5.0) ** 2])


def velocity_covariance(delta: np.ndarray, cfg: OdometryConfig) -> np.ndarray:
    """Covariance of a step guessed by repeating the last corrected motion ``delta``."""
    return motion_covariance(delta, cfg) + _GUESS_COV


class WheelOdometry:
    """Laser motion from the log's odometry: ``T_odom_laser = odom (+) T_base_laser``."""

    name = "wheel"
    lidar_only = False
    measures_standstill = True  # zero odometry means the robot stood still
    repeats_last_motion = False
    velocity_candidate = "never"  # local.velocity_candidate: auto (measured: helps fr079, hurts intel)
    checkpointable = True

    def __init__(self, cfg: OdometryConfig):
        self.cfg = cfg
        self._last: np.ndarray | None = None

    def step(self, scan: Scan, last_motion: np.ndarray | None = None):
        if scan.odom is None:
            raise HslamError(f"scan {scan.index} has no odometry; use odometry.source: constant_velocity (or kiss_icp)")
        cur = se2.compose(scan.odom, scan.T_base_laser)
        prev, self._last = self._last, cur
        if prev is None:
            return np.zeros(3), motion_covariance(np.zeros(3), self.cfg)
        delta = se2.between(prev, cur)
        return delta, motion_covariance(delta, self.cfg)

    def to_state(self) -> dict:
        return {"last": self._last}

    def restore(self, f) -> None:
        self._last = f.optional_array("last", np.float64, (3,))


class ConstantVelocity:
    """The last corrected motion, its translation smoothed over ``velocity_smoothing_s``, repeated for the next scan
    (scaled by the time gap when the stamps are regular)."""

    name = "constant_velocity"
    lidar_only = True
    measures_standstill = False  # a zero step is a guess, not a measurement
    repeats_last_motion = True
    velocity_candidate = "never"  # its prior already is the candidate
    checkpointable = True
    REGULAR = 0.2  # stamps are regular when 90 % of the recent intervals are within this fraction of their median

    def __init__(self, cfg: OdometryConfig):
        self.cfg = cfg
        self._stamp: float | None = None
        self._intervals: collections.deque = collections.deque(maxlen=21)
        self._smooth: np.ndarray | None = None

    def _scale(self, dt: float) -> float:
        """How many of the last steps fit in the gap ``dt`` (1 when the stamps don't tell)."""
        if self.cfg.velocity_timing == "scans" or len(self._intervals) < 5:
            return 1.0
        iv = np.asarray(self._intervals)
        period = float(np.median(iv))
        if period <= 0:
            return 1.0
        regular = np.mean(np.abs(iv - period) <= self.REGULAR * period) >= 0.9
        if self.cfg.velocity_timing == "auto" and not regular:
            return 1.0
        return min(dt / period, 3.0)

    def step(self, scan: Scan, last_motion: np.ndarray | None = None):
        prev, self._stamp = self._stamp, scan.stamp
        dt = 0.0 if prev is None else max(scan.stamp - prev, 0.0)
        motion = None if last_motion is None else self._smoothed(np.asarray(last_motion, dtype=float), dt)
        delta = np.zeros(3) if motion is None else motion * self._scale(dt)
        if prev is not None:
            self._intervals.append(dt)
        return delta, velocity_covariance(delta, self.cfg)

    def _smoothed(self, motion: np.ndarray, dt: float) -> np.ndarray:
        """``motion`` with its translation replaced by the exponential average of the corrected translations,
        time constant ``velocity_smoothing_s``, each weighted by one scan period (the median recent interval:
        Intel's stamps jitter). In a featureless corridor a match fixes nothing along it, so the last step alone
        is a random walk: one short step makes the next guess short, and the robot appears to stop. The heading
        is the last step's (turns start and stop within a scan; the wide heading search covers them)."""
        tau = self.cfg.velocity_smoothing_s
        if tau <= 0:
            return motion
        if self._smooth is None:
            self._smooth = motion[:2].copy()
        else:
            period = float(np.median(self._intervals)) if self._intervals else dt
            self._smooth += (1.0 - math.exp(-period / tau) if period > 0 else 1.0) * (motion[:2] - self._smooth)
        return np.array([self._smooth[0], self._smooth[1], motion[2]])

    def to_state(self) -> dict:
        return {"stamp": self._stamp, "intervals": np.asarray(self._intervals, dtype=np.float64),
                "smooth": self._smooth}

    def restore(self, f) -> None:
        self._stamp = f.number("stamp", optional=True)
        self._intervals.clear()
        self._intervals.extend(float(v) for v in f.array("intervals", np.float64, (None,)))
        self._smooth = f.optional_array("smooth", np.float64, (2,))


class KissIcpOdometry:
    """Lidar-only odometry from kiss-icp on the scan's 2D points lifted to z = 0."""

    name = "kiss_icp"
    lidar_only = True
    measures_standstill = False
    repeats_last_motion = False
    velocity_candidate = "always"  # local.velocity_candidate: auto (kiss-icp loses track on 2D scans)
    checkpointable = False  # kiss-icp's voxel map lives in C++: to_state cannot carry it

    def __init__(self, cfg: OdometryConfig):
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        kc = KISSConfig()
        kc.data.max_range = cfg.kiss_max_range
        kc.data.deskew = False
        kc.mapping.voxel_size = cfg.kiss_voxel_size
        kc.registration.max_num_threads = 1
        self._icp = KissICP(kc)
        self.cfg = cfg
        self._last: np.ndarray | None = None

    def step(self, scan: Scan, last_motion: np.ndarray | None = None):
        from .preprocess import PreprocessConfig, scan_points

        hits = scan_points(scan, PreprocessConfig(max_range=self.cfg.kiss_max_range)).hits
        pts = np.zeros((hits.shape[0], 3))
        pts[:, :2] = hits
        self._icp.register_frame(pts, np.zeros(hits.shape[0]))
        T = self._icp.last_pose
        cur = np.array([T[0, 3], T[1, 3], np.arctan2(T[1, 0], T[0, 0])])
        prev, self._last = self._last, cur
        delta = np.zeros(3) if prev is None else se2.between(prev, cur)
        return delta, motion_covariance(delta, self.cfg)

    def to_state(self) -> dict:
        raise HslamError("checkpoints are not supported with odometry.source kiss_icp")

    def restore(self, f) -> None:
        raise HslamError("checkpoints are not supported with odometry.source kiss_icp")


SOURCES: dict[str, type[OdometrySource]] = {"wheel": WheelOdometry, "constant_velocity": ConstantVelocity, "kiss_icp": KissIcpOdometry}


def make_odometry(cfg: OdometryConfig, has_odometry: bool) -> OdometrySource:
    """The configured motion source; ``auto`` picks wheel odometry when the log has it."""
    name = cfg.source
    if name == "auto":
        name = "wheel" if has_odometry else "constant_velocity"
    return SOURCES[name](cfg)
