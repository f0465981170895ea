"""Real-time correlative scan matcher (Olson 2009): exhaustive search of a
small ``(x, y, theta)`` window around the prior, with the covariance of the
match from the score surface.

Score of a candidate pose ``x`` (exact form)::

    s(x)     = mean over endpoints of the likelihood cell under the endpoint   in [0, 1]
    total(x) = s(x) + T * log N(x; prior, diag(sigma_xy^2, sigma_xy^2, sigma_theta^2))   (motion_prior)
             = s(x) - T/2 * ((dx^2 + dy^2) / sigma_xy^2 + dtheta^2 / sigma_theta^2)

``T`` is ``cfg.temperature``: ``s / T`` is the scan's log-likelihood in nats,
so ``total / T`` is the log posterior (up to a constant) and the covariance
weights are ``w_i = exp((total_i - total_max) / T)`` (Olson 2009
sec. IV-C). The best lattice candidate maximises ``total``; ``MatchResult.score``
is its ``s`` (without the prior); with ``cfg.refine`` the pose is then
refined off-lattice on the bilinear likelihood.
"""

from __future__ import annotations

import functools

import numpy as np

from ..se2 import wrap
from ..types import MatchResult
from . import _kernels
from .likelihood import LikelihoodGrid
from .search import MatcherConfig, SearchWindow, as_points, log_prior, scan_cells, search_window


def match(grid: LikelihoodGrid, points, prior, cfg: MatcherConfig, window=None,
          covariance: bool = True, share: bool = False) -> MatchResult:
    """Match scan ``points`` ``(n, 2)`` (scan frame) against ``grid`` around pose ``prior``
    (grid frame); ``window`` = half-widths ``(x m, y m, theta rad)``, default from ``cfg``.
    ``covariance=False`` leaves the score surface's covariance out (``MatchResult.covariance`` None):
    local SLAM uses the pose and score only, and the covariance was a twentieth of its time.
    ``share`` (with the motion prior on) adds :func:`prior_share` of the surface."""
    pts = as_points(points)
    prior = np.asarray(prior, dtype=float).reshape(3)
    win = search_window(pts, grid.resolution, cfg, window)
    score, total = score_surface(grid, pts, prior, win, cfg, cfg.motion_prior)
    best = np.unravel_index(int(np.argmax(total)), total.shape)
    lattice = lattice_pose(prior, win, best)
    pose = refine(grid, pts, lattice, win, cfg, prior if cfg.motion_prior else None) if cfg.refine else lattice
    cov = surface_covariance(total, win, best, cfg) if covariance else None
    kept = prior_share(total, win, cfg) if share and cfg.motion_prior else None
    return MatchResult(pose, float(score[best]), cov, pts.shape[0], kept)


def prior_share(total: np.ndarray, win: SearchWindow, cfg: MatcherConfig) -> np.ndarray:
    """How much of the motion prior decides a real-time match, per direction: the posterior's x, y spread
    over the window (weights ``exp((total - max) / T)``, headings summed out, no floor) over the prior's own
    spread on the same window, ``(2, 2)`` in the grid frame, its eigenvalues clipped to [0, 1]. About the
    identity along a featureless corridor (the scan cannot tell where along it the robot is, so the
    odometry says), low where walls pin the position (median largest eigenvalue measured: intel 0.29,
    fr079 0.30; the lattice and the score's temperature keep it above 0). Costs an exponential over the
    score volume, as :func:`surface_covariance` does."""
    w = np.exp((total - total.max()) / cfg.temperature).sum(axis=0)  # (2ny+1, 2nx+1)
    post = _spread(w / w.sum(), win.resolution)
    prior = _prior_spread(win.nx, win.ny, win.resolution, cfg.prior_sigma_xy)
    searched = np.diag(prior) > 0.0
    if searched.all():
        v = np.linalg.solve(prior, post)
        v = 0.5 * (v + v.T)
    else:  # cells far wider than the prior (its weight underflows off the centre): the prior decided that axis
        scale = np.where(searched, 1.0 / np.sqrt(np.where(searched, np.diag(prior), 1.0)), 0.0)
        v = post * np.outer(scale, scale) + np.diag(~searched).astype(float)
    vals, vecs = np.linalg.eigh(v)
    return (vecs * np.clip(vals, 0.0, 1.0)) @ vecs.T


def _spread(w: np.ndarray, resolution: float) -> np.ndarray:
    """Covariance ``(2, 2)`` of the x, y offsets of a window's cells under the normalised weights ``w``."""
    ny, nx = (w.shape[0] - 1) // 2, (w.shape[1] - 1) // 2
    dx = (np.arange(-nx, nx + 1) * resolution)[None, :]
    dy = (np.arange(-ny, ny + 1) * resolution)[:, None]
    mx, my = float((w * dx).sum()), float((w * dy).sum())
    sxx = float((w * dx * dx).sum()) - mx * mx
    syy = float((w * dy * dy).sum()) - my * my
    sxy = float((w * dx * dy).sum()) - mx * my
    return np.array([[sxx, sxy], [sxy, syy]])


