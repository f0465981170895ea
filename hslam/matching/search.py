"""Search parameters shared by the real-time and the branch-and-bound matcher:
the config section, the discretised window, rotated and discretised scans.

A candidate is ``(a, oy, ox)``: heading ``center[2] + angle_offsets[a]`` and
position ``center[:2] + (ox, oy) * resolution`` with integer
``ox in [-nx, nx]``, ``oy in [-ny, ny]``. The scan is rotated once per heading
and its endpoints discretised once; a translation adds integers to the cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..errors import ConfigError
from ..options import opt
from . import _kernels


@dataclass(frozen=True)
class MatcherConfig:
    """Correlative scan matching (Olson 2009; Hess et al. 2016)."""

    covariance_window_xy: float = opt(0.15, "branch and bound takes a match's covariance from the score surface within "
                                            "this x, y half-width of its best pose, metres (and a match asked for "
                                            "without a window searches this one)")
    covariance_window_deg: float = opt(5.0, "... and within this heading half-width, degrees")
    angular_step_deg: float = opt(0.0, "heading step in degrees; 0 = automatic, arccos(1 - r^2 / (2 d_max^2))")
    min_angular_step_deg: float = opt(0.1, "lower bound on the automatic heading step, degrees")
    smoothing_sigma: float = opt(0.05, "std of the likelihood blur around obstacles, metres")
    weight_by_occupancy: bool = opt(False, "scale the likelihood by the nearest obstacle's occupancy probability")
    motion_prior: bool = opt(True, "add temperature * log Gaussian motion prior to the real-time score")
    prior_sigma_xy: float = opt(0.1, "std of the motion prior in x and y, metres")
    prior_sigma_theta_deg: float = opt(5.0, "std of the motion prior in heading, degrees")
    temperature: float = opt(0.05, "mean-likelihood score per nat: log posterior = score / T + log prior")
    covariance_floor: float = opt(0.5, "covariance std floor as a fraction of a cell (x, y) and of the heading step")
    refine: bool = opt(True, "refine the best lattice pose off-lattice on the bilinear likelihood")
    refine_levels: int = opt(4, "halvings of the refinement pattern search (first step half a cell)")
    bnb_depth: int = opt(7, "branch-and-bound levels; the coarsest block is 2^(depth-1) cells wide")
    saliency_distance: float = opt(0.5, "a distinct other peak is at least this far from the best, metres ...")
    saliency_angle_deg: float = opt(10.0, "... or at least this many degrees from the best heading")
    saliency_margin: float = opt(0.2, "the distinct-peak search stops this far below the best score (caps saliency)")

    # keys of earlier versions: a config giving one gets this instead of "unknown key"
    RENAMED: ClassVar[dict[str, str]] = {
        "linear_window": "renamed matcher.covariance_window_xy (it sizes branch and bound's covariance window; "
                         "local SLAM's window is local.min_window_xy .. max_window_xy)",
        "angular_window_deg": "renamed matcher.covariance_window_deg (it sizes branch and bound's covariance "
                              "window; local SLAM's window is local.min_window_deg .. max_window_deg)",
        "min_score": "removed: branch and bound's threshold is its caller's, loops.min_score for the loop closer",
    }

    def __post_init__(self):
        self.validate()

    def validate(self):
        positive = ["covariance_window_xy", "smoothing_sigma", "prior_sigma_xy", "prior_sigma_theta_deg",
                    "temperature", "min_angular_step_deg", "saliency_distance", "saliency_angle_deg",
                    "saliency_margin"]
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"matcher.{name} must be positive, got {getattr(self, name)}")
        for name in ["covariance_window_deg", "angular_step_deg", "covariance_floor", "refine_levels"]:
            if getattr(self, name) < 0:
                raise ConfigError(f"matcher.{name} must not be negative, got {getattr(self, name)}")
        if not 1 <= self.bnb_depth <= 12:
            raise ConfigError(f"matcher.bnb_depth must be in 1..12, got {self.bnb_depth}")


@dataclass(frozen=True, eq=False)
class SearchWindow:
    """A discretised search window around a centre pose."""

    angle_offsets: np.ndarray  # (A,) heading offsets from the centre, radians, symmetric
    angular_step: float        # radians
    nx: int                    # x offsets -nx..nx cells
    ny: int                    # y offsets -ny..ny cells
    resolution: float          # cell size, metres

    @property
    def shape(self) -> tuple[int, int, int]:
        """Shape ``(A, 2ny+1, 2nx+1)`` of a score volume over this window."""
        return self.angle_offsets.shape[0], 2 * self.ny + 1, 2 * self.nx + 1

    def offsets(self, a, oy, ox) -> np.ndarray:
        """Pose offsets ``(dx, dy, dtheta)`` of candidate indices (volume indices, not signed offsets)."""
        return np.array([(ox - self.nx) * self.resolution, (oy - self.ny) * self.resolution,
                         self.angle_offsets[a]], dtype=float)


def as_points(points) -> np.ndarray:
    """Scan endpoints as a C-contiguous ``(n, 2)`` float64 array; rejects empty or non-finite input."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise ValueError(f"scan points must be a non-empty (n, 2) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("scan points must be finite")
    return pts


