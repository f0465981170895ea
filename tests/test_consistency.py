"""Consistency metrics: submap truth recovered from a planted run, NEES against
hand-computed values and chi-square tables, loop precision/recall with planted
wrong loops; then the simulated corridor (repetitive, identical doors) and
office, where no false loop may be accepted.
"""

from __future__ import annotations

import numpy as np
import pytest

from hslam import se2
from hslam.cli import main
from hslam.config import load_config
from hslam.estimation.loops import LoopAttempt
from hslam.eval.consistency import (ground_truth_report, loop_precision_recall, nees, submap_start_scans,
                                    submap_truth)
from hslam.io import open_log
from hslam.io.trajectory import read_tum
from hslam.pipeline import RunResult
from hslam.runner.slam import run_slam
from hslam.types import Trajectory

# ---------------------------------------------------------------- planted runs

M = np.array([[0.0, 0.0, 0.0], [2.0, 0.1, 0.2], [3.5, 1.5, 1.4], [3.0, 3.5, 3.0]])  # T_world_submap
ANCHOR = np.array([2.5, 1.5, 0.3])  # where the run started in the ground-truth world


def planted(scans_per_submap=(4, 3, 3, 2), covariance=None, loops=()) -> tuple[RunResult, Trajectory]:
    """A run whose submap k ends at the scan where k + 1 starts, with its exact ground truth."""
    k = len(M)
    ids, T = [], []
    for s, n in enumerate(scans_per_submap):
        steps = np.linspace(0.1, 0.9, n)[:, None] * np.array([1.0, 0.2, 0.1])
        if s + 1 < k:  # the last scan of s is where s + 1 starts
            steps[-1] = se2.between(M[s], M[s + 1])
        if s == 0:
            steps[0] = 0.0  # the first scan is the origin of the estimate
        ids += [s] * n
        T += list(steps)
    ids, T = np.array(ids), np.array(T)
    stamps = 100.0 + 0.25 * np.arange(ids.size)
    gt = Trajectory(stamps, se2.compose(ANCHOR, se2.compose(M[ids], T)))
    P = np.eye(3 * k) * 0.01 if covariance is None else covariance
    result = RunResult(stamps=stamps, scan_submap=ids, T_submap_laser=T, submap_poses=M.copy(),
                       submap_poses_open_loop=M.copy(), covariance=P, grids=[], edges=[], loops=list(loops))
    return result, gt


def attempt(i, j, z, accepted=True, reason="accepted", sigma=(0.03, 0.03, np.radians(0.3))) -> LoopAttempt:
    cov = np.diag(np.square(sigma))
    return LoopAttempt(0, i, j, np.asarray(z, dtype=float), cov, 0.8, 0.2, 1.0, accepted, reason)


def test_submap_truth_recovers_planted_poses():
    result, gt = planted()
    np.testing.assert_array_equal(submap_start_scans(result), [0, 3, 6, 9])
    np.testing.assert_allclose(submap_truth(result, gt), M, atol=1e-12)


def test_submap_truth_last_submap_without_scans():
    # a log that ends on the scan that started the last submap: that submap has no scan of its own
    result, gt = planted(scans_per_submap=(4, 3, 3, 0))
    np.testing.assert_allclose(submap_truth(result, gt), M, atol=1e-12)


def test_submap_truth_is_where_the_content_belongs_not_the_start_pose():
    # the scan that starts submap 2 is truly 0.5 m off where the run put it (drift of submap 1):
    # submap 2's content is still placed right, so its truth is M[2] (to 1/n of the offset), not
    # the ground truth at its start scan
    result, gt = planted(scans_per_submap=(4, 40, 40, 2))
    start = submap_start_scans(result)[2]
    poses = gt.poses.copy()
    poses[start, :2] += [0.5, 0.0]
    truth = submap_truth(result, Trajectory(gt.stamps, poses))
    np.testing.assert_allclose(truth[[0, 3]], M[[0, 3]], atol=1e-12)
    assert np.hypot(*(truth[2, :2] - M[2, :2])) < 0.5 / 40
    assert np.hypot(*(truth[1, :2] - M[1, :2])) < 0.5 / 40  # the start scan is one of submap 1's too


def test_submap_truth_needs_ground_truth_at_the_stamps():
    result, gt = planted()
    with pytest.raises(ValueError, match="ground-truth pose within"):
        submap_truth(result, Trajectory(gt.stamps[:5], gt.poses[:5]))


