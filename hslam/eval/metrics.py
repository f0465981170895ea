"""Trajectory accuracy: the Freiburg relations metric, ATE and RPE.

Core code: no plotting and no file I/O (formats live in ``hslam.io``). Every
metric associates poses by the nearest stamp within a tolerance, found with
``searchsorted`` on sorted stamps, never by float equality. Standard
deviations are population ones (``ddof=0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import se2
from ..types import Relations, Trajectory


def nearest_index(stamps: np.ndarray, query, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """For each query stamp, the index of the nearest of ``stamps`` and whether it is within ``tolerance``.

    ``stamps`` need not be sorted; ties go to the earlier stamp.
    """
    stamps = np.asarray(stamps, dtype=float)
    query = np.atleast_1d(np.asarray(query, dtype=float))
    if stamps.size == 0:
        return np.zeros(query.shape, dtype=int), np.zeros(query.shape, dtype=bool)
    order = np.argsort(stamps, kind="stable")
    s = stamps[order]
    hi = np.clip(np.searchsorted(s, query), 1, s.size - 1) if s.size > 1 else np.zeros(query.shape, dtype=int)
    lo = np.maximum(hi - 1, 0)
    pick = np.where(np.abs(s[hi] - query) < np.abs(query - s[lo]), hi, lo)
    return order[pick], np.abs(s[pick] - query) <= tolerance


def _stats(values: np.ndarray) -> tuple[float, float]:
    if values.size == 0:
        return float("nan"), float("nan")
    return float(np.mean(values)), float(np.std(values))


@dataclass(frozen=True, eq=False)
class RelationsResult:
    """Kuemmerle et al. 2009 errors: translational (m) and rotational (deg) over the used relations."""

    trans_abs_mean: float
    trans_abs_std: float
    rot_abs_mean_deg: float
    rot_abs_std_deg: float
    trans_sq_mean: float
    trans_sq_std: float
    rot_sq_mean_deg2: float
    rot_sq_std_deg2: float
    n: int                      # relations scored
    missing: int                # relations with a stamp that has no pose within the tolerance
    t1: np.ndarray              # (n,) first stamp of each scored relation
    t2: np.ndarray              # (n,)
    trans_errors: np.ndarray    # (n,) m
    rot_errors_deg: np.ndarray  # (n,) degrees

    def to_json(self) -> dict:
        keys = ("trans_abs_mean", "trans_abs_std", "rot_abs_mean_deg", "rot_abs_std_deg", "trans_sq_mean",
                "trans_sq_std", "rot_sq_mean_deg2", "rot_sq_std_deg2", "n", "missing")
        return {k: getattr(self, k) for k in keys}


def pair_relations(traj: Trajectory, relations: Relations, tolerance: float = 0.1,
                   max_span: float | None = None) -> tuple[Relations, np.ndarray, np.ndarray]:
    """``(kept, ok, estimate)``: the relations with ``|t2 - t1| <= max_span`` (all without it), which of
    them have a trajectory pose within ``tolerance`` s of both stamps (``ok``), and for those the
    trajectory's relative pose ``between(T1, T2) = inv(T1) T2`` of the nearest poses ``(ok.sum(), 3)``."""
    kept = relations
    if max_span is not None:
        keep = np.abs(relations.t2 - relations.t1) <= max_span
        kept = Relations(relations.t1[keep], relations.t2[keep], relations.delta[keep])
    i1, ok1 = nearest_index(traj.stamps, kept.t1, tolerance)
    i2, ok2 = nearest_index(traj.stamps, kept.t2, tolerance)
    ok = ok1 & ok2
    return kept, ok, se2.between(traj.poses[i1[ok]], traj.poses[i2[ok]]).reshape(-1, 3)


