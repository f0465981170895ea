"""Local SLAM: localise each scan in the active submap by correlative scan
matching, insert it, and start a new submap when the policy says so.

Per scan: motion prior (``hslam.odometry``) -> search window from the prior's
covariance -> correlative match against the submap's likelihood grid ->
insert the scan at the matched pose (``hslam.mapping.inserter``).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from . import se2
from .mapping.dynamic import DynamicConfig
from .mapping.grid import GridConfig
from .mapping.inserter import insert_scan
from .mapping.submaps import Submap, SubmapConfig
from .matching.branch_bound import BranchBoundMatcher
from .matching.correlative import match
from .matching.likelihood import LikelihoodCache, LikelihoodGrid
from .matching.search import MatcherConfig, step_moving_farthest, window_from_covariance
from .odometry import OdometrySource, velocity_covariance
from .options import opt
from .preprocess import PreprocessConfig, ScanPoints, fill_gaps, scan_points, subsample
from .types import Scan

log = logging.getLogger(__name__)


def _local_match(lik, points, prior, cfg: MatcherConfig, window=None, share: bool = False):
    """The real-time match (:func:`hslam.matching.correlative.match`) without the score surface's covariance:
    local SLAM uses a match's pose and score, and (``share``) how much of it the motion prior decided."""
    return match(lik, points, prior, cfg, window=window, covariance=False, share=share)


@dataclass(frozen=True)
class LocalConfig:
    window_sigmas: float = opt(3.0, "search window half-width in standard deviations of the motion prior")
    min_window_xy: float = opt(0.10, "smallest search half-width in x and y (m)")
    max_window_xy: float = opt(0.50, "largest search half-width in x and y (m)")
    min_window_deg: float = opt(3.0, "smallest angular search half-width (deg)")
    max_window_deg: float = opt(15.0, "largest angular search half-width (deg)")
    match_range: float = opt(20.0, "only the part of the submap within this distance of the robot is matched against, "
                                   "and only the returns within it go into the loop closer's query cloud and "
                                   "(lidar-only) are scored by the real-time matches (m)")
    refresh_distance: float = opt(0.1, "rebuild the likelihood grid after the scans inserted since cover this path (m) ...")
    refresh_angle_deg: float = opt(10.0, "... or this much turning (deg)")
    min_points: int = opt(20, "scans with fewer hit points are not matched (the prior is kept)")
    min_score: float = opt(0.05, "matches scoring below this are rejected and the prior kept (a low mean likelihood "
                                   "mostly means little overlap, e.g. sparse outdoor scans a metre apart: the motion "
                                   "prior keeps such a match near the odometry)")
    velocity_candidate: Literal["auto", "never", "on_failure", "always"] = opt(
        "auto", "also match around the last corrected motion (constant velocity) and keep the better score: "
        "on_failure = only when the odometry prior's match is rejected, always = every scan (twice the matching); "
        "auto = the odometry source's own choice (always for kiss_icp: it loses track on 2D scans; never for wheel)")
    lidar_heading_window_deg: float = opt(
        30.0, "lidar-only motion sources (constant_velocity, kiss_icp): branch and bound, without the motion prior, "
        "over this heading half-width (deg) around each motion hypothesis (the source's, the last corrected motion, "
        "standing still); the best heading seeds the real-time match (a robot turning in place turns tens of "
        "degrees between scans, and a constant-velocity guess is wrong at each start and stop of a turn); 0 = off")
    lidar_hypothesis_margin: float = opt(
        0.05, "... the match at another hypothesis's position (standing still, back at the scan before) replaces the "
        "one at the source's prior only when its score (mean likelihood) is higher by this much: in a featureless "
        "corridor the best pose is anywhere along it and the prior's speed is the only evidence")
    lidar_ambiguity: bool = opt(
        True, "... and when the match at another hypothesis scores within that margin of the one kept, the scan "
        "cannot tell the two positions apart: their spread (weighted by the other's chance, from the scores) is "
        "added to the covariance of the next submap's pose, so loops can move the chain where local SLAM had to "
        "guess (fr-clinic's corridors, where something walking ahead holds the scans still: all relations "
        "0.397 -> 0.147 m)")
    lidar_search_range: float = opt(
        10.0, "... the wide search uses the scan's points within this range (m; all when fewer than min_points are): "
        "it only has to find the right basin, and its heading step and the grid it pools grow with the range; "
        "0 = every point")
    lidar_heading_step: float = opt(
        0.1, "... its heading step moves the farthest point used by this much (m; the real-time match then refines "
        "at the matcher's own step)")
    lidar_back_path: float = opt(
        0.5, "... the hypotheses include being back where each scan of the last this many metres of path was "
        "(Intel delivers bursts of scans late, stamped up to 0.4 m after where they were taken) ...")
    lidar_back_turn_deg: float = opt(45.0, "... and of the last this much turning (deg)")
    lidar_reach: float = opt(
        1.5, "lidar-only: the wide search also covers every position within this distance (m) of the last pose "
        "(at most lidar_max_speed times the time since the last scan), and a best pose outside every hypothesis's "
        "window is matched again where it is and wins by the hypothesis margin: Radish's scans are a metre apart and "
        "their step jumps between 0 and 1 m, beyond every guess's window; 0 = off ...")
    lidar_max_speed: float = opt(1.5, "... the robot's top speed (m/s) ...")
    lidar_reach_saliency: float = opt(
        0.05, "... and only a pose that stands this much (mean likelihood) above the wide search's best distinct other "
        "peak (matcher.saliency_*): along a corridor the poses a metre apart score alike, and a jump there is a guess "
        "(fr-clinic: the search's wins had a median saliency of 0.04, Radish's 0.2)")
    lidar_fill_gap: float = opt(
        1.0, "lidar-only: the map is also given points along the segment between the returns of two adjacent beams "
        "less than this far apart (m; 0 = off): a wall seen at a grazing angle is otherwise a dotted line whose dots "
        "a scan taken anywhere along the wall lands on again, so matches hold the robot still in a corridor (sim "
        "office and corridor, starting at speed, stood still along their whole first corridor); the matches and "
        "the loop closer's query cloud still score the returns alone ...")
    lidar_fill_turn_deg: float = opt(
        10.0, "... and whose segment turns by at most this much (deg) from the one before or after: a surface's "
        "returns line up, the two sides of a depth edge do not ...")
    lidar_fill_incidence_deg: float = opt(
        70.0, "... and that the beams see at least this far from its normal (deg): only a grazing surface is sampled "
        "more sparsely than the beams are spaced, and its dots are what a scan taken further along lands on")
    edge_fraction: float = opt(0.8, "a wheel-odometry match this close to its search window's heading edge (fraction "
                                    "of the half-width) ...")
    edge_searches: int = opt(
        2, "... is searched again around itself, up to this many times, kept while it scores higher, if the window "
        "is narrower than window_sigmas heading stds of the prior scaled by the odometry's measured disagreement with "
        "the matches: the odometry model is then too optimistic for this robot (MIT's heading is wrong by 2-3 deg "
        "per scan), while where the odometry has agreed with the matches (fr-clinic: 0.2 deg) a match at the edge "
        "is a wrong one; 0 = off")
    edge_min_disagreement: float = opt(
        1.5, "... and only where that disagreement is at least this many prior stds: the odometry is clearly worse "
        "than modelled (fr079's fits the model, at 1.0; MIT's is at 1.2-2.5)")
    disagreement_path: float = opt(
        10.0, "... that disagreement: the heading corrections of the matches to the odometry, in prior stds, over the "
        "last this many metres of path (m)")
    reach_margin: float = opt(
        0.5, "a short-range laser (its reach, the longest return so far, under preprocess.free_cap): the real-time "
        "match leaves out the returns within this of the reach; the map has not yet seen as far ahead as they lie, "
        "so they pull the match back (a 3.5 m laser's matched path came out 12 % short); 0 = match every return (m)")
    skip_first_scans: int = opt(1, "scans inserted at the prior before matching starts in a new log")
    still_trans: float = opt(0.002, "odometry steps shorter than this (m) and ...")
    still_rot_deg: float = opt(0.05, "... turning less than this (deg) mean the robot stood still: keep the pose, insert nothing")


