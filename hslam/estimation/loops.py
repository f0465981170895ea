"""Loop detection and closing ("data association in the large", seed 001).

Every ``every_scans`` scans, the old submaps whose predicted pose relative to
the active one (from the EKF, with its covariance) puts the robot inside what
they observed become candidates. The recent scans, stacked into one cloud in
the current laser frame, are matched against each candidate's grid with the
branch-and-bound matcher over a window of a few sigmas of the predicted pose
(wide after a long loop, narrow after a short one). A match becomes an EKF
update only if it scores high enough, is salient (best peak clearly above the
best distinct other peak: repetitive corridors give confident wrong answers
otherwise), and passes the chi-square gate. Precision before recall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import se2
from ..matching.search import window_from_covariance
from ..options import opt


@dataclass(frozen=True)
class LoopConfig:
    enabled: bool = opt(True, "detect and close loops (hslam run --no-loops turns it off)")
    every_scans: int = opt(10, "try to close loops every this many scans")
    min_submap_gap: int = opt(2, "candidates are submaps at least this many before the active one")
    min_active_scans: int = opt(10, "the active submap needs this many scans before it closes loops")
    cloud_scans: int = opt(10, "recent scans stacked into the query cloud")
    max_candidates: int = opt(3, "candidates verified per attempt (the most likely first)")
    min_overlap: float = opt(0.5, "verify only candidates that observed this fraction of the cloud at the predicted pose")
    reach: float = opt(2.0, "a candidate must have observed cells within this distance of the robot (m)")
    window_sigmas: float = opt(3.0, "search half-width in sigmas of the predicted relative pose")
    min_window_xy: float = opt(0.5, "smallest loop search half-width in x, y (m)")
    max_window_xy: float = opt(6.0, "largest loop search half-width in x, y (m)")
    min_window_deg: float = opt(5.0, "smallest loop search half-width in heading (deg)")
    max_window_deg: float = opt(30.0, "largest loop search half-width in heading (deg)")
    min_score: float = opt(0.55, "accept a loop only when the mean likelihood of the cloud is at least this")
    min_saliency: float = opt(0.08, "accept only when (best - best distinct other) / best is at least this")
    gate_probability: float = opt(0.999, "chi-square (3 dof) gate of the innovation")
    sigma_xy: float = opt(0.03, "floor of the loop measurement std in x, y (m)")
    sigma_deg: float = opt(0.5, "floor of the loop measurement std in heading (deg)")
    drift_weight: float = opt(1.0, "how much of both submaps' internal drift covariance is added to a loop's covariance")
    pair_cooldown_scans: int = opt(50, "after an accepted loop between two submaps, wait this many scans to add another")
    origin_sigma: float = opt(1e-3, "prior std of the first submap's pose (m, and rad)")
    angular_step_deg: float = opt(0.5, "heading step of the loop search (deg); the best is refined off-lattice")
    cloud_subsample: float = opt(0.1, "voxel size thinning the query cloud (m)")
    max_cached: int = opt(16, "branch-and-bound grids kept in memory (least recently used dropped)")


@dataclass(frozen=True)
class LoopAttempt:
    """One verified candidate, accepted or not (a row of loops.csv)."""

    scan: int
    i: int                     # old submap
    j: int                     # active submap
    z: np.ndarray              # measured T_i_j
    covariance: np.ndarray     # (3, 3)
    score: float
    saliency: float
    mahalanobis2: float
    accepted: bool
    reason: str                # "accepted" or why not


def search_window(cov: np.ndarray, cfg: LoopConfig) -> tuple[float, float, float]:
    """Half-widths ``(x, y, theta rad)`` from the predicted covariance, clipped."""
    return window_from_covariance(cov, cfg.window_sigmas, cfg.min_window_xy, cfg.max_window_xy,
                                  cfg.min_window_deg, cfg.max_window_deg)


def relative_cloud(recent, T_submap_laser_now) -> np.ndarray:
    """Stack recent ``(T_submap_laser, hits)`` into one cloud in the current laser frame."""
    clouds = [se2.transform_points(se2.between(T_submap_laser_now, T), h) for T, h in recent if h.shape[0]]
    return np.concatenate(clouds, axis=0) if clouds else np.zeros((0, 2))