def relations_error(traj: Trajectory, relations: Relations, tolerance: float = 0.1,
                    max_span: float | None = None) -> RelationsResult:
    """The relations metric of Kuemmerle et al. 2009, "On measuring the accuracy of SLAM algorithms".

    For relation k, ``T1``/``T2`` are the trajectory poses nearest ``t1``/``t2``
    (within ``tolerance`` s), the estimate is ``between(T1, T2) = inv(T1) T2``,
    and the error ``e = estimate - delta`` component-wise with the angle wrapped;
    translational error ``hypot(e_x, e_y)``, rotational ``|wrap(e_theta)|``.
    ``max_span`` keeps only relations with ``|t2 - t1| <= max_span``.
    """
    kept, ok, est = pair_relations(traj, relations, tolerance, max_span)
    err = est - kept.delta[ok]
    trans = np.hypot(err[:, 0], err[:, 1])
    rot = np.degrees(np.abs(se2.wrap(err[:, 2]))).reshape(-1)
    ta, ts = _stats(trans)
    ra, rs = _stats(rot)
    tqa, tqs = _stats(trans**2)
    rqa, rqs = _stats(rot**2)
    return RelationsResult(ta, ts, ra, rs, tqa, tqs, rqa, rqs, n=int(ok.sum()), missing=int((~ok).sum()),
                           t1=kept.t1[ok], t2=kept.t2[ok], trans_errors=trans, rot_errors_deg=rot)


