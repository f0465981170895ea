"""Smoothed occupancy likelihood grid that the correlative matchers score against.

Olson 2009, sec. III-A: the probability of an endpoint falls off with its
distance to the nearest obstacle, here ``exp(-d^2 / (2 sigma^2))``, cut to 0
beyond ``cap_sigmas * sigma``. Obstacles are the cells with ``p > 0.5``
(log-odds ``> 0``); free and unknown cells far from obstacles read near 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from . import _kernels


@dataclass(frozen=True, eq=False)
class LikelihoodGrid:
    """Likelihood in [0, 1] per cell, ``values[iy, ix]`` float32, in the grid's frame."""

    values: np.ndarray   # (h, w) float32 in [0, 1]
    origin: np.ndarray   # (2,) world (x0, y0) of the corner of cell (0, 0)
    resolution: float    # cell size, metres

    def __post_init__(self):
        values = np.ascontiguousarray(self.values, dtype=np.float32)
        if values.ndim != 2:
            raise ValueError(f"likelihood grid must be 2-D, got shape {values.shape}")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=np.float64).reshape(2))
        object.__setattr__(self, "resolution", float(self.resolution))

    def crop(self, lo, hi) -> LikelihoodGrid:
        """The cells overlapping the box from ``lo`` to ``hi`` (world x, y) as a grid of their own (one zero
        cell at ``lo`` when the box misses the grid): what a search reaching only that box needs."""
        h, w = self.values.shape
        ix0, iy0 = np.floor((np.asarray(lo, dtype=float) - self.origin) / self.resolution).astype(int)
        ix1, iy1 = np.floor((np.asarray(hi, dtype=float) - self.origin) / self.resolution).astype(int) + 1
        ix0, iy0, ix1, iy1 = max(ix0, 0), max(iy0, 0), min(ix1, w), min(iy1, h)
        if ix1 <= ix0 or iy1 <= iy0:
            return LikelihoodGrid(np.zeros((1, 1), np.float32), lo, self.resolution)
        return LikelihoodGrid(self.values[iy0:iy1, ix0:ix1], self.origin + np.array([ix0, iy0]) * self.resolution,
                              self.resolution)

    @classmethod
    def from_log_odds(cls, log_odds, origin, resolution: float, sigma: float,
                      weighted: bool = False, cap_sigmas: float = 3.0) -> LikelihoodGrid:
        """Blur the obstacles (``log_odds > 0``) of a log-odds grid into a likelihood.

        ``weighted`` multiplies by the occupancy probability of the nearest
        obstacle, so faint obstacles attract less than certain ones.
        """
        log_odds = np.asarray(log_odds)
        if log_odds.ndim != 2:
            raise ValueError(f"log-odds grid must be 2-D, got shape {log_odds.shape}")
        if not (resolution > 0 and sigma > 0 and cap_sigmas > 0):
            raise ValueError("resolution, sigma and cap_sigmas must be positive")
        if not weighted:
            return cls(_splat(log_odds, resolution, sigma, cap_sigmas), origin, resolution)
        log_odds = log_odds.astype(np.float64)
        obstacle = log_odds > 0.0
        values = np.zeros(log_odds.shape, dtype=np.float32)
        if obstacle.any():
            d_cells, (iy, ix) = distance_transform_edt(~obstacle, return_indices=True)
            d = d_cells * resolution
            lik = np.exp(-0.5 * (d / sigma) ** 2)
            lik[d > cap_sigmas * sigma] = 0.0
            if weighted:
                lik *= 1.0 / (1.0 + np.exp(-log_odds[iy, ix]))
            values[:] = lik
        return cls(values, origin, resolution)

    @classmethod
    def from_probability(cls, prob, origin, resolution: float, sigma: float, **kw) -> LikelihoodGrid:
        """As :meth:`from_log_odds` for a probability grid (``p > 0.5`` is an obstacle)."""
        p = np.clip(np.asarray(prob, dtype=np.float64), 1e-9, 1.0 - 1e-9)
        return cls.from_log_odds(np.log(p / (1.0 - p)), origin, resolution, sigma, **kw)

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    def lookup(self, points) -> np.ndarray:
        """Value of the cell holding each world point ``(n, 2)``; 0 outside the grid."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        return _kernels._lookup_nearest(self.values, self.origin[0], self.origin[1], self.resolution, pts)

    def interpolate(self, points) -> np.ndarray:
        """Bilinear interpolation between cell centres at each world point; 0 outside."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        return _kernels._lookup_bilinear(self.values, self.origin[0], self.origin[1], self.resolution, pts)


