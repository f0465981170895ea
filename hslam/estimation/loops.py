"""Loop detection and closing ("data association in the large", seed 001).

Every ``every_path`` metres (or ``every_angle_deg`` of turning), the old submaps whose predicted pose relative to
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

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import se2
from ..matching.search import window_from_covariance
from ..options import opt
from ..preprocess import subsample


@dataclass(frozen=True)
class LoopConfig:
    enabled: bool = opt(True, "detect and close loops (hslam run --no-loops turns it off)")
    every_path: float = opt(0.5, "try to close loops after this much path since the last try (m) ...")
    every_angle_deg: float = opt(20.0, "... or this much turning (deg)")
    min_submap_gap: int = opt(2, "candidates are submaps at least this many before the active one")
    cloud_path: float = opt(2.0, "the query cloud stacks the scans of the last this many metres of path")
    max_candidates: int = opt(3, "candidates verified per attempt (the most likely first)")
    min_overlap: float = opt(0.5, "verify only candidates that observed this fraction of the cloud at the predicted pose")
    reach: float = opt(2.0, "a candidate must have observed cells within this distance of the robot (m)")
    window_sigmas: float = opt(3.0, "search half-width in sigmas of the predicted relative pose")
    min_window_xy: float = opt(0.5, "smallest loop search half-width in x, y (m); no largest: an uncertain "
                                    "prediction is searched over its whole region, up to the candidate's extent")
    min_window_deg: float = opt(5.0, "smallest loop search half-width in heading (deg); at most 180")
    confirm_xy: float = opt(1.0, "a match found in a window wider than this (m) ...")
    confirm_deg: float = opt(10.0, "... or than this (deg) is applied only when a later, independent query cloud "
                                   "matches the same relative pose (a wide window offers more chances for a wrong peak)")
    confirm_within: float = opt(5.0, "a pending match waits at most this many query-cloud lengths of path for its confirmation")
    min_score: float = opt(0.4, "accept a loop only when the mean likelihood of the cloud is at least this (a match in "
                                "a narrow window, a wide one, or one confirming a pending match)")
    min_score_wide: float = opt(0.55, "a match in a window wider than confirm_xy or confirm_deg scoring at least "
                                      "this waits for one confirmation ...")
    wide_confirmations: int = opt(2, "... and one scoring between min_score and min_score_wide for this many: a wide "
                                     "window holds more wrong peaks, so a weaker match needs more independent clouds "
                                     "agreeing on it")
    min_saliency: float = opt(0.08, "accept only when (best - best distinct other) / best is at least this")
    gate_probability: float = opt(0.999, "chi-square (3 dof) gate of the innovation")
    sigma_xy: float = opt(0.03, "floor of the loop measurement std in x, y (m)")
    sigma_deg: float = opt(0.5, "floor of the loop measurement std in heading (deg)")
    drift_weight: float = opt(1.0, "how much of both submaps' internal drift covariance is added to a loop's covariance")
    pair_cooldown_path: float = opt(3.0, "after an accepted loop between two submaps, travel this far (m) before adding another")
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
    reason: str                # "accepted" or why not ("pending": waits for a confirming match)
    window: tuple = (0.0, 0.0, 0.0)  # search half-widths (x m, y m, theta rad)


def search_window(cov: np.ndarray, cfg: LoopConfig, max_xy: float) -> tuple[float, float, float]:
    """Half-widths ``(x, y, theta rad)``: ``window_sigmas`` of the predicted covariance, at least the
    configured minimum, never clipped below the uncertainty; ``max_xy`` (the candidate's extent) and
    180 deg bound it, since beyond them the whole region is searched already."""
    return window_from_covariance(cov, cfg.window_sigmas, cfg.min_window_xy, max(max_xy, cfg.min_window_xy),
                                  cfg.min_window_deg, 180.0)


def query_cloud(recent, T_submap_laser_now, cfg: LoopConfig, max_range: float = np.inf) -> np.ndarray:
    """The loop closer's query: the recent ``(T_submap_laser, hits)`` stacked in the current laser frame,
    thinned to ``cfg.cloud_subsample`` voxels, keeping the points within ``max_range`` of the laser (farther
    ones mostly land beyond any submap's grid, where they score 0 at every pose and only lower the score:
    a quarter of fr-clinic's returns are beyond 20 m)."""
    cloud = subsample(relative_cloud(recent, T_submap_laser_now), cfg.cloud_subsample)
    return cloud[np.einsum("ij,ij->i", cloud, cloud) < max_range ** 2]


def relative_cloud(recent, T_submap_laser_now) -> np.ndarray:
    """Stack recent ``(T_submap_laser, hits)`` into one cloud in the current laser frame
    (one vectorised ``between`` for the scans' poses, then one pass over the points)."""
    recent = [(T, h) for T, h in recent if h.shape[0]]
    if not recent:
        return np.zeros((0, 2))
    rel = se2.between(T_submap_laser_now, np.array([T for T, _ in recent]))
    counts = np.array([h.shape[0] for _, h in recent])
    pts = np.concatenate([h for _, h in recent], axis=0)
    return _transform_runs(np.ascontiguousarray(rel), counts, np.ascontiguousarray(pts, dtype=np.float64))


@njit(cache=True)
def _transform_runs(poses, counts, pts):
    """``pts`` moved by ``poses[k]`` for its run ``k`` (``counts[k]`` points each, in order): per point
    ``x + c px - s py``, ``y + s px + c py`` as the NumPy form, with one ``cos, sin`` per scan, not per point."""
    out = np.empty((pts.shape[0], 2))
    i = 0
    for k in range(poses.shape[0]):
        c = math.cos(poses[k, 2])
        s = math.sin(poses[k, 2])
        for _ in range(counts[k]):
            out[i, 0] = poses[k, 0] + c * pts[i, 0] - s * pts[i, 1]
            out[i, 1] = poses[k, 1] + s * pts[i, 0] + c * pts[i, 1]
            i += 1
    return out