def associate(est: Trajectory, gt: Trajectory, tolerance: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i_est, i_gt)``: each estimated pose with the ground-truth pose nearest its stamp."""
    i_gt, ok = nearest_index(gt.stamps, est.stamps, tolerance)
    return np.flatnonzero(ok), i_gt[ok]


def align_se2(src_xy: np.ndarray, dst_xy: np.ndarray) -> np.ndarray:
    """The rigid motion ``T = (x, y, theta)`` minimising ``sum |dst_i - T(src_i)|^2`` (no scale).

    Closed form of Umeyama 1991 / Kabsch in 2D: with centred point sets,
    ``theta = atan2(sum(dst_y src_x - dst_x src_y), sum(dst_x src_x + dst_y src_y))``
    and ``t = mean(dst) - R(theta) mean(src)``.
    """
    cs, cd = src_xy.mean(axis=0), dst_xy.mean(axis=0)
    s, d = src_xy - cs, dst_xy - cd
    theta = np.arctan2(np.sum(d[:, 1] * s[:, 0] - d[:, 0] * s[:, 1]), np.sum(d[:, 0] * s[:, 0] + d[:, 1] * s[:, 1]))
    c, sn = np.cos(theta), np.sin(theta)
    t = cd - np.array([c * cs[0] - sn * cs[1], sn * cs[0] + c * cs[1]])
    return np.array([t[0], t[1], theta])


ALIGNMENTS = ("none", "origin", "rigid")


def origin_alignment(est_pose: np.ndarray, gt_pose: np.ndarray) -> np.ndarray:
    """The rigid motion ``T`` with ``T (+) est_pose = gt_pose``: the estimate moved so that its
    (first) pose equals the ground truth's, as ``evo``'s ``--align_origin``."""
    return se2.compose(gt_pose, se2.inverse(est_pose))


@dataclass(frozen=True, eq=False)
class AteResult:
    """Absolute trajectory error: position error (m) of associated poses after an alignment.

    ``alignment`` names it, as ``evo_ape`` does: ``none`` (the poses as they
    are), ``origin`` (the estimate moved so its first associated pose equals
    the ground truth's; ``--align_origin``) or ``rigid`` (the SE(2) motion
    that minimises the squared position errors, Umeyama 1991 without scale;
    ``--align``).
    """

    rmse: float
    mean: float
    median: float
    std: float
    max: float
    n: int
    alignment: str         # "none", "origin" or "rigid"
    T_gt_est: np.ndarray   # (3,) alignment applied to the estimate (zeros when none)
    stamps: np.ndarray     # (n,) stamps of the associated estimated poses
    errors: np.ndarray     # (n,) m
    est_aligned: np.ndarray  # (n, 3) associated estimated poses in the ground-truth frame

    def to_json(self) -> dict:
        return {"rmse": self.rmse, "mean": self.mean, "median": self.median, "std": self.std, "max": self.max,
                "n": self.n, "alignment": self.alignment, "T_gt_est": [float(v) for v in self.T_gt_est]}


def ate(est: Trajectory, gt: Trajectory, align: bool = True, tolerance: float = 0.1,
        align_origin: bool = False) -> AteResult:
    """Absolute trajectory error (Sturm et al. 2012): RMSE etc. of the position errors
    ``|t(T (+) est_i) - t(gt_i)|`` over associated poses, with ``T`` the rigid alignment
    (``align``), the origin alignment (``align_origin``) or the identity (neither); as
    ``evo_ape --align`` / ``--align_origin`` / no option (translation part)."""
    if align and align_origin:
        raise ValueError("choose one alignment: rigid (align) or origin (align_origin)")
    ie, ig = associate(est, gt, tolerance)
    if ie.size == 0:
        raise ValueError(f"no estimated pose has a ground-truth pose within {tolerance} s")
    pe, pg = est.poses[ie], gt.poses[ig]
    if align:
        alignment, T = "rigid", align_se2(pe[:, :2], pg[:, :2])
    elif align_origin:
        alignment, T = "origin", origin_alignment(pe[0], pg[0])
    else:
        alignment, T = "none", np.zeros(3)
    moved = se2.compose(T, pe).reshape(-1, 3)
    err = np.hypot(*(moved[:, :2] - pg[:, :2]).T)
    return AteResult(rmse=float(np.sqrt(np.mean(err**2))), mean=float(err.mean()), median=float(np.median(err)),
                     std=float(err.std()), max=float(err.max()), n=int(err.size), alignment=alignment, T_gt_est=T,
                     stamps=est.stamps[ie], errors=err, est_aligned=moved)


@dataclass(frozen=True, eq=False)
class RpeResult:
    """Relative pose error over pose pairs ``delta_m`` apart along the ground-truth path."""

    delta_m: float
    trans_mean: float
    trans_rmse: float
    rot_mean_deg: float
    rot_rmse_deg: float
    n: int
    stamps: np.ndarray          # (n,) stamp of the first pose of each pair
    trans_errors: np.ndarray    # (n,) m
    rot_errors_deg: np.ndarray  # (n,) degrees

    def to_json(self) -> dict:
        return {"delta_m": self.delta_m, "trans_mean": self.trans_mean, "trans_rmse": self.trans_rmse,
                "rot_mean_deg": self.rot_mean_deg, "rot_rmse_deg": self.rot_rmse_deg, "n": self.n}


def rpe(est: Trajectory, gt: Trajectory, delta_m: float, tolerance: float = 0.1) -> RpeResult:
    """Relative pose error (Sturm et al. 2012, by distance as in Geiger et al. 2012).

    Pairs ``(i, j)``: for each associated pose ``i``, ``j`` is the first later pose
    whose ground-truth path length from ``i`` reaches ``delta_m`` (less 1 nm). The error is
    ``between(between(gt_i, gt_j), between(est_i, est_j))``.
    """
    if delta_m <= 0:
        raise ValueError(f"delta_m must be positive, got {delta_m}")
    ie, ig = associate(est, gt, tolerance)
    pe, pg = est.poses[ie], gt.poses[ig]
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pg[:, :2], axis=0).T))])
    j = np.searchsorted(dist, dist + delta_m - 1e-9, side="left")  # 1 nm slack: rounding in the cumsum
    i = np.flatnonzero(j < dist.size)
    j = j[i]
    ref = se2.between(pg[i], pg[j]).reshape(-1, 3)
    got = se2.between(pe[i], pe[j]).reshape(-1, 3)
    e = se2.between(ref, got).reshape(-1, 3)
    trans = np.hypot(e[:, 0], e[:, 1])
    rot = np.degrees(np.abs(e[:, 2]))
    rms = (lambda v: float(np.sqrt(np.mean(v**2))) if v.size else float("nan"))
    return RpeResult(delta_m=float(delta_m), trans_mean=_stats(trans)[0], trans_rmse=rms(trans),
                     rot_mean_deg=_stats(rot)[0], rot_rmse_deg=rms(rot), n=int(i.size),
                     stamps=est.stamps[ie][i], trans_errors=trans, rot_errors_deg=rot)