@dataclass(frozen=True)
class ScanRecord:
    """What local SLAM decided for one scan."""

    index: int
    stamp: float
    submap: int
    T_submap_laser: np.ndarray
    score: float
    matched: bool


@dataclass(frozen=True)
class SubmapStart:
    """A new submap began at ``T_parent_new`` in the previous submap's frame."""

    parent: int
    index: int
    T_parent_new: np.ndarray
    covariance: np.ndarray
    finished: Submap  # the parent, now finished


class RecentScans:
    """The scans of the last ``keep`` metres of path (at least one), oldest first: they seed a new
    submap and form the loop closer's query cloud. Bounded in metres, not scans, so a log with a
    scan per metre and one with ten per metre look back over the same stretch of the world; a
    robot turning in place adds scans without path, so a hard cap bounds memory."""

    CAP = 1000

    def __init__(self, keep: float):
        self.keep = keep
        self._items: collections.deque = collections.deque(maxlen=self.CAP)  # (T_submap_laser, pts, path at)

    def append(self, T_submap_laser, pts, path: float) -> None:
        """Add a scan taken after ``path`` metres of the log (``LocalSLAM.travelled``)."""
        self._items.append((T_submap_laser, pts, path))
        while len(self._items) > 1 and path - self._items[1][2] >= self.keep:
            self._items.popleft()

    def within(self, path: float) -> list:
        """``(T_submap_laser, pts)`` of the scans less than ``path`` metres behind the newest (for ``path > 0`` the
        newest is always in)."""
        if not self._items:
            return []
        now = self._items[-1][2]
        return [(T, pts) for T, pts, at in self._items if now - at < path]

    def move_to(self, T_old_new) -> None:
        """Express the poses in a new submap frame ``T_old_new``."""
        self._items = collections.deque(((se2.between(T_old_new, T), pts, at) for T, pts, at in self._items),
                                        maxlen=self.CAP)

    def to_state(self) -> dict:
        """The scans as flat arrays (hit and miss points concatenated, with their counts)."""
        items = list(self._items)
        cat = lambda a: np.concatenate(a) if a else np.zeros((0, 2))  # noqa: E731
        return {"T": np.array([T for T, _, _ in items], dtype=np.float64).reshape(-1, 3),
                "path": np.array([at for _, _, at in items], dtype=np.float64),
                "n_hits": np.array([p.hits.shape[0] for _, p, _ in items], dtype=np.int64),
                "n_misses": np.array([p.misses.shape[0] for _, p, _ in items], dtype=np.int64),
                "hits": cat([p.hits for _, p, _ in items]), "misses": cat([p.misses for _, p, _ in items])}

    def restore(self, f) -> None:
        T, path = f.array("T", np.float64, (None, 3)), f.array("path", np.float64, (None,))
        n_hits, n_misses = f.array("n_hits", np.int64, (len(T),)), f.array("n_misses", np.int64, (len(T),))
        hits, misses = f.array("hits", np.float64, (None, 2)), f.array("misses", np.float64, (None, 2))
        f.check(len(path) == len(T) <= self.CAP, "path", f"not one entry per scan (at most {self.CAP})")
        f.check((n_hits >= 0).all() and n_hits.sum() == len(hits), "n_hits", "does not count the hits")
        f.check((n_misses >= 0).all() and n_misses.sum() == len(misses), "n_misses", "does not count the misses")
        hs, ms = np.split(hits, np.cumsum(n_hits)[:-1]), np.split(misses, np.cumsum(n_misses)[:-1])
        self._items = collections.deque(((T[k], ScanPoints(hs[k], ms[k]), float(path[k])) for k in range(len(T))),
                                        maxlen=self.CAP)