@functools.lru_cache(maxsize=64)
def _prior_spread(nx: int, ny: int, resolution: float, sigma: float) -> np.ndarray:
    """The Gaussian motion prior's own x, y spread on a window of ``(2ny+1, 2nx+1)`` cells (cut off by it)."""
    dx = (np.arange(-nx, nx + 1) * resolution)[None, :]
    dy = (np.arange(-ny, ny + 1) * resolution)[:, None]
    w = np.exp(-0.5 * (dx * dx + dy * dy) / sigma ** 2)
    return _spread(w / w.sum(), resolution)


def score_surface(grid: LikelihoodGrid, pts: np.ndarray, center, win: SearchWindow, cfg: MatcherConfig,
                  with_prior: bool) -> tuple[np.ndarray, np.ndarray]:
    """Scores ``s`` and totals (``s`` plus the weighted log prior centred on ``center``) of every candidate."""
    cells = scan_cells(pts, center, win, grid.origin, grid.resolution)
    score = _kernels._score_volume(grid.values, cells, win.nx, win.ny)
    total = score + cfg.temperature * log_prior(win, cfg) if with_prior else score
    return score, total


def lattice_pose(center, win: SearchWindow, index) -> np.ndarray:
    """Pose of the candidate at volume ``index = (a, oy, ox)``."""
    pose = np.asarray(center, dtype=float) + win.offsets(*index)
    pose[2] = wrap(pose[2])
    return pose


def surface_covariance(total: np.ndarray, win: SearchWindow, best, cfg: MatcherConfig) -> np.ndarray:
    """Covariance of the score surface (Olson 2009, sec. IV-C).

    ``w_i = exp((total_i - max total) / T)``, ``mu = sum w_i x_i / sum w_i``,
    ``Sigma = sum w_i x_i x_i^T / sum w_i - mu mu^T`` with ``x_i`` the offsets
    (headings relative to the best candidate), then floored so that no direction
    has a std below ``covariance_floor`` cells (x, y) or heading steps.
    """
    w = np.exp((total - total.max()) / cfg.temperature).ravel()
    a, xy = _lattice_offsets(win.shape, win.resolution)
    x = xy.copy()
    x[:, 2] = win.angle_offsets[a] - win.angle_offsets[best[0]]
    w = w / w.sum()
    mu = w @ x
    sigma = (x * w[:, None]).T @ x - np.outer(mu, mu)
    return floor_covariance(sigma, cfg.covariance_floor * np.array([win.resolution, win.resolution,
                                                                    win.angular_step]))


@functools.lru_cache(maxsize=64)
def _lattice_offsets(shape: tuple[int, int, int], resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """For the candidates of a window of ``shape`` in volume order: their heading index ``a`` and an
    ``(N, 3)`` array of their ``(ox, oy)`` offsets in metres (third column left 0 for the caller).
    Cached (read-only): the real-time matcher asks for the same few shapes scan after scan."""
    a, oy, ox = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), np.arange(shape[2]), indexing="ij")
    xy = np.stack([ox.ravel() * resolution, oy.ravel() * resolution, np.zeros(a.size)], axis=1)
    a = a.ravel()
    a.flags.writeable = xy.flags.writeable = False
    return a, xy


def floor_covariance(sigma: np.ndarray, floor_std: np.ndarray) -> np.ndarray:
    """Raise every eigenvalue of ``sigma``, scaled by ``floor_std`` per axis, to at least 1."""
    floor_std = np.asarray(floor_std)
    if not (floor_std > 0).all():  # the method, not np.all: this runs for every match
        return 0.5 * (sigma + sigma.T)
    scale = np.outer(floor_std, floor_std)
    scaled = sigma / scale
    vals, vecs = np.linalg.eigh(0.5 * (scaled + scaled.T))
    scaled = (vecs * np.maximum(vals, 1.0)) @ vecs.T
    return scaled * scale


def refine(grid: LikelihoodGrid, pts: np.ndarray, start, win: SearchWindow, cfg: MatcherConfig,
           prior=None) -> np.ndarray:
    """Pattern search off the lattice: try the 26 neighbours at half a cell and half a
    heading step, move to the best, halve the steps ``cfg.refine_levels`` times.

    The objective is the bilinear mean likelihood plus, when ``prior`` is given,
    ``T`` times its log Gaussian prior, as for the lattice total.
    """
    step = 0.5 * np.array([win.resolution, win.resolution, win.angular_step])
    inv_var = 1.0 / np.array([cfg.prior_sigma_xy, cfg.prior_sigma_xy, np.radians(cfg.prior_sigma_theta_deg)]) ** 2
    weight = 0.0 if prior is None else cfg.temperature
    center = np.zeros(3) if prior is None else np.asarray(prior, dtype=float)
    pose = _kernels._refine(grid.values, grid.origin[0], grid.origin[1], grid.resolution, pts,
                            np.asarray(start, dtype=float), step, cfg.refine_levels, center, inv_var, weight)
    pose[2] = wrap(pose[2])
    return pose
