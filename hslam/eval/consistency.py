"""Consistency of a run against ground truth (simulation): submap truth,
NEES of the EKF posterior, loop-closure precision and recall.

Core code: no I/O. The estimate lives in its own world frame (submap 0's
frame, where the run started); the truth is moved into that frame by the
ground-truth pose at the anchor scan, so nothing is fitted: an error here
is an error of the estimate.

A submap's frame is the laser pose at which it started (``hslam.local_slam``):
submap ``k >= 1`` starts at the *last* scan of submap ``k - 1`` (the scan whose
pose crossed the policy's limit). Its true pose is where its content belongs:
the rigid placement of its scans' poses ``T_submap_laser`` (the start scan's
identity included) that fits their ground truth best. The ground truth at the
start scan alone is not that: the start pose carries the local drift of the
submap before, and the submap's map (what loops match, what the EKF places) is
built around its scans, not around that one pose (measured on a perturbed
seattle log: four loops 0.3-0.6 m and 2 deg from the start-scan truth were
within 0.07 m and 0.6 deg of the best-fit placements of both submaps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from .. import se2
from ..types import Trajectory
from .metrics import align_se2, ate, nearest_index


def submap_start_scans(result) -> np.ndarray:
    """Index of the scan at which each submap started: 0 for submap 0, the last scan of ``k - 1`` for ``k``."""
    k = result.submap_poses.shape[0]
    ids = np.asarray(result.scan_submap)
    last = np.searchsorted(ids, np.arange(k - 1), side="right") - 1  # ids are non-decreasing
    return np.concatenate([[0], last]).astype(np.int64)


def _gt_at(gt: Trajectory, stamps, tolerance: float) -> np.ndarray:
    idx, ok = nearest_index(gt.stamps, stamps, tolerance)
    if not ok.all():
        bad = np.atleast_1d(stamps)[~ok][0]
        raise ValueError(f"no ground-truth pose within {tolerance} s of stamp {bad:.6f}")
    return gt.poses[idx]


def anchor(result, gt: Trajectory, tolerance: float = 0.1) -> np.ndarray:
    """``T_gtworld_estworld``: the estimate's world frame (submap 0) in the ground-truth frame.

    Scan 0 is at ``T_submap_laser[0]`` in submap 0, so the frame is
    ``gt(scan 0) (+) (-) T_submap_laser[0]`` (usually ``gt(scan 0)`` itself).
    """
    g0 = _gt_at(gt, result.stamps[:1], tolerance)[0]
    return se2.compose(g0, se2.inverse(result.T_submap_laser[0]))


def submap_truth(result, gt: Trajectory, tolerance: float = 0.1) -> np.ndarray:
    """``(k, 3)`` true ``T_world_submap`` of every submap, in the estimate's world frame: the rigid
    placement of each submap's scan poses that fits their ground truth best (see the module
    docstring), re-anchored so that submap 0 is the world frame as it is in the estimate."""
    starts = submap_start_scans(result)
    g = se2.between(anchor(result, gt, tolerance), _gt_at(gt, result.stamps, tolerance)).reshape(-1, 3)
    ids = np.asarray(result.scan_submap)
    local = np.asarray(result.T_submap_laser, dtype=float).reshape(-1, 3)
    k = result.submap_poses.shape[0]
    truth = np.empty((k, 3))
    for s in range(k):
        own = np.flatnonzero(ids == s)
        L, G = local[own], g[own]
        if s > 0:  # the start scan: the identity in submap s
            L, G = np.vstack([np.zeros(3), L]), np.vstack([g[starts[s]], G])
        truth[s] = rigid_fit(L, G)
    return se2.between(truth[0], truth).reshape(-1, 3)


def rigid_fit(poses, targets, min_spread: float = 1.0) -> np.ndarray:
    """The ``T`` (x, y, theta) that best places ``poses`` on ``targets``: :func:`align_se2` of
    their positions, or, when the poses span less than ``min_spread`` m (the rotation is then
    poorly fixed by positions), theta the mean heading difference and t the centroids'."""
    P, Q = np.asarray(poses, dtype=float).reshape(-1, 3), np.asarray(targets, dtype=float).reshape(-1, 3)
    mp = P[:, :2].mean(axis=0)
    if P.shape[0] >= 3 and np.sqrt(((P[:, :2] - mp) ** 2).sum(axis=1).mean()) >= min_spread:
        return align_se2(P[:, :2], Q[:, :2])
    d = se2.wrap(Q[:, 2] - P[:, 2])
    th = float(np.arctan2(np.sin(d).mean(), np.cos(d).mean()))
    t = Q[:, :2].mean(axis=0) - se2.transform_points(np.array([0.0, 0.0, th]), mp[None])[0]
    return np.array([t[0], t[1], th])