def ambiguity(kept, tried, margin: float) -> np.ndarray | None:
    """The position variance ``(v, v, 0)`` of a scan whose match could have been another: over the other
    matches ``tried``, the largest ``p d^2``, ``d`` the distance from the ``kept`` match and ``p`` the chance
    that the other is the right one, 1/2 at the kept one's score and falling linearly to 0 at ``margin``
    below it (rising to 1 at ``margin`` above: the margin a hypothesis needs to replace the prior's); None
    when no other is that close. The heading is left out: its spread (the wide search's best heading against
    the prior's) widened the loop searches' heading windows to tens of degrees and doubled fr-clinic's time
    for 0.133 against 0.147 m."""
    v = 0.0
    for t in tried:
        if t is kept:
            continue
        p = min(max(0.5 + 0.5 * (t.score - kept.score) / margin, 0.0), 1.0)
        if p <= 0.0:
            continue
        d = se2.between(kept.pose, t.pose)
        v = max(v, p * float(d[0] ** 2 + d[1] ** 2))
    return np.array([v, v, 0.0]) if v > 0.0 else None


class Disagreement:
    """How far the matches turned the odometry's prior over the last ``keep`` metres of path, in units of
    the prior's heading std: the robust std (1.4826 x median absolute value) of the heading corrections,
    each divided by the prior's heading std. About 1 where the odometry model fits the robot, above where
    its odometry is worse than modelled, below where it is better. A hard cap bounds memory while the
    robot turns in place."""

    CAP = 2000
    MIN_SAMPLES = 10  # fewer corrections say nothing yet

    def __init__(self, keep: float):
        self.keep = keep
        self._items: collections.deque = collections.deque(maxlen=self.CAP)  # (path at, |theta| / std)

    def add(self, path: float, correction, cov) -> None:
        """A match turned the prior, of covariance ``cov``, by ``correction[2]`` (wrapped, as ``se2.between``
        gives it), after ``path`` metres."""
        self._items.append((path, abs(float(correction[2])) / math.sqrt(float(cov[2][2]))))
        while self._items and path - self._items[0][0] > self.keep:
            self._items.popleft()

    def scale(self) -> float | None:
        """The robust std of the heading corrections in prior stds, or None with fewer than ``MIN_SAMPLES``."""
        if len(self._items) < self.MIN_SAMPLES:
            return None
        return 1.4826 * float(np.median(np.array(self._items)[:, 1]))

    def to_state(self) -> dict:
        return {"items": np.array(self._items, dtype=np.float64).reshape(-1, 2)}

    def restore(self, f) -> None:
        items = f.array("items", np.float64, (None, 2))
        f.check(len(items) <= self.CAP and (items[:, 1] >= 0).all(), "items",
                f"more than {self.CAP} corrections or a negative size")
        self._items = collections.deque(map(tuple, items), maxlen=self.CAP)


_NO_CELLS = (0, 0, 0, 0)  # an empty box of cells


def _holds(box, need) -> bool:
    """Whether a kept crop ``box`` serves a search asking for ``need`` (``(lo, hi)`` boxes; None = the whole grid)."""
    if box is None or need is None:
        return box is None and need is None
    return bool(np.all(need[0] >= box[0]) and np.all(need[1] <= box[1]))


