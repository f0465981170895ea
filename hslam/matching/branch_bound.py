"""Branch-and-bound correlative matcher for wide windows (loop closure), after
Cartographer's fast correlative scan matcher (Hess et al. 2016, sec. V).

It maximises the same lattice score ``s`` as the real-time matcher (mean
likelihood under the endpoints) *without* the motion prior: a loop search
window already comes from the prior's covariance, and the caller thresholds
the pure score. Per level ``d`` a max-pooled grid holds, for every block of
``2^d x 2^d`` translations, the max of the cells any endpoint can reach, so a
block's bound never under-estimates its candidates and pruning is exact: the
best score equals the exhaustive maximum on the same discretisation.

After the best, a second search skips every candidate within
``saliency_distance`` *and* ``saliency_angle_deg`` of it; its best is the
``second_score`` of a distinct other peak (its saliency).
That search prunes at ``score - saliency_margin`` (a low second peak is costly
to find exactly under loose coarse bounds and does not matter), so
``second_score = max(best distinct score, score - saliency_margin, 0)`` and
the saliency ``score - second_score`` is exact up to ``saliency_margin``.
The pose is then refined off the lattice and the covariance taken from the
score surface over ``covariance_window_xy`` / ``covariance_window_deg`` around
the best, both without the prior. The caller gives the score threshold
(``min_score``): the loop closer its ``loops.min_score``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels
from .correlative import lattice_pose, refine, score_surface, surface_covariance
from .likelihood import LikelihoodGrid
from .search import MatcherConfig, as_points, covariance_window, scan_cells, search_window


@dataclass(frozen=True, eq=False)
class SearchResult:
    """A wide-window match: best pose, its score and that of the best distinct other peak."""

    pose: np.ndarray        # (3,) pose of the scan in the grid's frame
    score: float            # lattice mean likelihood of the best candidate, in [0, 1]
    second_score: float     # max(best distinct score, score - saliency_margin, 0)
    covariance: np.ndarray  # (3, 3) from the local score surface around the best
    n_points: int           # endpoints used

    @property
    def saliency(self) -> float:
        """How far the best peak stands above the best distinct other one."""
        return self.score - self.second_score


def max_pool_stack(values: np.ndarray, depth: int) -> np.ndarray:
    """Levels ``0..depth-1`` of sliding-window maxima, ``(depth, h + W - 1, w + W - 1)`` float32
    with ``W = 2^(depth-1)``: ``out[d, r, c] = max(values[r - 2^d + 1 : r + 1, c - 2^d + 1 : c + 1])``
    (cells outside the grid count as 0; values are likelihoods, >= 0).

    Doubling: a window of ``2^d`` is two windows of ``2^(d-1)`` side by side, so
    ``A_d[r, c]`` is the max of ``A_(d-1)`` at ``(r, c)``, ``(r - h, c)``, ``(r, c - h)`` and ``(r - h, c - h)``,
    ``h = 2^(d-1)``:
    four reads per cell and level (``_kernels._max_pool_level``) instead of a filter whose width grows with the level.
    """
    out = _level_zero(values, depth)
    for d in range(1, depth):
        _kernels._max_pool_level(out[d - 1], 1 << (d - 1), out[d])
    return out


def _level_zero(values: np.ndarray, depth: int) -> np.ndarray:
    """The ``max_pool_stack`` array with only level 0 written (the grid, zero around it); the others are
    left unwritten (``_max_pool_level`` writes every cell of a level it builds), so the operating system
    maps their pages only when a level is built, and a level never built costs no memory."""
    h, w = values.shape
    big = 1 << (depth - 1)
    out = np.empty((depth, h + big - 1, w + big - 1), dtype=np.float32)
    out[0, h:, :] = 0.0
    out[0, :h, w:] = 0.0
    out[0, :h, :w] = values
    return out


class BranchBoundMatcher:
    """Wide-window matcher over one grid; the max-pooled levels (up to ``bnb_depth`` float32 copies of
    the grid, each grown by ``2^(bnb_depth-1) - 1`` cells: crop a submap to what it observed before
    building one) are built once each, when a search first needs them: a narrow window's search
    starts from a fine level and never needs the coarse ones."""

    def __init__(self, grid: LikelihoodGrid, cfg: MatcherConfig):
        self.grid = grid
        self.cfg = cfg
        self._pooled = _level_zero(grid.values, cfg.bnb_depth)
        self._built = 1  # levels 0 .. _built - 1 are written

    def _levels(self, top: int) -> np.ndarray:
        """The max-pooled stack with levels ``0..top`` built (``max_pool_stack``'s, level by level)."""
        while self._built <= top:
            d = self._built
            _kernels._max_pool_level(self._pooled[d - 1], 1 << (d - 1), self._pooled[d])
            self._built += 1
        return self._pooled

    def match(self, points, prior, window=None, min_score: float = 0.0) -> SearchResult | None:
        """Best pose of scan ``points`` (scan frame) within ``window`` = half-widths
        ``(x m, y m, theta rad)`` around ``prior`` (default: the config's covariance window);
        ``None`` when no candidate scores above ``min_score`` (default 0: any that scores)."""
        cfg, grid = self.cfg, self.grid
        pts = as_points(points)
        prior = np.asarray(prior, dtype=float).reshape(3)
        win = search_window(pts, grid.resolution, cfg, window)
        found = self._search(scan_cells(pts, prior, win, grid.origin, grid.resolution), win, min_score)
        if found is None:
            return None
        score, second, (a, ox, oy) = found
        best = lattice_pose(prior, win, (a, oy + win.ny, ox + win.nx))
        local = search_window(pts, grid.resolution, cfg, covariance_window(cfg))
        _, total = score_surface(grid, pts, best, local, cfg, with_prior=False)
        covariance = surface_covariance(total, local, (local.shape[0] // 2, local.ny, local.nx), cfg)
        pose = refine(grid, pts, best, local, cfg) if cfg.refine else best
        return SearchResult(pose, score, second, covariance, pts.shape[0])

    def best(self, points, center, window, cfg: MatcherConfig | None = None,
             min_score: float = 0.0) -> tuple[np.ndarray, float] | None:
        """The best lattice pose of scan ``points`` within ``window`` = half-widths ``(x m, y m, theta rad)``
        around ``center`` and its score, or ``None`` when nothing scores above ``min_score``: the first
        search of :meth:`match` alone (no distinct-peak search, no refinement, no covariance), for a caller
        that refines the pose itself. ``cfg`` (default: the matcher's) may set another heading step or fewer
        levels (``bnb_depth`` at most the matcher's)."""
        cfg = self.cfg if cfg is None else cfg
        if cfg.bnb_depth > self.cfg.bnb_depth:
            raise ValueError(f"bnb_depth {cfg.bnb_depth} exceeds the matcher's {self.cfg.bnb_depth}")
        pts = as_points(points)
        center = np.asarray(center, dtype=float).reshape(3)
        win = search_window(pts, self.grid.resolution, cfg, window)
        search = self._top(scan_cells(pts, center, win, self.grid.origin, self.grid.resolution), win, cfg.bnb_depth)
        score, a, ox, oy = _kernels._bnb(*search, min_score, np.zeros(5))
        if a < 0:
            return None
        return lattice_pose(center, win, (int(a), int(oy) + win.ny, int(ox) + win.nx)), float(score)

    def distinct(self, points, center, window, cfg: MatcherConfig | None = None) -> float:
        """How far the best lattice pose of :meth:`best` (same arguments; ``cfg`` sets the heading step, the
        distinct-peak rule is the matcher's) stands above the best distinct other peak, at most
        ``saliency_margin``; 0 when nothing scores."""
        cfg = self.cfg if cfg is None else cfg
        pts = as_points(points)
        center = np.asarray(center, dtype=float).reshape(3)
        win = search_window(pts, self.grid.resolution, cfg, window)
        found = self._search(scan_cells(pts, center, win, self.grid.origin, self.grid.resolution), win, 0.0)
        return 0.0 if found is None else found[0] - found[1]

    def _top(self, cells: np.ndarray, win, depth: int | None = None) -> tuple:
        """The arguments of ``_kernels._bnb`` up to its threshold: the levels (at most ``depth``, default the
        config's), the window and the coarsest nodes."""
        h, w = self.grid.shape
        depth = self.cfg.bnb_depth if depth is None else depth
        top = min(depth - 1, math.ceil(math.log2(2 * max(win.nx, win.ny) + 1)))
        pooled = self._levels(top)
        return (pooled, h, w, cells, win.nx, win.ny, top,
                *_kernels._top_nodes(pooled, h, w, cells, win.nx, win.ny, top))

    def _search(self, cells: np.ndarray, win, min_score: float) -> tuple[float, float, tuple[int, int, int]] | None:
        """``(score, second_score, (a, ox, oy))`` of the best candidate, or ``None`` below ``min_score``.
        Both searches share the coarsest level's bounds."""
        cfg = self.cfg
        search = self._top(cells, win)
        score, a, ox, oy = _kernels._bnb(*search, min_score, np.zeros(5))
        if a < 0:
            return None
        exclusion = np.array([a, ox, oy, (cfg.saliency_distance / self.grid.resolution) ** 2,
                              math.radians(cfg.saliency_angle_deg) / win.angular_step])
        floor = max(score - cfg.saliency_margin, 0.0)
        second, a2, _, _ = _kernels._bnb(*search, floor, exclusion)
        return float(score), float(second) if a2 >= 0 else floor, (int(a), int(ox), int(oy))