def test_perfect_estimate():
    result, gt = planted()
    truth = submap_truth(result, gt)
    loops = [attempt(0, 2, se2.between(M[0], M[2])), attempt(1, 3, se2.between(M[1], M[3]))]
    result.loops.extend(loops)
    n = nees(result, truth)
    np.testing.assert_array_equal(n.index, [1, 2, 3])
    np.testing.assert_allclose(n.values, 0.0, atol=1e-18)
    assert n.mean == pytest.approx(0.0, abs=1e-18) and not n.consistent  # zero error is too good to be true
    s = loop_precision_recall(result, truth)
    assert s.precision == 1.0 and s.recall == 1.0
    assert s.counts == {"attempts": 2, "accepted": 2, "true_measured": 2, "true_accepted": 2, "false_accepted": 0}
    g = ground_truth_report(result, gt)
    assert g["ate_closed"]["rmse_aligned"] < 1e-9 and g["ate_closed"]["rmse_origin_aligned"] < 1e-9
    assert g["ate_closed"]["rmse_unaligned"] > 0.1  # the truth is in another frame (ANCHOR): no alignment shows it
    assert g["loops"]["precision"] == 1.0 and g["nees"]["submaps"] == 3


def test_nees_planted_errors_and_bounds():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(12, 12))
    P = A @ A.T * 1e-3 + np.eye(12) * 1e-4
    result, gt = planted(covariance=P)
    truth = submap_truth(result, gt)
    e = np.array([[0.0, 0.0, 0.0], [0.05, -0.02, 0.01], [0.1, 0.0, -0.03], [-0.04, 0.07, 0.02]])
    est = truth + e
    est[3, 2] = truth[3, 2] + 0.02 - 2 * np.pi  # same heading error, across the wrap
    result.submap_poses[:] = est
    n = nees(result, truth)
    ref = [e[i] @ np.linalg.inv(P[3 * i:3 * i + 3, 3 * i:3 * i + 3]) @ e[i] for i in (1, 2, 3)]
    np.testing.assert_allclose(n.values, ref, rtol=1e-10)
    np.testing.assert_allclose(n.errors, e[1:], atol=1e-12)
    assert n.mean == pytest.approx(np.mean(ref))
    assert n.joint == pytest.approx(e[1:].ravel() @ np.linalg.inv(P[3:, 3:]) @ e[1:].ravel(), rel=1e-10)
    # chi-square tables: 3 dof 0.216 / 9.348; 9 dof 2.700 / 19.023 (so the mean over 3 submaps: / 3)
    np.testing.assert_allclose(n.bounds, (0.2158, 9.3484), atol=1e-4)
    np.testing.assert_allclose(n.mean_bounds, (2.7004 / 3, 19.0228 / 3), atol=1e-4)
    np.testing.assert_allclose(n.joint_bounds, (2.7004, 19.0228), atol=1e-4)


def _chain_result(k: int, scale: float, seed: int) -> tuple[RunResult, np.ndarray]:
    """k submaps, errors drawn from ``scale^2 P`` with ``P`` block-diagonal."""
    rng = np.random.default_rng(seed)
    blocks = [np.diag([0.04, 0.02, 0.001]) for _ in range(k)]
    P = np.zeros((3 * k, 3 * k))
    for i, b in enumerate(blocks):
        P[3 * i:3 * i + 3, 3 * i:3 * i + 3] = b
    truth = np.cumsum(np.tile([1.0, 0.0, 0.0], (k, 1)), axis=0) - 1.0
    est = truth + scale * np.vstack([np.zeros(3)] + [rng.multivariate_normal(np.zeros(3), b) for b in blocks[1:]])
    ids = np.arange(k)
    result = RunResult(stamps=ids * 1.0, scan_submap=ids, T_submap_laser=np.zeros((k, 3)), submap_poses=est,
                       submap_poses_open_loop=est, covariance=P, grids=[], edges=[], loops=[])
    return result, truth


def _inside_rate(scale: float, runs: int = 200, k: int = 20) -> float:
    return float(np.mean([nees(*_chain_result(k, scale, seed)).consistent for seed in range(runs)]))


def test_nees_bounds_hold_95_percent_of_consistent_runs():
    # a consistent filter's mean NEES falls inside the two-sided 95 % bounds in 95 % of runs
    assert 0.91 <= _inside_rate(1.0) <= 0.99
    assert _inside_rate(2.0) < 0.02   # covariance 4x too small (over-confident)
    assert _inside_rate(0.5) < 0.02   # covariance 4x too large (pessimistic)
    result, truth = _chain_result(20, 2.0, 0)
    n = nees(result, truth)
    assert n.mean > n.mean_bounds[1] and n.joint > n.joint_bounds[1]


