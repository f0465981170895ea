"""Loop detection and closing ("data association in the large", Wang 2004, sec. 3.5).

Every ``every_path`` metres (or ``every_angle_deg`` of turning), the old submaps whose predicted pose relative to
the active one (from the EKF, with its covariance) puts the robot inside what
they observed become candidates. The recent scans, stacked into one cloud in
the current laser frame, are matched against each candidate's grid with the
branch-and-bound matcher over a window of a few sigmas of the predicted pose
(wide after a long loop, narrow after a short one). A match becomes an EKF
update only if it scores high enough, is salient (best peak clearly above the
best distinct other peak: repetitive corridors give confident wrong answers
otherwise), and passes the chi-square gate. Precision before recall.

:class:`LoopCloser` does it: it proposes the candidates, verifies them and
applies the accepted ones; :class:`LoopConfig` holds the rules,
:class:`LoopAttempt` records each verified candidate (a row of loops.csv).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import se2
from ..mapping.store import SubmapMeta, SubmapStore
from ..matching.branch_bound import BranchBoundMatcher
from ..matching.likelihood import LikelihoodGrid
from ..matching.search import MatcherConfig, window_from_covariance
from ..options import opt
from ..preprocess import PreprocessConfig, subsample
from .ekf import SubmapEKF, chi2_bound

log = logging.getLogger(__name__)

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
    confirm_within: float = opt(5.0, "a pending match waits at most this many query-cloud lengths of path for its "
                                     "confirmation, and a match the gate refused as long for an independent one "
                                     "that agrees with it")
    min_score: float = opt(0.4, "accept a loop only when the mean likelihood of the cloud is at least this (a match in "
                                "a narrow window, a wide one, or one confirming a pending match)")
    min_score_wide: float = opt(0.55, "a match in a window wider than confirm_xy or confirm_deg scoring at least "
                                      "this waits for one confirmation ...")
    wide_confirmations: int = opt(2, "... and one scoring between min_score and min_score_wide for this many: a wide "
                                     "window holds more wrong peaks, so a weaker match needs more independent clouds "
                                     "agreeing on it")
    min_saliency: float = opt(0.08, "accept only when (best - best distinct other) / best is at least this")
    gate_probability: float = opt(0.999, "chi-square (3 dof) gate of the innovation")
    joint_sigma_ratio: float = opt(1.5, "two matches from independent query clouds that agree, both refused by the gate, "
                                        "are applied together (the filter's prediction is what is wrong) only when "
                                        "each is within this many times the gate's Mahalanobis distance: the filter's "
                                        "stds may be this much too small, no more (a street of identical blocks "
                                        "aliases consecutive clouds alike, far outside the gate); 0 = never")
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
    reason: str                # "accepted", "joint" (a refused match applied once an independent one agreed),
    #                            or why not ("pending": waits for a confirming match; "gate": the filter disagrees;
    #                            "inconsistent": it breaks loops accepted before; "retracted": accepted, then taken
    #                            out when two independent matches broke it)
    window: tuple = (0.0, 0.0, 0.0)  # search half-widths (x m, y m, theta rad)


def candidate_window(cov: np.ndarray, cfg: LoopConfig, max_xy: float) -> tuple[float, float, float]:
    """The branch-and-bound search window around a candidate's predicted pose, of covariance ``cov``:
    half-widths ``(x m, y m, theta rad)``, ``window_sigmas`` of it, at least the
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