class LocalSLAM:
    """The front end: one active submap, the scan matcher, the motion prior."""

    def __init__(self, cfg: LocalConfig, submap_cfg: SubmapConfig, grid_cfg: GridConfig,
                 matcher_cfg: MatcherConfig, prep_cfg: PreprocessConfig, odometry: OdometrySource, dynamic: DynamicConfig | None = None,
                 loop_cloud_path: float = 0.0):
        self.cfg, self.submap_cfg, self.grid_cfg = cfg, submap_cfg, grid_cfg
        self.dynamic = dynamic if dynamic is not None and dynamic.enabled else None  # moving-object layer
        self.matcher_cfg, self.prep_cfg, self.odometry = matcher_cfg, prep_cfg, odometry
        self.submap = Submap(0, submap_cfg, grid_cfg)
        self.pose = np.zeros(3)              # T_submap_laser of the last scan
        self._motion: np.ndarray | None = None  # the last accepted step; None after a rejected match
        # wide heading search: the steps from this pose back to the recent scans' (newest first), their path and turning
        self._back = np.zeros((0, 3))
        self._back_travel = np.zeros((0, 2))
        self._wide = None  # (likelihood grid, crop box, BranchBoundMatcher) of the wide search
        self._recent = RecentScans(max(submap_cfg.seed_path, loop_cloud_path))
        self._disagreement = Disagreement(cfg.disagreement_path)
        self._stamp: float | None = None  # the last scan's stamp (lidar-only: how far the robot can have gone)
        self._lik: LikelihoodGrid | None = None
        self._lik_cache = LikelihoodCache(grid_cfg.resolution, matcher_cfg.smoothing_sigma)  # derived, not state
        self._lik_changed = _NO_CELLS  # the box of the cells inserted into since the last rebuild
        self._since_refresh = np.zeros(2)  # path (m) and turning (rad) inserted since the last rebuild
        self._lik_center = np.zeros(2)
        self.n_scans = 0
        self.travelled = np.zeros(2)  # path (m) and turning (rad) since the log began
        self.laser_reach = 0.0  # the laser's reach: the longest return so far (m)
        self.n_unmatched = 0
        self.n_observing = 0  # scans with at least one usable reading (a hit or a no-return)
        self.n_still = 0
        self.n_velocity = 0  # scans whose accepted match came from the constant-velocity candidate
        self.n_edge = 0  # searches again around a match at its window's edge that were kept
        self.n_reach = 0  # lidar-only: matches won outside every hypothesis's window (the lidar_reach search)
        self._velocity_mode = self._resolve_velocity_mode()
        self._wide_heading = odometry.lidar_only and cfg.lidar_heading_window_deg > 0
        self.n_ambiguous = 0  # lidar-only: scans whose match was one of several poses within the hypothesis margin
        # wheel odometry: how far the matched steps went along the odometry's, and how far it said (m)
        self.odometry_along, self.odometry_told = 0.0, 0.0
        self._ambiguity: np.ndarray | None = None  # this scan's spread of those poses (set by the wide search)
        # wheel odometry: how much of each step the odometry decided, for the link to the next submap
        # (SubmapConfig.drift_odometry_scale)
        self._track_prior_motion = (not odometry.lidar_only and matcher_cfg.motion_prior
                                    and submap_cfg.drift_odometry_scale > 0.0)

    def _resolve_velocity_mode(self) -> str:
        if self.odometry.repeats_last_motion:
            return "never"  # its prior already is the candidate
        mode = self.cfg.velocity_candidate
        return self.odometry.velocity_candidate if mode == "auto" else mode

    # --- the likelihood grid the matcher scores against -----------------
    def _likelihood(self) -> LikelihoodGrid:
        far = np.hypot(*(self.pose[:2] - self._lik_center)) > self.cfg.match_range / 4
        stale = (self._since_refresh[0] >= self.cfg.refresh_distance
                 or self._since_refresh[1] >= np.radians(self.cfg.refresh_angle_deg))
        if self._lik is None or stale or far:
            g = self.submap.grid
            r = self.cfg.match_range
            (ix0, iy0), (ix1, iy1) = g.world_to_cell(self.pose[:2] - r)[0], g.world_to_cell(self.pose[:2] + r)[0]
            ny, nx = g.shape
            ix0, iy0 = max(ix0, 0), max(iy0, 0)
            ix1, iy1 = min(ix1 + 1, nx), min(iy1 + 1, ny)
            origin = g.origin + np.array([ix0, iy0]) * g.resolution
            # the plain log-odds, moving cells too (hslam.mapping.dynamic says why)
            # = LikelihoodGrid.from_log_odds(g.logodds[iy0:iy1, ix0:ix1], origin, ...), splatting only what changed
            self._lik = self._lik_cache.window(g.logodds, ix0, iy0, ix1, iy1, origin, self._lik_changed)
            self._lik_changed = _NO_CELLS
            self._since_refresh[:] = 0.0
            self._lik_center = self.pose[:2].copy()
        return self._lik

    def _window(self, cov: np.ndarray) -> tuple[float, float, float]:
        """Search half-widths ``(x m, y m, theta rad)``: a few prior sigmas, clipped."""
        c = self.cfg
        return window_from_covariance(cov, c.window_sigmas, c.min_window_xy, c.max_window_xy,
                                      c.min_window_deg, c.max_window_deg)

    def _insert(self, T_submap_laser, pts, step=None) -> None:
        hits = pts.hits
        if self._wide_heading and self.cfg.lidar_fill_gap > 0:  # lidar-only: the map's walls without gaps
            hits = fill_gaps(hits, self.cfg.lidar_fill_gap, self.grid_cfg.resolution,
                             math.radians(self.cfg.lidar_fill_turn_deg), math.radians(self.cfg.lidar_fill_incidence_deg))
        x0, y0, x1, y1 = insert_scan(self.submap.grid, T_submap_laser, hits, pts.misses, self.dynamic)
        if x1 > x0 and y1 > y0:
            c = self._lik_changed
            self._lik_changed = (x0, y0, x1, y1) if c is _NO_CELLS else (min(c[0], x0), min(c[1], y0),
                                                                           max(c[2], x1), max(c[3], y1))
        if step is not None:
            self._since_refresh += (np.hypot(step[0], step[1]), abs(step[2]))

    # --- one scan ---------------------------------------------------------
    def process(self, scan: Scan) -> tuple[ScanRecord, SubmapStart | None]:
        delta, cov = self.odometry.step(scan, self._motion)
        if self.n_scans and self.odometry.measures_standstill and self._still(delta):
            return self._keep(scan)
        prior = se2.compose(self.pose, delta)
        pts = scan_points(scan, self.prep_cfg, self.laser_reach)
        self.laser_reach = pts.reach
        self.n_observing += bool(pts.hits.shape[0] or pts.misses.shape[0])
        mpts = self._within_reach(subsample(pts.hits, self.prep_cfg.matcher_subsample))
        pose, score, matched, share = prior, 0.0, False, None
        if self.n_scans >= self.cfg.skip_first_scans and mpts.shape[0] >= self.cfg.min_points:
            if self._wide_heading:
                dt = None if self._stamp is None else max(scan.stamp - self._stamp, 0.0)
                res = self._match_wide_heading(mpts, delta, cov, dt)
            else:
                window = self._window(cov)
                res = _local_match(self._likelihood(), mpts, prior, self.matcher_cfg, window=window,
                                   share=self._track_prior_motion)
                # the share is the odometry prior's match's: an edge search or the velocity candidate below may
                # replace the match, not what the place lets the scan fix
                share = res.prior_share
                res = self._follow_edge(mpts, prior, cov, res, window)
            mode = self._velocity_mode
            if (not self._wide_heading and self._motion is not None
                    and (mode == "always" or (mode == "on_failure" and res.score < self.cfg.min_score))):
                cv_prior = se2.compose(self.pose, self._motion)
                cv_cov = velocity_covariance(self._motion, self.odometry.cfg)
                cv = _local_match(self._likelihood(), mpts, cv_prior, self.matcher_cfg, window=self._window(cv_cov))
                if cv.score > res.score:
                    res = cv
                    self.n_velocity += res.score >= self.cfg.min_score
            if res.score >= self.cfg.min_score:
                pose, score, matched = res.pose, float(res.score), True
        if not matched:
            self.n_unmatched += 1
        elif not self._wide_heading:
            self._disagreement.add(float(self.travelled[0]), se2.between(prior, pose), cov)
        step = se2.between(self.pose, pose)
        if matched and not self.odometry.lidar_only:
            self._measure_scale(step, delta)
        # after a rejected match the step is the odometry's guess, not a motion to extrapolate
        # lidar-only, the guess is the last motion: keep it (the robot does not stop when a match fails)
        self._motion = step if matched or self._wide_heading else None
        if self._wide_heading:
            self._remember_back(step)
        self.submap.record(scan.index, step)
        if self._track_prior_motion:  # a failed match keeps the prior: all of that step is the odometry's
            moved = pose[:2] - self.pose[:2]
            if not matched:
                self.submap.add_prior_motion(moved)
            elif share is not None:
                self.submap.add_prior_motion(share @ moved)
        if matched and self._ambiguity is not None:
            self.submap.add_ambiguity(self._ambiguity)
            self.n_ambiguous += 1
        self._ambiguity = None
        self.pose = pose
        self._stamp = float(scan.stamp)
        self.travelled += (np.hypot(step[0], step[1]), abs(step[2]))
        self._insert(pose, pts, step)
        self._recent.append(pose, pts, float(self.travelled[0]))
        self.n_scans += 1
        record = ScanRecord(scan.index, scan.stamp, self.submap.index, pose.copy(), score, matched)
        start = self._start_submap() if self.submap.is_finished(pose) else None
        return record, start

    def _within_reach(self, mpts: np.ndarray) -> np.ndarray:
        """A short-range laser's (reach under ``preprocess.free_cap``): the matcher's points but those within
        ``reach_margin`` of its reach (all of them when fewer than ``min_points`` would be left). Each scan sees
        a step further ahead than the ones the map holds, and its returns near the reach fall beyond the walls
        the map has: those score more the further the match is pulled back. A 3.5 m laser has many returns
        there; a long-range laser has a few, whose removal only perturbs (measured over the suite: 26 rows
        worse, 12 better), so it keeps them, as it keeps its no-returns' free space to ``free_cap``."""
        margin = self.cfg.reach_margin
        if margin <= 0.0 or not mpts.shape[0] or self.laser_reach >= self.prep_cfg.miss_cap:
            return mpts
        near = np.hypot(mpts[:, 0], mpts[:, 1]) <= self.laser_reach - margin
        return mpts[near] if np.count_nonzero(near) >= self.cfg.min_points else mpts

    def _follow_edge(self, mpts: np.ndarray, prior, cov, res, window):
        """A match at its window's heading edge may have the true heading beyond it. Where the window is
        narrower than ``window_sigmas`` of the prior's heading std scaled by the measured disagreement of
        odometry and matches, search the same window again around the match, while the match is at the edge
        and scores higher. Headings only: a corridor leaves the position along it unconstrained, so a match at
        the window's end there is the corridor's, not the odometry's, error; walls fix the heading anywhere."""
        center, scale = np.asarray(prior, dtype=float), None
        for _ in range(self.cfg.edge_searches):
            if abs(se2.wrap(res.pose[2] - center[2])) < self.cfg.edge_fraction * window[2]:
                break
            scale = self._disagreement.scale() if scale is None else scale
            if (scale is None or scale < self.cfg.edge_min_disagreement
                    or window[2] >= self.cfg.window_sigmas * scale * math.sqrt(cov[2, 2])):
                break
            again = _local_match(self._likelihood(), mpts, res.pose, self.matcher_cfg, window=window)
            if again.score <= res.score:
                break
            center, res = res.pose, again
            self.n_edge += 1
        return res

    def _match_wide_heading(self, mpts: np.ndarray, delta: np.ndarray, cov: np.ndarray, dt: float | None = None):
        """Lidar-only: the prior says little about heading. Branch and bound (pure score) over
        ``lidar_heading_window_deg`` around every motion hypothesis, its translation window from that
        hypothesis's covariance: one search over the box around all their windows (they mostly overlap;
        the box is their union but for its corners). The best heading, at the source's prior's position, seeds
        the real-time match (its motion prior pulls the position towards the prior's: in a featureless corridor
        the best pose is anywhere along it and the robot keeps its speed). When the best pose lies outside the
        prior's translation window, a second real-time match at the position of the hypothesis holding it most
        centrally wins if it scores ``lidar_hypothesis_margin`` higher.

        The real-time matches (and so ``min_score`` and the margins) score only the returns within
        ``match_range``: the grid they read is the submap's square within it, so farther returns mostly fall
        off it, score 0 at every pose and only scale the mean down. In an open hall most returns are that far
        (fr-clinic: median ranges of 30-40 m in 904 scans), and with a fifth of them within reach a mean of 0.05
        is one of 0.25 over the ones the map can judge: a right heading lost to the prior's for less than the
        margin, and good matches were rejected as failures."""
        lik = self._likelihood()
        ranges = np.hypot(mpts[:, 0], mpts[:, 1])
        judged = ranges <= self.cfg.match_range
        if np.count_nonzero(judged) >= self.cfg.min_points:
            mpts, ranges = mpts[judged], ranges[judged]
        cfg = self.odometry.cfg
        still = self._window(velocity_covariance(np.zeros(3), cfg))[0]
        steps, wxy = [delta, np.zeros(3)], [self._window(cov)[0], still]
        velocity = -1  # index of the constant-velocity hypothesis, if any
        if self._motion is not None:
            velocity = len(steps)
            steps.append(self._motion)
            wxy.append(self._window(velocity_covariance(self._motion, cfg))[0])
        # back where a recent scan was: the last ones were out of order (Intel delivers late bursts) or mismatched
        steps = np.vstack([np.asarray(steps, dtype=float), self._back])
        wxy = np.concatenate([wxy, np.full(len(self._back), still)])
        wide = np.radians(self.cfg.lidar_heading_window_deg)
        centers = se2.compose(self.pose, steps)
        turn = steps[:, 2]  # headings relative to the pose's, no wrap
        lo = np.array([(centers[:, 0] - wxy).min(), (centers[:, 1] - wxy).min(), turn.min() - wide])
        hi = np.array([(centers[:, 0] + wxy).max(), (centers[:, 1] + wxy).max(), turn.max() + wide])
        reach = self._reach(dt)
        if reach > 0:  # anywhere the robot can have got to
            lo[:2], hi[:2] = np.minimum(lo[:2], self.pose[:2] - reach), np.maximum(hi[:2], self.pose[:2] + reach)
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        srange = self.cfg.lidar_search_range
        near = mpts[ranges <= srange] if srange > 0 else mpts
        if near.shape[0] < self.cfg.min_points:
            near, need = mpts, None
        else:  # the search reads only cells within reach of the box: pool those alone
            need = (lo[:2] - srange - lik.resolution, hi[:2] + srange + lik.resolution) if srange > 0 else None
        wide_center, wide_cfg = [mid[0], mid[1], self.pose[2] + mid[2]], self._wide_cfg(near)
        found = self._wide_matcher(lik, need).best(near, wide_center, half, wide_cfg)
        if found is None:
            return _local_match(lik, mpts, se2.compose(self.pose, delta), self.matcher_cfg, window=self._window(cov))
        narrow = np.radians(self.cfg.min_window_deg)
        heading = found[0][2]
        margin_first = self.cfg.lidar_hypothesis_margin
        if self.n_scans == self.n_unmatched + self.n_still:  # no match yet: no motion known, no guess to keep
            # nor a heading: every one within the box's reach (csail turns 45 deg before its first scan's successor)
            every = self._wide_matcher(lik, need).best(near, [mid[0], mid[1], self.pose[2]],
                                                       [half[0], half[1], math.pi], wide_cfg)
            if every is not None and every[1] > found[1] + margin_first:
                found = every
            return _local_match(lik, mpts, found[0], self.matcher_cfg, window=(wxy[0], wxy[0], narrow))
        res = _local_match(lik, mpts, centers[0], self.matcher_cfg, window=(wxy[0], wxy[0], narrow))
        margin = self.cfg.lidar_hypothesis_margin
        tried = [res]
        if abs(se2.wrap(heading - centers[0, 2])) > narrow:  # the best heading is not the prior's: match there too
            turned = _local_match(lik, mpts, [centers[0, 0], centers[0, 1], heading], self.matcher_cfg,
                           window=(wxy[0], wxy[0], narrow))
            tried.append(turned)
            if turned.score > res.score + margin:
                res = turned
        off = np.abs(found[0][:2] - centers[:, :2]).max(axis=1) / wxy  # <= 1: the best pose is in k's window
        if off[0] > 1.0:  # elsewhere than the source's prior: match there too
            k = int(np.argmin(off))
            if off[k] <= 1.0:
                at, w = centers[k, :2], wxy[k]
            else:  # outside every hypothesis's window, within the reach: where it is
                k, at, w = -2, found[0][:2], still
            other = _local_match(lik, mpts, [at[0], at[1], heading], self.matcher_cfg, window=(w, w, narrow))
            tried.append(other)
            if (other.score > res.score + margin and k == -2 and self._wide_matcher(lik, need).distinct(
                    near, wide_center, half, wide_cfg) < self.cfg.lidar_reach_saliency):
                other = res  # an unexplained jump to a pose that does not stand out: keep the hypotheses' match
            if other.score > res.score + margin:
                res = other
                self.n_velocity += k == velocity and res.score >= self.cfg.min_score
                self.n_reach += k == -2 and res.score >= self.cfg.min_score
        if self.cfg.lidar_ambiguity:
            self._ambiguity = ambiguity(res, tried, margin)
        return res

    # steps that say something about the odometry's scale: 1 cm or longer, turning less than 1 deg (a turning
    # step's laser moves on an arc that the odometry and the match place differently)
    SCALE_MIN_STEP, SCALE_MAX_TURN = 0.01, math.radians(1.0)

    def _measure_scale(self, step: np.ndarray, told: np.ndarray) -> None:
        """A matched ``step`` where the odometry said ``told``: how far the match went along the odometry's
        direction joins :attr:`odometry_along`, the odometry's length :attr:`odometry_told` (straight steps of
        a centimetre or more only). Measured only: the prior stays the odometry's."""
        length = math.hypot(told[0], told[1])
        if length >= self.SCALE_MIN_STEP and abs(told[2]) < self.SCALE_MAX_TURN:
            self.odometry_along += (step[0] * told[0] + step[1] * told[1]) / length
            self.odometry_told += length

    @property
    def odometry_scale(self) -> float | None:
        """How far the matches moved per metre of wheel odometry, over the run so far (None under 1 m of
        matched odometry, and lidar-only): above 1, the laser puts the steps further than the wheels do."""
        if self.odometry_told < 1.0:
            return None
        return self.odometry_along / self.odometry_told

    def _reach(self, dt: float | None) -> float:
        """How far (m) the robot can have got since the last scan: ``lidar_reach``, at most ``lidar_max_speed``
        times the time ``dt`` since (None: unknown)."""
        reach = self.cfg.lidar_reach
        return reach if dt is None else min(reach, self.cfg.lidar_max_speed * dt)

    def _wide_matcher(self, lik: LikelihoodGrid, need) -> BranchBoundMatcher:
        """A branch-and-bound matcher over ``lik``, or over its cells in the box ``need`` (``(lo, hi)``, world x, y).
        Kept while the grid is not rebuilt: a crop then spans ``max_window_xy`` more on every side than asked
        (its levels are pooled once), and is kept while the box asked for lies inside it."""
        kept = self._wide
        if kept is not None and kept[0] is lik and _holds(kept[1], need):
            return kept[2]
        grow = self.cfg.max_window_xy
        box = None if need is None else (need[0] - grow, need[1] + grow)
        grid = lik if box is None else lik.crop(*box)
        self._wide = (lik, box, BranchBoundMatcher(grid, self.matcher_cfg))
        return self._wide[2]

    def _wide_cfg(self, points: np.ndarray) -> MatcherConfig:
        """The matcher config of the wide search: its heading step moves the farthest of ``points`` by
        ``lidar_heading_step`` (the real-time match refines the heading at the matcher's own step)."""
        step = math.degrees(step_moving_farthest(points, self.cfg.lidar_heading_step))
        return dataclasses.replace(self.matcher_cfg,
                                   angular_step_deg=max(step, self.matcher_cfg.min_angular_step_deg))

    def _remember_back(self, step: np.ndarray) -> None:
        """After a scan's ``step``: the steps back to the scans of the last ``lidar_back_path`` m and
        ``lidar_back_turn_deg`` of turning (at least the one before)."""
        inv = se2.inverse(step)
        back = np.vstack([inv[None], se2.compose(inv, self._back).reshape(-1, 3)]) if len(self._back) else inv[None]
        here = np.array([np.hypot(step[0], step[1]), abs(step[2])])
        travel = np.vstack([here[None], self._back_travel + here])
        keep = (travel[:, 0] <= self.cfg.lidar_back_path) & (travel[:, 1] <= np.radians(self.cfg.lidar_back_turn_deg))
        keep[0] = True
        n = int(np.argmin(keep)) if not keep.all() else len(keep)  # the contiguous newest run
        self._back, self._back_travel = back[:n], travel[:n]

    def recent_hits(self, path: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """The scans of the last ``path`` metres (at least the last scan) as ``(T_submap_laser, hits)``,
        in the active submap's frame."""
        return [(T, pts.hits) for T, pts in self._recent.within(path)]

    def _still(self, delta) -> bool:
        return bool(np.hypot(delta[0], delta[1]) < self.cfg.still_trans
                    and abs(delta[2]) < np.radians(self.cfg.still_rot_deg))

    def _keep(self, scan: Scan) -> tuple[ScanRecord, None]:
        """A standing robot: its pose stays, the map is not fed the same view again."""
        self._motion = np.zeros(3)
        self.submap.record(scan.index, self._motion)
        self.n_scans += 1
        self.n_still += 1
        return ScanRecord(scan.index, scan.stamp, self.submap.index, self.pose.copy(), 0.0, False), None

    def _start_submap(self) -> SubmapStart:
        """Begin a new submap at the current pose, seeded with the recent scans."""
        parent = self.submap
        T_parent_new = self.pose.copy()
        cov = parent.successor_covariance()
        self.submap = Submap(parent.index + 1, self.submap_cfg, self.grid_cfg)
        # the recent scans move into the new frame: they seed its grid and stay the recent scans
        self._recent.move_to(T_parent_new)
        for T_new_laser, pts in self._recent.within(self.submap_cfg.seed_path):
            self._insert(T_new_laser, pts)
        self.pose = np.zeros(3)
        self._lik = None
        self._lik_cache.reset()
        self._lik_changed = _NO_CELLS
        return SubmapStart(parent.index, self.submap.index, T_parent_new, cov, parent)

    # --- checkpoints (hslam.runner.checkpoint) ---------------------------------------------------
    def to_state(self) -> dict:
        lik = self._lik
        return {"submap": self.submap.to_state(), "pose": self.pose, "motion": self._motion,
                "back": self._back, "back_travel": self._back_travel,
                "recent": self._recent.to_state(), "disagreement": self._disagreement.to_state(),
                "stamp": self._stamp,
                "odometry": self.odometry.to_state(),
                "lik": None if lik is None else {"values": lik.values, "origin": lik.origin,
                                                 "resolution": lik.resolution},
                "since_refresh": self._since_refresh, "lik_center": self._lik_center,
                "travelled": self.travelled, "laser_reach": self.laser_reach,
                **{k: getattr(self, k) for k in ("n_scans", "n_unmatched", "n_observing", "n_still", "n_velocity",
                                                 "n_edge", "n_reach", "n_ambiguous")},
                "odometry_along": self.odometry_along, "odometry_told": self.odometry_told}

    def restore(self, f) -> None:
        """Take back the state of :meth:`to_state` (``f``: a ``hslam.runner.checkpoint.Fields``)."""
        self.submap = Submap.from_state(self.submap_cfg, self.grid_cfg, f.section("submap"))
        self.pose = f.array("pose", np.float64, (3,))
        self._motion = f.optional_array("motion", np.float64, (3,))
        self._back = f.array("back", np.float64, (None, 3))
        self._back_travel = f.array("back_travel", np.float64, (len(self._back), 2))
        self._recent.restore(f.section("recent"))
        self._disagreement.restore(f.section("disagreement"))
        self._stamp = f.number("stamp", optional=True) if f.has("stamp") else None  # older checkpoints: none
        self.odometry.restore(f.section("odometry"))
        self._lik = None
        self._lik_cache.reset()
        self._lik_changed = _NO_CELLS
        if f.has("lik"):
            g = f.section("lik")
            self._lik = LikelihoodGrid(g.array("values", np.float32, (None, None)), g.array("origin", np.float64, (2,)),
                                       g.number("resolution"))
        self._since_refresh = f.array("since_refresh", np.float64, (2,))
        self._lik_center = f.array("lik_center", np.float64, (2,))
        self.travelled = f.array("travelled", np.float64, (2,))
        self.laser_reach = f.number("laser_reach")
        for k in ("n_scans", "n_unmatched", "n_observing", "n_still", "n_velocity", "n_edge"):
            setattr(self, k, f.integer(k))
        self.n_reach = f.integer("n_reach") if f.has("n_reach") else 0
        self.n_ambiguous = f.integer("n_ambiguous") if f.has("n_ambiguous") else 0
        self.odometry_along = f.number("odometry_along") if f.has("odometry_along") else 0.0
        self.odometry_told = f.number("odometry_told") if f.has("odometry_told") else 0.0