@dataclass(frozen=True, eq=False)
class NeesResult:
    """Normalised estimation error squared of the submap poses (Bar-Shalom et al. 2001, sec. 5.4).

    ``values[n] = e^T P_kk^-1 e`` for submap ``index[n]`` (submap 0 is pinned
    and left out), chi-square with 3 dof when the filter is consistent.
    ``mean`` is compared against ``chi2.ppf(0.025 / 0.975, 3n) / n``, which
    assumes independent errors; the submaps are correlated, so ``joint``
    (``e^T P^-1 e`` over the whole state but submap 0, exactly
    chi-square with ``3n`` dof) is the stricter figure.
    """

    index: np.ndarray    # (n,) submaps scored
    values: np.ndarray   # (n,) per-submap NEES
    errors: np.ndarray   # (n, 3) estimate - truth, angle wrapped
    mean: float
    bounds: tuple[float, float]       # two-sided 95 % of chi2(3)
    mean_bounds: tuple[float, float]  # two-sided 95 % of chi2(3n) / n
    joint: float
    joint_bounds: tuple[float, float]  # two-sided 95 % of chi2(3n)

    @property
    def fraction_inside(self) -> float:
        lo, hi = self.bounds
        return float(np.mean((self.values >= lo) & (self.values <= hi))) if self.values.size else float("nan")

    @property
    def consistent(self) -> bool:
        return bool(self.mean_bounds[0] <= self.mean <= self.mean_bounds[1])

    def to_json(self) -> dict:
        return {"submaps": int(self.index.size), "mean": _num(self.mean), "mean_bounds": list(self.mean_bounds),
                "bounds": list(self.bounds), "fraction_inside": _num(self.fraction_inside),
                "max": _num(float(self.values.max()) if self.values.size else float("nan")),
                "joint": _num(self.joint), "joint_bounds": list(self.joint_bounds), "consistent": self.consistent}


def _num(v: float):
    """JSON-safe float: NaN becomes null."""
    return None if not np.isfinite(v) else float(v)


def nees(result, truth_poses: np.ndarray) -> NeesResult:
    """NEES of the EKF posterior ``result.submap_poses`` / ``result.covariance`` against ``truth_poses``."""
    est = np.asarray(result.submap_poses, dtype=float)
    k = est.shape[0]
    e = est - np.asarray(truth_poses, dtype=float)
    e[:, 2] = se2.wrap(e[:, 2])
    idx = np.arange(1, k)
    P = np.asarray(result.covariance, dtype=float)
    values = np.array([e[i] @ np.linalg.solve(P[3 * i:3 * i + 3, 3 * i:3 * i + 3], e[i]) for i in idx])
    n = idx.size
    if n:
        flat = e[1:].reshape(-1)
        joint = float(flat @ np.linalg.solve(P[3:, 3:], flat))
        mean = float(values.mean())
        mean_bounds = (float(chi2.ppf(0.025, 3 * n) / n), float(chi2.ppf(0.975, 3 * n) / n))
        joint_bounds = (float(chi2.ppf(0.025, 3 * n)), float(chi2.ppf(0.975, 3 * n)))
    else:
        joint = mean = float("nan")
        mean_bounds = joint_bounds = (float("nan"), float("nan"))
    return NeesResult(index=idx, values=values, errors=e[1:], mean=mean,
                      bounds=(float(chi2.ppf(0.025, 3)), float(chi2.ppf(0.975, 3))),
                      mean_bounds=mean_bounds, joint=joint, joint_bounds=joint_bounds)