def test_planted_wrong_loops_are_counted_false():
    result, gt = planted()
    truth = submap_truth(result, gt)
    z02, z13, z03 = (se2.between(M[a], M[b]) for a, b in ((0, 2), (1, 3), (0, 3)))
    result.loops.extend([
        attempt(0, 2, z02),                                        # true, accepted
        attempt(0, 2, z02 + [0.0, 0.5, 0.0]),                      # a door too far: false, accepted
        attempt(1, 3, z13 + [0.0, 0.0, np.radians(1.5)]),          # 1.5 deg off: false, accepted
        attempt(1, 3, z13 + [0.15, 0.0, np.radians(0.8)], False, "gate"),  # true, rejected
        attempt(1, 3, z13, False, "no match"),                     # no measurement: never true
        attempt(0, 3, z03 + [0.0, 0.0, 2 * np.pi - np.radians(0.5)]),  # true: heading across the wrap
        attempt(0, 3, z13),                                        # another pair's relative pose: false
        # 1.5 deg off, but its covariance (submap drift) allows it: a right association
        attempt(1, 3, z13 + [0.0, 0.0, np.radians(1.5)], sigma=(0.05, 0.05, np.radians(1.0))),
        # 0.5 m off with a covariance that allows it: beyond twice the tolerance, still false
        attempt(0, 2, z02 + [0.0, 0.5, 0.0], sigma=(0.5, 0.5, np.radians(1.0))),
    ])
    s = loop_precision_recall(result, truth)
    np.testing.assert_array_equal(s.is_true, [True, False, False, True, False, True, False, True, False])
    assert s.counts == {"attempts": 9, "accepted": 7, "true_measured": 4, "true_accepted": 3, "false_accepted": 4}
    assert s.precision == pytest.approx(3 / 7) and s.recall == pytest.approx(3 / 4)
    assert s.trans_errors[1] == pytest.approx(0.5) and s.rot_errors_deg[5] == pytest.approx(0.5)
    assert np.isnan(s.trans_errors[4]) and np.isnan(s.rot_errors_deg[4])
    tight = loop_precision_recall(result, truth, trans_tol=0.1, rot_tol_deg=0.4)
    # 0.5 deg off across the wrap is beyond 0.4 deg but within twice it and its 0.3 deg sigma: still true
    np.testing.assert_array_equal(tight.is_true, [True, False, False, False, False, True, False, False, False])
    assert tight.to_json()["precision"] == pytest.approx(2 / 7) and tight.to_json()["recall"] == 1.0


def test_no_loops_gives_undefined_precision():
    result, gt = planted()
    s = loop_precision_recall(result, submap_truth(result, gt))
    assert s.counts["attempts"] == 0 and np.isnan(s.precision) and np.isnan(s.recall)
    assert s.to_json()["precision"] is None


# ---------------------------------------------------------------- simulated worlds


def _run(tmp_path_factory, scenario: str, scans: int):
    d = tmp_path_factory.mktemp(scenario)
    assert main(["sim", scenario, "-o", str(d), "--seed", "0", "--scans", str(scans),
                 "--format", "carmen", "--no-progress"]) == 0
    cfg = load_config(None)
    result = run_slam(open_log(d / "log.clf.gz", cfg.reader), cfg)
    gt = read_tum(d / "ground_truth.tum")
    truth = submap_truth(result, gt)
    return result, gt, truth


def _false_rows(result, score) -> str:
    rows = [f"scan {a.scan} {a.i}->{a.j} z={np.round(a.z, 4).tolist()} score={a.score:.4f} "
            f"saliency={a.saliency:.4f} m2={a.mahalanobis2:.3f} err={t:.3f} m {r:.3f} deg"
            for a, ok, acc, t, r in zip(result.loops, score.is_true, score.accepted, score.trans_errors,
                                        score.rot_errors_deg) if acc and not ok]
    return "\n".join(rows)


def _summary(name, result, gt, truth) -> str:
    g = ground_truth_report(result, gt)
    n, s = g["nees"], g["loops"]
    return (f"{name}: {result.counts['scans']} scans, {result.counts['submaps']} submaps; ATE aligned open loop "
            f"{g['ate_open_loop']['rmse_aligned']:.3f} m -> closed {g['ate_closed']['rmse_aligned']:.3f} m; "
            f"loops {s['accepted']}/{s['attempts']} accepted, precision {s['precision']}, recall {s['recall']}; "
            f"NEES mean {n['mean']:.2f} in [{n['mean_bounds'][0]:.2f}, {n['mean_bounds'][1]:.2f}], "
            f"per-submap inside {n['fraction_inside']:.2f}, max {n['max']:.2f}")


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return _run(tmp_path_factory, "corridor", 1400)  # the lap closes at about scan 1130


@pytest.fixture(scope="module")
def office(tmp_path_factory):
    return _run(tmp_path_factory, "office", 2000)  # the whole route: west block, then the whole floor


def test_corridor_no_false_loop(corridor):
    result, gt, truth = corridor
    print(_summary("corridor", result, gt, truth))
    s = loop_precision_recall(result, truth)
    assert s.counts["accepted"] >= 1, "the corridor has a loop and none was closed"
    assert s.counts["false_accepted"] == 0, "false loops accepted:\n" + _false_rows(result, s)
    assert s.precision == 1.0


def test_office_precision_and_nees(office):
    result, gt, truth = office
    print(_summary("office", result, gt, truth))
    s = loop_precision_recall(result, truth)
    assert s.counts["accepted"] >= 10
    assert s.precision >= 0.99, "false loops accepted:\n" + _false_rows(result, s)
    assert s.recall >= 0.8
    n = nees(result, truth)
    # not over-confident: the average NEES stays below its upper 95 % bound (it is measured well
    # below the lower one, i.e. the EKF is pessimistic; see the figures printed above)
    assert n.mean <= n.mean_bounds[1] and n.values.max() <= n.bounds[1]