class LoopCloser:
    """Loop detection and closing against the finished submaps."""

    def __init__(self, cfg: LoopConfig, matcher_cfg: MatcherConfig, prep_cfg: PreprocessConfig,
                 store: SubmapStore, match_range: float = np.inf):
        self.cfg = cfg
        self.match_range = match_range  # the query cloud keeps the returns within this distance of the robot
        # _verify gives branch and bound the window's own score threshold, so it prunes every node that
        # cannot reach acceptance
        self.matcher_cfg = dataclasses.replace(matcher_cfg, angular_step_deg=cfg.angular_step_deg)
        self.prep_cfg = prep_cfg
        self.store = store
        self._matchers: collections.OrderedDict[int, BranchBoundMatcher] = collections.OrderedDict()
        self._last_accepted: dict[tuple[int, int], float] = {}  # pair -> path (m) at its last accepted loop
        self.attempts: list[LoopAttempt] = []
        self._last_try = np.zeros(2)  # local.travelled at the last try
        self._last_tried: dict[tuple[int, int], float] = {}  # pair -> path (m) at its last verification
        self._pending: dict[int, _Pending] = {}  # old submap -> a wide-window match awaiting confirmation
        self._gated: list[_Gated] = []  # recent matches the gate refused (see _joint)
        self._joined: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # applied by _joint, for step's return
        self._applied: list[tuple[int, int, np.ndarray, np.ndarray, int]] = []  # loops in the EKF: (i, j, z, R,
        #                                                                          its journal entry)
        self._applied_table = _GrowingArrays()  # self._applied as arrays, extended as it grows
        self._conflicts: list[_Conflict] = []  # recent matches refused for breaking loops applied before
        self._retracted: list[tuple[int, int, np.ndarray]] = []  # (i, j, z) taken out, for the caller's graph
        self._drift: dict[int, np.ndarray] = {}

    def add_submap(self, index: int, drift: np.ndarray) -> None:
        """Submap ``index`` (already in the store) finished: it becomes a loop candidate. ``drift`` is
        the covariance of its internal drift (a rigid submap cannot correct it; loops against it inherit it)."""
        self._drift[index] = drift

    def _matcher(self, i: int) -> BranchBoundMatcher:
        m = self._matchers.pop(i, None)
        if m is None:
            g = self.store.get(i, moving=False)  # the matcher scores the log-odds only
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
    def _overlap(meta: SubmapMeta, T_i_laser, cloud, slack: float) -> float:
        """Fraction of the cloud that falls within ``slack`` (the search window's reach) of cells the
        submap observed, at the predicted pose: an uncertain prediction is not screened out on a guess."""
        hits = meta.observed_within(se2.transform_points(T_i_laser, cloud), slack)
        return float(np.count_nonzero(hits)) / cloud.shape[0]

    def step(self, rec, local, ekf: SubmapEKF) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
        """Try to close loops after scan ``rec``; returns the accepted ``(i, j, z, R)``."""
        cfg = self.cfg
        path = float(local.travelled[0])
        j, T_j_laser = rec.submap, rec.T_submap_laser
        for i in [i for i, p in self._pending.items() if path - p.path > cfg.confirm_within * cfg.cloud_path]:
            del self._pending[i]  # too old to confirm: forget it
        # wide-window matches are verified again, narrowly, as soon as an independent cloud is there
        queue = [(i, *self._hypothesis(p, j, T_j_laser, ekf), p) for i, p in self._pending.items()
                 if path - p.path >= cfg.cloud_path]
        moved = local.travelled - self._last_try
        if self._drift and (moved[0] >= cfg.every_path or moved[1] >= np.radians(cfg.every_angle_deg)):
            self._last_try = local.travelled.copy()
            queue += [(i, T, candidate_window(cov, cfg, self._extent_radius(i)), None)
                      for _, i, T, cov in self._candidates(j, T_j_laser, ekf) if i not in self._pending]
        if not queue:
            return []
        cloud = query_cloud(local.recent_hits(cfg.cloud_path), T_j_laser, cfg, self.match_range)
        if cloud.shape[0] < 20:
            return []
        r_max = float(np.sqrt((cloud ** 2).sum(axis=1).max()))
        accepted = []
        for i, T_i_laser, window, pending in queue:
            last = self._last_accepted.get((i, j))
            if last is not None and path - last < cfg.pair_cooldown_path:
                continue
            tried = self._last_tried.get((i, j))
            if pending is None and tried is not None and path - tried < cfg.cloud_path:
                continue  # the cloud still shares most scans with the last one tried here: same answer
            self._last_tried[(i, j)] = path
            # how far the cloud may move beyond what the narrowest window allows: no slack for a
            # confident prediction (the screen is exact there), more as the prediction gets uncertain
            extra_xy = max(window[0] - cfg.min_window_xy, 0.0)
            extra_th = min(max(window[2] - np.radians(cfg.min_window_deg), 0.0), np.pi / 2)
            slack = extra_xy + r_max * np.sin(extra_th)
            if self._overlap(self.store.meta[i], T_i_laser, cloud, slack) < cfg.min_overlap:
                continue
            drift = self._drift[i] + local.submap.successor_covariance()
            attempt = self._verify(rec.index, i, j, T_i_laser, window, cloud, T_j_laser, ekf, drift, pending, path)
            accepted += self._joined
            self._joined = []
            self.attempts.append(attempt)
            if attempt.accepted:
                self._last_accepted[(i, j)] = path
                accepted.append((i, j, attempt.z, attempt.covariance))
                log.info("loop %d -> %d accepted at scan %d (score %.2f, saliency %.2f)",
                         i, j, rec.index, attempt.score, attempt.saliency)
        return accepted

    def _confirmed_pending(self, i: int, j: int, z, R, ekf: SubmapEKF, path: float) -> int | None:
        """The old submap of a pending match from an independent cloud that agrees with the match
        ``z = T_i_j`` (:meth:`_agreeing`). Another submap than ``i`` (``i``'s own pending match is verified
        on its hypothesis): a robot leaving the place it recognised sees the next old submap, not the same one."""
        others = [p for k, p in self._pending.items() if k != i]
        return next((p.i for p, _, _ in self._agreeing(others, i, j, z, R, ekf, path)), None)

    def _hypothesis(self, p: "_Pending", j: int, T_j_laser, ekf: SubmapEKF):
        """Where a pending match puts the robot in submap ``i`` now (carried along the chain when the
        active submap changed since), and the narrow window that verifies it."""
        z = p.z if p.j == j else se2.compose(p.z, ekf.predict_relative(p.j, j)[0])
        cfg = self.cfg
        return se2.compose(z, T_j_laser), (cfg.min_window_xy, cfg.min_window_xy, np.radians(cfg.min_window_deg))

    def _applied_arrays(self):
        """The loops in the EKF as arrays ``(i, j, z, R)`` (read-only views)."""
        return self._applied_table(self._applied)

    def take_retracted(self) -> list[tuple[int, int, np.ndarray]]:
        """The loops ``(i, j, z)`` taken out of the EKF since the last call (the caller's graph drops them)."""
        out, self._retracted = self._retracted, []
        return out

    def _extent_radius(self, i: int) -> float:
        x0, y0, x1, y1 = self.store.meta[i].extent
        return 0.5 * float(np.hypot(x1 - x0, y1 - y0)) + self.cfg.reach

    def _verify(self, scan, i, j, T_i_laser, window, cloud, T_j_laser, ekf, drift, pending, path) -> LoopAttempt:
        cfg = self.cfg
        wide = window[0] > cfg.confirm_xy or window[2] > np.radians(cfg.confirm_deg)
        res = self._matcher(i).match(cloud, T_i_laser, window=window, min_score=cfg.min_score)
        nothing = np.zeros(3)
        if res is None:
            return LoopAttempt(scan, i, j, nothing, np.eye(3), 0.0, 0.0, np.nan, False, "no match", window)
        z = se2.compose(res.pose, se2.inverse(T_j_laser))
        Ja, _ = se2.compose_jacobians(res.pose, se2.inverse(T_j_laser))
        floor = np.diag([cfg.sigma_xy ** 2, cfg.sigma_xy ** 2, np.radians(cfg.sigma_deg) ** 2])
        R = Ja @ res.covariance @ Ja.T + floor + self.cfg.drift_weight * drift
        saliency = res.saliency / max(res.score, 1e-9)

        def attempt(m2, ok, reason):
            return LoopAttempt(scan, i, j, z, R, res.score, saliency, m2, ok, reason, window)

        if res.score < cfg.min_score:  # branch and bound may report a score at its threshold
            return attempt(np.nan, False, "low score")
        if saliency < cfg.min_saliency:
            return attempt(np.nan, False, "ambiguous")
        if pending is not None:
            del self._pending[i]
            z_then, R_then = pending.z, pending.R
            if pending.j != j:  # carried along the chain, with its uncertainty
                z_then, R_then = _composed(pending.z, pending.R, *ekf.predict_relative(pending.j, j))
            if not _agree(z, R, z_then, R_then, cfg.gate_probability):
                return attempt(np.nan, False, "unconfirmed")
            if pending.left > 1:  # confirmed once more, and more confirmations are wanted
                self._pending[i] = _Pending(i, z, R, j, path, pending.left - 1)
                return attempt(np.nan, False, "pending")
        elif wide:
            # a wide window holds more wrong peaks: its match waits for independent clouds to confirm
            # it, one when it scored min_score_wide, more when it scored less; a wide match of another old
            # submap pending from an earlier, independent cloud that puts this one where it is confirms it
            other = self._confirmed_pending(i, j, z, R, ekf, path)
            if other is None:
                left = 1 if res.score >= cfg.min_score_wide else cfg.wide_confirmations
                self._pending[i] = _Pending(i, z, R, j, path, left)
                return attempt(np.nan, False, "pending")
            earlier = self._pending.pop(other)
            if earlier.left > 1:
                self._pending[i] = _Pending(i, z, R, j, path, earlier.left - 1)
                return attempt(np.nan, False, "pending")
        g = ekf.update_relative(i, j, z, R, cfg.gate_probability, keep=self._applied_arrays())
        if g.broken:  # the loops accepted before would no longer fit: the new one is the suspect ...
            if self._retract(scan, i, j, z, R, ekf, path, res.score, saliency, g.broken_ids, pending is not None):
                return attempt(g.mahalanobis2, True, "accepted")  # ... unless an independent one agrees
            log.info("loop %d -> %d refused: it breaks %d earlier loops", i, j, g.broken)
            return attempt(g.mahalanobis2, False, "inconsistent")
        if not g.accepted and self._joint(scan, i, j, z, R, ekf, path, res.score, saliency, g.mahalanobis2):
            # the two agree: this one too, whatever its own gate says after the first (each alone moves the
            # chain by its own share only), the loops accepted before still checked
            g = ekf.update_relative(i, j, z, R, cfg.gate_probability, keep=self._applied_arrays(), gated=False)
            if g.broken:
                return attempt(g.mahalanobis2, False, "inconsistent")
            self._applied.append((i, j, z, R, g.entry))
            return attempt(g.mahalanobis2, True, "accepted")
        if g.accepted:
            self._applied.append((i, j, z, R, g.entry))
        return attempt(g.mahalanobis2, g.accepted, "accepted" if g.accepted else "gate")

    def _retract(self, scan, i, j, z, R, ekf: SubmapEKF, path: float, score: float, saliency: float,
                 broken, wide: bool) -> bool:
        """A match refused because it breaks loops applied before, and an earlier refused one from an
        independent query cloud (as in :meth:`_joint`) that agrees with it and breaks some of the same
        loops: two clouds against one loop say the loop is the wrong one (one wrong loop otherwise vetoes
        every right one after it: freiburg-campus at seed 9 refused 62). The loops both break are taken
        out of the EKF (:meth:`SubmapEKF.without`), then the earlier match and this one are applied, each
        through its own gate, the other loops still checked; if either fails, nothing changes. A match
        confirming a wide window's is not used: the next clouds there alias alike (a street of identical
        blocks), so their agreement says little. Else this one is kept for a later match."""
        cfg = self.cfg
        self._conflicts = [q for q in self._conflicts if path - q.path <= cfg.confirm_within * cfg.cloud_path]
        if wide:
            return False
        suspects = {self._applied[b][4] for b in broken}
        for q, zq, Rq in self._agreeing(self._conflicts, i, j, z, R, ekf, path):
            common = q.suspects & suspects
            if not common:
                continue
            kept = [a for a in self._applied if a[4] not in common]
            trial = ekf.without(common)
            g1 = trial.update_relative(q.i, j, zq, Rq, cfg.gate_probability, keep=_loop_arrays(kept))
            if not g1.accepted:
                continue
            kept.append((q.i, j, zq, Rq, g1.entry))
            g2 = trial.update_relative(i, j, z, R, cfg.gate_probability, keep=_loop_arrays(kept))
            if not g2.accepted:
                continue
            kept.append((i, j, z, R, g2.entry))
            gone = [a for a in self._applied if a[4] in common]
            ekf.adopt(trial)
            self._applied = kept
            self._conflicts.remove(q)
            self._retracted += [(a[0], a[1], a[2]) for a in gone]
            for a in gone:  # their attempts say so
                for n, t in enumerate(self.attempts):
                    if t.accepted and t.i == a[0] and t.j == a[1] and np.array_equal(t.z, a[2]):
                        self.attempts[n] = dataclasses.replace(t, accepted=False, reason="retracted")
            self._joined.append((q.i, j, zq, Rq))
            self.attempts.append(LoopAttempt(scan, q.i, j, zq, Rq, q.score, q.saliency, g1.mahalanobis2, True,
                                             "joint"))
            log.info("loops %s taken out at scan %d: %d -> %d and %d -> %d agree against them",
                     [(a[0], a[1]) for a in gone], scan, q.i, j, i, j)
            return True
        self._conflicts.append(_Conflict(i, j, z, R, path, score, saliency, suspects=frozenset(suspects)))
        return False

    def _agreeing(self, refused: list, i: int, j: int, z, R, ekf: SubmapEKF, path: float):
        """The earlier matches ``q`` (``_gated``, ``_conflicts`` or pending ones) from an independent query cloud (at
        least ``cloud_path`` of path before) that put the robot where ``z`` (``T_i_j``, covariance ``R``)
        does: ``(q, zq, Rq)`` with ``q`` carried along the chain to submap ``j``, with its uncertainty."""
        for q in list(refused):  # the caller may take q out of the list
            if path - q.path < self.cfg.cloud_path:
                continue
            zq, Rq = (q.z, q.R) if q.j == j else _composed(q.z, q.R, *ekf.predict_relative(q.j, j))
            zi, Ri = (zq, Rq) if q.i == i else _composed(*ekf.predict_relative(i, q.i), zq, Rq)
            if _agree(z, R, zi, Ri, self.cfg.gate_probability):
                yield q, zq, Rq

    def _joint(self, scan, i, j, z, R, ekf: SubmapEKF, path: float, score: float, saliency: float,
               m2: float) -> bool:
        """A match the gate refused, and an earlier refused one from an independent query cloud (at least
        ``cloud_path`` of path before, at most ``confirm_within`` cloud lengths) that puts the robot at the
        same place, say together that the filter's prediction is wrong, not the matches (a wrong match
        rarely repeats from another cloud): the earlier one is applied without its gate (the loops accepted
        before still checked), and then this one. Else this one is kept for a later match. Only matches
        within ``joint_sigma_ratio`` times the gate's Mahalanobis distance (``m2``: this one's squared):
        sim city seed 9 applied an alias 95 m off this way (its squared distances 84 and 65, against the
        gate's 16.3) and then 202 false loops; fr079 and lidar-only fr-clinic join right ones at 25-28."""
        cfg = self.cfg
        self._gated = [q for q in self._gated if path - q.path <= cfg.confirm_within * cfg.cloud_path]
        if m2 > cfg.joint_sigma_ratio ** 2 * chi2_bound(cfg.gate_probability):
            return False  # neither joined nor kept: the earlier ones kept are within the bound too
        for q, zq, Rq in self._agreeing(self._gated, i, j, z, R, ekf, path):
            g = ekf.update_relative(q.i, j, zq, Rq, cfg.gate_probability, keep=self._applied_arrays(), gated=False)
            if g.broken:
                continue
            self._gated.remove(q)
            self._applied.append((q.i, j, zq, Rq, g.entry))
            self._joined.append((q.i, j, zq, Rq))
            self.attempts.append(LoopAttempt(scan, q.i, j, zq, Rq, q.score, q.saliency, g.mahalanobis2, True,
                                             "joint"))
            log.info("loop %d -> %d accepted at scan %d with %d -> %d: the two agree, the filter did not",
                     q.i, j, scan, i, j)
            return True
        self._gated.append(_Gated(i, j, z, R, path, score, saliency))
        return False


    # --- checkpoints (hslam.runner.checkpoint); the matchers are a cache, rebuilt from the store on demand ---
    def to_state(self) -> dict:
        a = self.attempts
        return {"last_try": self._last_try,
                "last_accepted": _pair_table(self._last_accepted), "last_tried": _pair_table(self._last_tried),
                "pending": {"i": np.array(list(self._pending), dtype=np.int64),
                            "z": np.array([p.z for p in self._pending.values()], dtype=np.float64).reshape(-1, 3),
                            "R": np.array([p.R for p in self._pending.values()], dtype=np.float64).reshape(-1, 3, 3),
                            "j": np.array([p.j for p in self._pending.values()], dtype=np.int64),
                            "path": np.array([p.path for p in self._pending.values()], dtype=np.float64),
                            "left": np.array([p.left for p in self._pending.values()], dtype=np.int64)},
                "gated": _refused_state(self._gated),
                "applied": {**dict(zip("ijzR", self._applied_arrays())),
                            "entry": np.array([a[4] for a in self._applied], dtype=np.int64)},
                "conflicts": {**_refused_state(self._conflicts),
                              "count": np.array([len(q.suspects) for q in self._conflicts], dtype=np.int64),
                              "suspects": np.array([e for q in self._conflicts for e in sorted(q.suspects)],
                                                   dtype=np.int64)},
                "drift": {"i": np.array(list(self._drift), dtype=np.int64),
                          "R": np.array(list(self._drift.values()), dtype=np.float64).reshape(-1, 3, 3)},
                "attempts": {"scan": np.array([t.scan for t in a], dtype=np.int64),
                             "i": np.array([t.i for t in a], dtype=np.int64),
                             "j": np.array([t.j for t in a], dtype=np.int64),
                             "z": np.array([t.z for t in a], dtype=np.float64).reshape(-1, 3),
                             "covariance": np.array([t.covariance for t in a], dtype=np.float64).reshape(-1, 3, 3),
                             "score": np.array([t.score for t in a], dtype=np.float64),
                             "saliency": np.array([t.saliency for t in a], dtype=np.float64),
                             "mahalanobis2": np.array([t.mahalanobis2 for t in a], dtype=np.float64),
                             "accepted": np.array([t.accepted for t in a], dtype=bool),
                             "window": np.array([t.window for t in a], dtype=np.float64).reshape(-1, 3),
                             "reason": [t.reason for t in a]}}

    def restore(self, f, n_submaps: int) -> None:
        """Take back :meth:`to_state`'s tree; ``n_submaps``: how many submaps the EKF holds."""
        self._last_try = f.array("last_try", np.float64, (2,))
        self._last_accepted = _read_pairs(f.section("last_accepted"), n_submaps)
        self._last_tried = _read_pairs(f.section("last_tried"), n_submaps)
        p = f.section("pending")
        i = _indices(p, "i", None, n_submaps)
        z, R = p.array("z", np.float64, (len(i), 3)), p.array("R", np.float64, (len(i), 3, 3))
        j, path = _indices(p, "j", len(i), n_submaps), p.array("path", np.float64, (len(i),))
        left = p.array("left", np.int64, (len(i),))
        p.check((left >= 1).all(), "left", "a pending match wanting fewer than 1 confirmation")
        self._pending = {int(i[k]): _Pending(int(i[k]), z[k], R[k], int(j[k]), float(path[k]), int(left[k]))
                         for k in range(len(i))}
        self._gated = _read_refused(f.section("gated"), n_submaps)
        self._joined = []
        p = f.section("applied")
        i = _indices(p, "i", None, n_submaps)
        j, z, R = _indices(p, "j", len(i), n_submaps), p.array("z", np.float64, (len(i), 3)), p.array("R", np.float64, (len(i), 3, 3))
        entry = p.array("entry", np.int64, (len(i),))
        self._applied = [(int(i[k]), int(j[k]), z[k], R[k], int(entry[k])) for k in range(len(i))]
        p = f.section("conflicts")
        refused = _read_refused(p, n_submaps)
        count = p.array("count", np.int64, (len(refused),))
        p.check((count >= 1).all(), "count", "a conflict with no loop it breaks")
        suspects = p.array("suspects", np.int64, (int(count.sum()),))
        ends = np.cumsum(count)
        self._conflicts = [_Conflict(**vars(q), suspects=frozenset(int(e) for e in suspects[ends[k] - count[k]:ends[k]]))
                           for k, q in enumerate(refused)]
        self._retracted = []  # the pipeline takes them after every step, before it checkpoints
        p = f.section("drift")
        i = _indices(p, "i", None, n_submaps)
        R = p.array("R", np.float64, (len(i), 3, 3))
        self._drift = {int(i[k]): R[k] for k in range(len(i))}
        p = f.section("attempts")
        scan = p.array("scan", np.int64, (None,))
        n = len(scan)
        i, j = _indices(p, "i", n, n_submaps), _indices(p, "j", n, n_submaps)
        z, cov = p.array("z", np.float64, (n, 3)), p.array("covariance", np.float64, (n, 3, 3))
        score, saliency = p.array("score", np.float64, (n,)), p.array("saliency", np.float64, (n,))
        m2 = p.array("mahalanobis2", np.float64, (n,), finite=False)  # NaN: the gate was not reached
        ok, window = p.array("accepted", bool, (n,)), p.array("window", np.float64, (n, 3))
        reason = p.texts("reason", n)
        self.attempts = [LoopAttempt(int(scan[k]), int(i[k]), int(j[k]), z[k], cov[k], float(score[k]),
                                     float(saliency[k]), float(m2[k]), bool(ok[k]), reason[k], tuple(map(float, window[k])))
                         for k in range(n)]
        self._matchers.clear()