class LikelihoodCache:
    """Unweighted likelihood grids (:meth:`LikelihoodGrid.from_log_odds`) of windows of one log-odds grid that
    changes a little between calls, as local SLAM's active submap does between rebuilds.

    Keeps the obstacles of the whole grid at the last call and their splat. A call finds the cells whose obstacle
    status switched (in the box the caller says changed, or anywhere) and splats only around them
    (``_kernels._resplat_changed``), copies the window out and splats again, from the window's obstacles alone,
    the cells within the kernel's radius of a window edge that cuts the grid (``_kernels._clip_window``). Max is
    exact in float32, so the result equals ``from_log_odds(log_odds[iy0:iy1, ix0:ix1], ...)`` bit for bit,
    whatever grid of whatever history is passed without a box; :meth:`reset` (a new grid) only spares the
    comparison with the old one. Each result owns its values.
    """

    def __init__(self, resolution: float, sigma: float, cap_sigmas: float = 3.0):
        if not (resolution > 0 and sigma > 0 and cap_sigmas > 0):
            raise ValueError("resolution, sigma and cap_sigmas must be positive")
        self.resolution = float(resolution)
        self._kernel, self._radius = _splat_kernel(resolution, sigma, cap_sigmas)
        self._mask: np.ndarray | None = None     # (h, w) bool, the obstacles at the last call
        self._splat: np.ndarray | None = None    # (h, w) float32, their splat over the whole grid
        self._changed: np.ndarray | None = None  # (h * w // 64,) int64, room for the switched cells

    def reset(self) -> None:
        """Forget the grid: the next call splats afresh."""
        self._mask = self._splat = self._changed = None

    def window(self, log_odds, ix0: int, iy0: int, ix1: int, iy1: int, origin, changed=None) -> LikelihoodGrid:
        """The likelihood of the window ``log_odds[iy0:iy1, ix0:ix1]`` (a slice, as Python reads one) of the whole
        grid ``log_odds``, ``origin`` the world corner of the window's first cell. ``changed``, a box of cells
        ``(ix0, iy0, ix1, iy1)`` (half-open), says that the grid is the one of the last call and differs from it
        only inside the box (``hslam.mapping.inserter.insert_scan`` returns such boxes); only that part is then
        compared. None: anywhere."""
        lo = np.asarray(log_odds)
        if lo.ndim != 2:
            raise ValueError(f"log-odds grid must be 2-D, got shape {lo.shape}")
        (iy0, iy1, _), (ix0, ix1, _) = slice(iy0, iy1).indices(lo.shape[0]), slice(ix0, ix1).indices(lo.shape[1])
        if lo.dtype != np.float32:
            lo = lo.astype(np.float32)
        if self._mask is None or self._mask.shape != lo.shape:
            self._mask = np.empty(lo.shape, dtype=bool)
            self._changed = np.empty(lo.size // 64, dtype=np.int64)
            self._splat_afresh(lo)
        else:
            h, w = lo.shape
            x0, y0, x1, y1 = (0, 0, w, h) if changed is None else changed
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            n = _kernels._update_obstacles(lo, self._mask, y0, y1, x0, x1, self._changed)
            if n > self._changed.shape[0]:
                self._splat_afresh(lo)
            else:
                _kernels._resplat_changed(self._mask, self._kernel, self._radius, self._changed[:n], self._splat)
        values = self._splat[iy0:iy1, ix0:ix1].copy()
        if values.size:
            _kernels._clip_window(self._mask, self._kernel, self._radius, iy0, iy1, ix0, ix1, values)
        return LikelihoodGrid(values, origin, self.resolution)

    def _splat_afresh(self, lo: np.ndarray) -> None:
        np.greater(lo, 0.0, out=self._mask)
        np.logical_or(self._mask, np.isnan(lo), out=self._mask)  # a NaN is not <= 0: the splat reads an obstacle
        self._splat = np.zeros(lo.shape, dtype=np.float32)
        _kernels._splat_likelihood(lo, self._kernel, self._radius, self._splat)


def splat_radius(resolution: float, sigma: float, cap_sigmas: float = 3.0) -> int:
    """The radius in cells of the blur's kernel: every obstacle splats ``(2 radius + 1)^2`` cells."""
    return int(np.floor(cap_sigmas * sigma / resolution + 1e-9))


def _splat_kernel(resolution: float, sigma: float, cap_sigmas: float) -> tuple[np.ndarray, int]:
    """The float32 kernel ``exp(-d^2 / (2 sigma^2))`` over ``(2 radius + 1)^2`` cells, 0 beyond ``cap_sigmas * sigma``,
    and its radius in cells (:func:`splat_radius`)."""
    radius = splat_radius(resolution, sigma, cap_sigmas)
    d = np.arange(-radius, radius + 1) * resolution
    d2 = d[None, :] ** 2 + d[:, None] ** 2
    kernel = np.exp(-0.5 * d2 / sigma ** 2)
    kernel[d2 > (cap_sigmas * sigma) ** 2 * (1 + 1e-9)] = 0.0
    return kernel.astype(np.float32), radius


def _splat(log_odds, resolution: float, sigma: float, cap_sigmas: float) -> np.ndarray:
    """Unweighted likelihood by splatting a Gaussian kernel around each obstacle cell.

    Equal to ``exp(-d^2 / (2 sigma^2))`` of the distance to the nearest obstacle
    (cut beyond ``cap_sigmas * sigma``), but costs O(obstacles * kernel) instead
    of a distance transform of the whole grid: the real-time matcher rebuilds it
    every few scans.
    """
    kernel, radius = _splat_kernel(resolution, sigma, cap_sigmas)
    lo = np.asarray(log_odds)
    if lo.dtype != np.float32:  # a float32 window of a grid is read in place, strided: no copy per rebuild
        lo = lo.astype(np.float32)
    out = np.zeros(lo.shape, dtype=np.float32)
    _kernels._splat_likelihood(lo, kernel, radius, out)
    return out