@dataclass(frozen=True, eq=False)
class LoopScore:
    """Loop attempts judged against the truth (see :func:`loop_precision_recall`)."""

    is_true: np.ndarray         # (n,) the attempt's measured z was within tolerance of the truth
    accepted: np.ndarray        # (n,) the attempt became an EKF update
    trans_errors: np.ndarray    # (n,) |z - truth| in x, y (m); NaN for attempts without a match
    rot_errors_deg: np.ndarray  # (n,) |wrap(z - truth)| in heading (deg); NaN without a match

    @property
    def counts(self) -> dict:
        return {"attempts": int(self.accepted.size), "accepted": int(self.accepted.sum()),
                "true_measured": int(self.is_true.sum()), "true_accepted": int((self.is_true & self.accepted).sum()),
                "false_accepted": int((~self.is_true & self.accepted).sum())}

    @property
    def precision(self) -> float:
        c = self.counts
        return c["true_accepted"] / c["accepted"] if c["accepted"] else float("nan")

    @property
    def recall(self) -> float:
        c = self.counts
        return c["true_accepted"] / c["true_measured"] if c["true_measured"] else float("nan")

    def to_json(self) -> dict:
        return {**self.counts, "precision": _num(self.precision), "recall": _num(self.recall)}


def loop_precision_recall(result, truth_poses: np.ndarray, trans_tol: float = 0.2,
                          rot_tol_deg: float = 1.0) -> LoopScore:
    """Judge every loop attempt's measurement ``z = T_i_j`` against ``between(truth_i, truth_j)``.

    An attempt is *true* (a right data association) when its ``z`` is within ``trans_tol``
    m (Euclidean in x, y) and ``rot_tol_deg`` degrees of the true relative pose, or
    within twice those and consistent with its own covariance (chi-square, 3 dof,
    99.9 %: a right match whose error is the submaps' internal drift that its
    covariance accounts for); an attempt without a match (reason "no match", no ``z``)
    is never true.
    precision = true accepted / accepted; recall = true accepted / attempts whose
    measurement was true (accepted or not), i.e. how many of the correct
    matches the acceptance tests (score, saliency, gate) let through.
    """
    loops = list(result.loops)
    truth_poses = np.asarray(truth_poses, dtype=float)
    if not loops:
        empty = np.zeros(0)
        return LoopScore(empty.astype(bool), empty.astype(bool), empty, empty)
    i = np.array([a.i for a in loops])
    j = np.array([a.j for a in loops])
    z = np.array([a.z for a in loops], dtype=float).reshape(-1, 3)
    d = z - se2.between(truth_poses[i], truth_poses[j]).reshape(-1, 3)
    matched = np.array([a.reason != "no match" for a in loops])
    trans = np.where(matched, np.hypot(d[:, 0], d[:, 1]), np.nan)
    rot = np.where(matched, np.degrees(np.abs(se2.wrap(d[:, 2]))), np.nan)
    R = np.array([a.covariance for a in loops], dtype=float).reshape(-1, 3, 3)
    e = d.copy()
    e[:, 2] = se2.wrap(e[:, 2])
    with np.errstate(invalid="ignore"):
        m2 = np.einsum("ni,ni->n", e, np.linalg.solve(R, e[:, :, None])[:, :, 0])
    close = (trans <= trans_tol) & (rot <= rot_tol_deg)
    consistent = (trans <= 2 * trans_tol) & (rot <= 2 * rot_tol_deg) & (m2 <= chi2.ppf(0.999, 3))
    is_true = matched & (close | consistent)
    return LoopScore(is_true, np.array([bool(a.accepted) for a in loops]), trans, rot)


def ground_truth_report(result, gt: Trajectory) -> dict:
    """The ``ground_truth`` block of report.json: ATE open loop vs closed, NEES, loop precision/recall.

    ATE RMSE per alignment, as ``evo_ape`` computes it (:func:`hslam.eval.metrics.ate`):
    ``rmse_aligned`` after the rigid SE(2) alignment (Umeyama, no scale; ``--align``),
    ``rmse_origin_aligned`` with the first poses made equal (``--align_origin``; the
    same as comparing with the truth anchored at scan 0), ``rmse_unaligned`` with no
    alignment (the estimate's world frame against the truth's: meaningful only when
    the run starts in the truth's frame).
    """
    out = {}
    for name, open_loop in (("open_loop", True), ("closed", False)):
        est = Trajectory(result.stamps, result.world_poses(open_loop=open_loop))
        out[f"ate_{name}"] = {"rmse_aligned": ate(est, gt, align=True).rmse,
                              "rmse_origin_aligned": ate(est, gt, align=False, align_origin=True).rmse,
                              "rmse_unaligned": ate(est, gt, align=False).rmse}
    truth = submap_truth(result, gt)
    out["nees"] = nees(result, truth).to_json()
    out["loops"] = loop_precision_recall(result, truth).to_json()
    return out