def _loop_arrays(loops: list) -> tuple:
    """Loops ``(i, j, z, R, ...)`` as arrays ``(i, j, z, R)`` (a filter's ``keep``)."""
    if not loops:
        return np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3))
    i, j, z, R = zip(*(a[:4] for a in loops))
    return np.array(i), np.array(j), np.array(z), np.array(R)


class _GrowingArrays:
    """:func:`_loop_arrays` of a list that only grows at its end or is replaced by another: each call
    converts only the loops appended since the last one (into arrays with room to grow) instead of every
    loop. Rebuilt at every loop update, the arrays cost O(loops^2) over a run: 50 of 900 s on a simulated
    city of 110,000 scans and 5,500 loops."""

    def __init__(self):
        self._of: list | None = None  # the list converted so far ...
        self._n = 0                   # ... and how many of its loops
        self._bufs = _loop_arrays([])

    def __call__(self, loops: list) -> tuple:
        if loops is not self._of or self._n > len(loops):
            self._of, self._n, self._bufs = loops, 0, _loop_arrays([])
        n = len(loops)
        if n > self._n:
            if n > len(self._bufs[0]):
                room = max(n, 2 * len(self._bufs[0]), 16)
                grown = tuple(np.empty((room, *b.shape[1:]), b.dtype) for b in self._bufs)
                for g, b in zip(grown, self._bufs):
                    g[:self._n] = b[:self._n]
                self._bufs = grown
            for b, a in zip(self._bufs, _loop_arrays(loops[self._n:])):
                b[self._n:n] = a
            self._n = n
        return tuple(b[:n] for b in self._bufs)


