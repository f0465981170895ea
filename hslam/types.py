"""Small frozen records that the pipeline stages pass between them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Scan:
    """One laser message, as every reader yields it.

    ``ranges`` and ``angles`` are in the laser frame (radians, counter-clockwise,
    0 = straight ahead). A reading is a *hit* when ``range_min < r < range_max``
    and finite; anything else (no return, NaN, inf, too short) is a miss
    (see ``hslam.preprocess``).

    ``odom`` is the odometry pose of the robot base at ``stamp`` (interpolated,
    yaw unwrapped), ``pose`` the log's given (corrected) pose of the *laser*
    where the log has one, ``T_base_laser`` the laser's mounting offset.
    """

    index: int                      # 0-based position of the scan in the log
    stamp: float                    # seconds (the log's own clock)
    ranges: np.ndarray              # (n,) float64 metres
    angles: np.ndarray              # (n,) float64 radians, laser frame
    range_max: float                # readings >= this are no-return misses
    range_min: float = 0.0          # readings <= this are invalid
    odom: np.ndarray | None = None  # (3,) odometry pose of the base at stamp
    pose: np.ndarray | None = None  # (3,) given (corrected) laser pose, if any
    T_base_laser: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def n_beams(self) -> int:
        return int(self.ranges.shape[0])


@dataclass(frozen=True)
class LogInfo:
    """Summary of a log, as ``hslam info`` prints it."""

    path: str
    format: str
    scans: int
    beams: list[int]
    duration_s: float
    has_odometry: bool
    has_poses: bool
    skipped: dict[str, int]          # message type or problem -> count
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        d = {
            "path": self.path,
            "format": self.format,
            "scans": self.scans,
            "beams": self.beams[0] if len(self.beams) == 1 else self.beams,
            "duration_s": self.duration_s,
            "has_odometry": self.has_odometry,
            "has_poses": self.has_poses,
            "skipped": self.skipped,
        }
        d.update(self.extra)
        return d


@dataclass(frozen=True)
class MatchResult:
    """A scan-to-grid match: the best pose, its score and covariance."""

    pose: np.ndarray        # (3,) pose of the scan in the grid's frame
    score: float            # mean likelihood of the endpoints at ``pose``, in [0, 1]
    covariance: np.ndarray | None  # (3, 3) from the score surface (Olson 2009); None when not asked for
    n_points: int           # endpoints used
    prior_share: np.ndarray | None = None  # (2, 2) how much of the motion prior's x, y spread the posterior kept
    #                                        (:func:`hslam.matching.correlative.prior_share`); None when not asked for


@dataclass(frozen=True)
class Trajectory:
    """Stamped poses ``(x, y, theta)``, sorted by stamp."""

    stamps: np.ndarray  # (n,)
    poses: np.ndarray   # (n, 3)

    def __post_init__(self):
        if self.stamps.shape[0] != self.poses.shape[0]:
            raise ValueError("stamps and poses differ in length")

    def __len__(self) -> int:
        return int(self.stamps.shape[0])


@dataclass(frozen=True, eq=False)
class Relations:
    """Reference relative poses (Freiburg relations files, ``hslam.io.relations``): ``delta[k]`` is the
    pose at ``t2[k]`` in the frame of the pose at ``t1[k]``."""

    t1: np.ndarray     # (n,) seconds
    t2: np.ndarray     # (n,) seconds
    delta: np.ndarray  # (n, 3) (x, y, theta)

    def __len__(self) -> int:
        return int(self.t1.shape[0])