def angular_step(points: np.ndarray, resolution: float, cfg: MatcherConfig) -> float:
    """Heading step (radians) that moves the farthest point by at most one cell (:func:`step_moving_farthest`),
    at least the configured minimum."""
    if cfg.angular_step_deg > 0:
        return math.radians(cfg.angular_step_deg)
    return max(step_moving_farthest(points, resolution), math.radians(cfg.min_angular_step_deg))


def step_moving_farthest(points: np.ndarray, distance: float) -> float:
    """Heading step (radians) that moves the farthest of ``points`` by ``distance``:
    ``d_theta = arccos(1 - r^2 / (2 d_max^2))`` (Olson 2009, sec. IV-A)."""
    d_max = float(np.sqrt((points ** 2).sum(axis=1).max()))
    cos_step = 1.0 - distance ** 2 / (2.0 * max(d_max, 1e-9) ** 2)
    return math.acos(max(cos_step, -1.0))


def covariance_window(cfg: MatcherConfig) -> tuple[float, float, float]:
    """The config's covariance window as half-widths ``(x m, y m, theta rad)``."""
    return cfg.covariance_window_xy, cfg.covariance_window_xy, math.radians(cfg.covariance_window_deg)


def search_window(points: np.ndarray, resolution: float, cfg: MatcherConfig, window=None) -> SearchWindow:
    """Discretise the window ``(x m, y m, theta rad)`` half-widths (default: :func:`covariance_window`) into
    cells and steps."""
    if window is None:
        window = covariance_window(cfg)
    wx, wy, wt = (float(v) for v in window)
    if min(wx, wy, wt) < 0:
        raise ValueError(f"search window half-widths must not be negative, got {window}")
    step = angular_step(points, resolution, cfg)
    na = math.ceil(wt / step - 1e-9)
    nx = math.ceil(wx / resolution - 1e-9)
    ny = math.ceil(wy / resolution - 1e-9)
    return SearchWindow(np.arange(-na, na + 1) * step, step, nx, ny, resolution)


def rotated_scans(points: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The scan rotated by each heading, ``(A, n, 2)`` (NumPy form; ``scan_cells`` fuses it with
    the discretisation in a kernel)."""
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    x, y = points[None, :, 0], points[None, :, 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def scan_cells(points: np.ndarray, center, win: SearchWindow, origin, resolution: float) -> np.ndarray:
    """Cells ``(ix, iy)`` (int32, ``(A, n, 2)``) of the scan rotated to every heading of ``win``
    around pose ``center`` and moved to its position: ``floor((R p + t - origin) / resolution)``."""
    angles = float(center[2]) + win.angle_offsets
    return _kernels._discretize(points, angles, float(center[0]), float(center[1]),
                                float(origin[0]), float(origin[1]), float(resolution))


def log_prior(win: SearchWindow, cfg: MatcherConfig) -> np.ndarray:
    """Log Gaussian motion prior (up to a constant) of every candidate, centred on the window centre:
    ``-0.5 * ((dx^2 + dy^2) / sigma_xy^2 + dtheta^2 / sigma_theta^2)``, shape ``win.shape``."""
    dx = (np.arange(2 * win.nx + 1) - win.nx) * win.resolution
    dy = (np.arange(2 * win.ny + 1) - win.ny) * win.resolution
    st = math.radians(cfg.prior_sigma_theta_deg)
    return -0.5 * ((dx[None, None, :] ** 2 + dy[None, :, None] ** 2) / cfg.prior_sigma_xy ** 2
                   + (win.angle_offsets[:, None, None] / st) ** 2)


def window_from_covariance(cov, n_sigma: float, min_xy: float, max_xy: float,
                           min_deg: float, max_deg: float) -> tuple[float, float, float]:
    """Search half-widths ``(x m, y m, theta rad)``: ``n_sigma`` standard deviations of a
    pose covariance, clipped to ``[min, max]`` (wide for an uncertain prior, narrow otherwise)."""
    cov = np.asarray(cov, dtype=float)
    wxy = float(np.clip(n_sigma * math.sqrt(max(cov[0, 0], cov[1, 1], 0.0)), min_xy, max_xy))
    wth = float(np.clip(math.degrees(n_sigma * math.sqrt(max(cov[2, 2], 0.0))), min_deg, max_deg))
    return wxy, wxy, math.radians(wth)