def _refused_state(refused: list) -> dict:
    """Checkpoint arrays of refused matches (:class:`_Gated`, or the fields :class:`_Conflict` shares with it)."""
    return {"i": np.array([q.i for q in refused], dtype=np.int64),
            "j": np.array([q.j for q in refused], dtype=np.int64),
            "z": np.array([q.z for q in refused], dtype=np.float64).reshape(-1, 3),
            "R": np.array([q.R for q in refused], dtype=np.float64).reshape(-1, 3, 3),
            "path": np.array([q.path for q in refused], dtype=np.float64),
            "score": np.array([q.score for q in refused], dtype=np.float64),
            "saliency": np.array([q.saliency for q in refused], dtype=np.float64)}


def _read_refused(p, n_submaps: int) -> list:
    """:func:`_refused_state` read back, checked, as :class:`_Gated`."""
    i = _indices(p, "i", None, n_submaps)
    j, z, R = _indices(p, "j", len(i), n_submaps), p.array("z", np.float64, (len(i), 3)), p.array("R", np.float64, (len(i), 3, 3))
    path, score = p.array("path", np.float64, (len(i),)), p.array("score", np.float64, (len(i),))
    saliency = p.array("saliency", np.float64, (len(i),))
    return [_Gated(int(i[k]), int(j[k]), z[k], R[k], float(path[k]), float(score[k]), float(saliency[k]))
            for k in range(len(i))]


