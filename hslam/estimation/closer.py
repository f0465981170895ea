"""The loop closer: proposes candidate old submaps from the EKF's prediction,
verifies them with the branch-and-bound matcher, and applies the accepted
ones as gated EKF updates (see ``hslam.estimation.loops`` for the rules).
"""

from __future__ import annotations

import collections
import dataclasses
import logging

import numpy as np

from .. import se2
from ..mapping.store import SubmapMeta, SubmapStore
from ..matching.branch_bound import BranchBoundMatcher
from ..matching.likelihood import LikelihoodGrid
from ..matching.search import MatcherConfig
from ..preprocess import PreprocessConfig, subsample
from .ekf import SubmapEKF
from .loops import LoopAttempt, LoopConfig, relative_cloud, search_window

log = logging.getLogger(__name__)


class LoopCloser:
    """Loop detection and closing against the finished submaps."""

    def __init__(self, cfg: LoopConfig, matcher_cfg: MatcherConfig, prep_cfg: PreprocessConfig,
                 store: SubmapStore):
        self.cfg = cfg
        # min_score lets branch and bound prune every node that cannot reach acceptance
        self.matcher_cfg = dataclasses.replace(matcher_cfg, angular_step_deg=cfg.angular_step_deg,
                                               min_score=cfg.min_score)
        self.prep_cfg = prep_cfg
        self.store = store
        self._matchers: collections.OrderedDict[int, BranchBoundMatcher] = collections.OrderedDict()
        self._last_accepted: dict[tuple[int, int], int] = {}
        self.attempts: list[LoopAttempt] = []
        self._since = 0
        self._drift: dict[int, np.ndarray] = {}

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_matchers"] = collections.OrderedDict()  # a cache: rebuilt from the store on demand
        return state

    def add_submap(self, index: int, drift: np.ndarray) -> None:
        """Submap ``index`` (already in the store) finished: it becomes a loop candidate. ``drift`` is
        the covariance of its internal drift (a rigid submap cannot correct it; loops against it inherit it)."""
        self._drift[index] = drift

    def _matcher(self, i: int) -> BranchBoundMatcher:
        m = self._matchers.pop(i, None)
        if m is None:
            g = self.store[i]
            lik = LikelihoodGrid.from_log_odds(g.logodds, g.origin, g.resolution, self.matcher_cfg.smoothing_sigma)
            m = BranchBoundMatcher(lik, self.matcher_cfg)
        self._matchers[i] = m
        while len(self._matchers) > self.cfg.max_cached:
            self._matchers.popitem(last=False)
        return m

    def _candidates(self, j: int, T_j_laser, ekf: SubmapEKF) -> list[tuple[float, int, np.ndarray, np.ndarray]]:
        """``(distance, i, predicted T_i_laser, its covariance)`` of the submaps the robot may be in,
        nearest to their centre first. The prediction is vectorised over all finished submaps."""
        idx = np.arange(min(len(self._drift), j - self.cfg.min_submap_gap + 1))
        if idx.size == 0:
            return []
        z, S = ekf.predict_relative_many(idx, j)
        T = se2.compose(z, T_j_laser)
        box = np.array([self.store.meta[i].extent for i in idx])
        slack = self.cfg.reach + self.cfg.window_sigmas * np.sqrt(np.maximum(S[:, 0, 0], S[:, 1, 1]))
        near = ((box[:, 0] - slack <= T[:, 0]) & (T[:, 0] <= box[:, 2] + slack)
                & (box[:, 1] - slack <= T[:, 1]) & (T[:, 1] <= box[:, 3] + slack))
        out = []
        for k in np.flatnonzero(near):
            meta = self.store.meta[idx[k]]
            if not meta.observed_near(T[k, :2], self.cfg.reach):
                continue
            Ja, _ = se2.compose_jacobians(z[k], T_j_laser)
            centre = 0.5 * (box[k, :2] + box[k, 2:])
            out.append((float(np.hypot(*(T[k, :2] - centre))), int(idx[k]), T[k], Ja @ S[k] @ Ja.T))
        out.sort(key=lambda c: c[0])
        return out[: self.cfg.max_candidates]

    @staticmethod
    def _overlap(meta: SubmapMeta, T_i_laser, cloud) -> float:
        """Fraction of the cloud that falls on cells the submap observed, at the predicted pose."""
        return float(np.count_nonzero(meta.observed_at(se2.transform_points(T_i_laser, cloud)))) / cloud.shape[0]

    def step(self, rec, local, ekf: SubmapEKF) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
        """Try to close loops after scan ``rec``; returns the accepted ``(i, j, z, R)``."""
        self._since += 1
        cfg = self.cfg
        if self._since < cfg.every_scans or local.submap.n_scans < cfg.min_active_scans or not self._drift:
            return []
        self._since = 0
        j, T_j_laser = rec.submap, rec.T_submap_laser
        candidates = self._candidates(j, T_j_laser, ekf)
        if not candidates:
            return []
        cloud = subsample(relative_cloud(local.recent_hits(cfg.cloud_scans), T_j_laser), cfg.cloud_subsample)
        if cloud.shape[0] < 20:
            return []
        accepted = []
        for _, i, T_i_laser, cov in candidates:
            last = self._last_accepted.get((i, j))
            if last is not None and rec.index - last < cfg.pair_cooldown_scans:
                continue
            if self._overlap(self.store.meta[i], T_i_laser, cloud) < cfg.min_overlap:
                continue
            drift = self._drift[i] + local.submap.successor_covariance()
            attempt = self._verify(rec.index, i, j, T_i_laser, cov, cloud, T_j_laser, ekf, drift)
            self.attempts.append(attempt)
            if attempt.accepted:
                self._last_accepted[(i, j)] = rec.index
                accepted.append((i, j, attempt.z, attempt.covariance))
                log.info("loop %d -> %d accepted at scan %d (score %.2f, saliency %.2f)",
                         i, j, rec.index, attempt.score, attempt.saliency)
        return accepted

    def _verify(self, scan, i, j, T_i_laser, cov, cloud, T_j_laser, ekf, drift) -> LoopAttempt:
        cfg = self.cfg
        res = self._matcher(i).match(cloud, T_i_laser, window=search_window(cov, cfg))
        nothing = np.zeros(3)
        if res is None:
            return LoopAttempt(scan, i, j, nothing, np.eye(3), 0.0, 0.0, np.nan, False, "no match")
        z = se2.compose(res.pose, se2.inverse(T_j_laser))
        Ja, _ = se2.compose_jacobians(res.pose, se2.inverse(T_j_laser))
        floor = np.diag([cfg.sigma_xy ** 2, cfg.sigma_xy ** 2, np.radians(cfg.sigma_deg) ** 2])
        R = Ja @ res.covariance @ Ja.T + floor + self.cfg.drift_weight * drift
        saliency = res.saliency / max(res.score, 1e-9)
        if res.score < cfg.min_score:
            return LoopAttempt(scan, i, j, z, R, res.score, saliency, np.nan, False, "low score")
        if saliency < cfg.min_saliency:
            return LoopAttempt(scan, i, j, z, R, res.score, saliency, np.nan, False, "ambiguous")
        g = ekf.update_relative(i, j, z, R, cfg.gate_probability)
        return LoopAttempt(scan, i, j, z, R, res.score, saliency, g.mahalanobis2, g.accepted,
                           "accepted" if g.accepted else "gate")