def _pair_table(table: dict) -> dict:
    return {"pairs": np.array(list(table), dtype=np.int64).reshape(-1, 2),
            "path": np.array(list(table.values()), dtype=np.float64)}


def _indices(f, key, n, n_submaps: int) -> np.ndarray:
    a = f.array(key, np.int64, (n,))
    f.check(((a >= 0) & (a < n_submaps)).all(), key, f"a submap index outside 0..{n_submaps - 1}")
    return a


def _read_pairs(f, n_submaps: int) -> dict:
    pairs = f.array("pairs", np.int64, (None, 2))
    f.check(((pairs >= 0) & (pairs < n_submaps)).all(), "pairs", f"a submap index outside 0..{n_submaps - 1}")
    path = f.array("path", np.float64, (len(pairs),))
    return {(int(a), int(b)): float(p) for (a, b), p in zip(pairs, path)}


@dataclass(frozen=True, eq=False)
class _Pending:
    """A wide-window match waiting for an independent confirmation (``LoopCloser._pending[i]``)."""

    i: int          # the old submap
    z: np.ndarray   # T_i_j
    R: np.ndarray
    j: int          # the active submap when it was found
    path: float     # local.travelled path when it was found or last confirmed (m)
    left: int       # confirmations still wanted


@dataclass(eq=False)
class _Gated:
    """A match the gate refused, kept a while in case an independent one agrees with it."""

    i: int
    j: int          # the active submap when it was found
    z: np.ndarray   # T_i_j
    R: np.ndarray
    path: float     # local.travelled path when it was found (m)
    score: float
    saliency: float


@dataclass(eq=False)
class _Conflict(_Gated):
    """A match refused because it would break loops applied before (see ``LoopCloser._retract``)."""

    suspects: frozenset = frozenset()  # journal entries of the loops it breaks


def _composed(a, Sa, b, Sb) -> tuple[np.ndarray, np.ndarray]:
    """``a (+) b`` and its first-order covariance, ``a`` and ``b`` independent with covariances ``Sa``, ``Sb``."""
    J1, J2 = se2.compose_jacobians(a, b)
    return se2.compose(a, b), J1 @ Sa @ J1.T + J2 @ Sb @ J2.T


def _agree(z1, R1, z2, R2, probability: float) -> bool:
    """Whether two measurements of one relative pose agree (chi-square, 3 dof)."""
    d = np.asarray(z1, float) - np.asarray(z2, float)
    d[2] = se2.wrap(d[2])
    return float(d @ np.linalg.solve(R1 + R2, d)) <= chi2_bound(probability)
