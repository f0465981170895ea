"""Relations metric (Kuemmerle et al. 2009), ATE and RPE on planted errors."""

from __future__ import annotations

import numpy as np
import pytest

from hslam import se2
from hslam.eval.metrics import align_se2, ate, nearest_index, pair_relations, relations_error, rpe
from hslam.types import Relations, Trajectory


def _path(n=400, seed=0):
    """A wandering ground-truth path, one pose every ~0.2 s, stamps like a real log's."""
    rng = np.random.default_rng(seed)
    stamps = 1134864645.0 + np.cumsum(rng.uniform(0.15, 0.25, n))
    steps = np.column_stack([rng.uniform(0.0, 0.3, n), rng.normal(0, 0.02, n), rng.normal(0, 0.1, n)])
    poses = [np.array([3.0, -2.0, 0.5])]
    for s in steps[1:]:
        poses.append(se2.compose(poses[-1], s))
    return Trajectory(stamps, np.array(poses))


def _relations(gt, pairs, decimals=5):
    i, j = np.array(pairs).T
    return Relations(t1=np.round(gt.stamps[i], decimals), t2=np.round(gt.stamps[j], decimals),
                     delta=se2.between(gt.poses[i], gt.poses[j]))


def _random_pairs(n, k, seed=1):
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n - 1, k)
    return list(zip(i, np.minimum(i + rng.integers(1, 40, k), n - 1)))


def test_nearest_index_matches_brute_force():
    rng = np.random.default_rng(3)
    stamps = rng.uniform(0, 100, 300)  # unsorted on purpose
    query = rng.uniform(-5, 105, 1000)
    idx, ok = nearest_index(stamps, query, tolerance=0.2)
    d = np.abs(stamps[None, :] - query[:, None])
    np.testing.assert_allclose(np.abs(stamps[idx] - query), d.min(axis=1))
    np.testing.assert_array_equal(ok, d.min(axis=1) <= 0.2)
    idx1, ok1 = nearest_index(np.array([5.0]), [4.95, 5.2], 0.1)
    np.testing.assert_array_equal(idx1, [0, 0])
    np.testing.assert_array_equal(ok1, [True, False])


def test_ground_truth_against_itself_is_zero():
    gt = _path()
    rel = _relations(gt, _random_pairs(len(gt), 500))
    r = relations_error(gt, rel)
    assert (r.n, r.missing) == (500, 0)
    assert r.trans_abs_mean < 1e-4 and r.rot_abs_mean_deg < 1e-9  # stamps rounded to 5 decimals still match
    assert ate(gt, gt, align=True).rmse < 1e-9 and ate(gt, gt, align=False).rmse == 0.0
    p = rpe(gt, gt, delta_m=2.0)
    assert p.n > 300 and p.trans_rmse < 1e-12 and p.rot_rmse_deg < 1e-9


def test_one_perturbed_relation_gives_its_error():
    gt = _path()
    rel = _relations(gt, _random_pairs(len(gt), 100))
    bad = rel.delta.copy()
    bad[7] += [0.3, -0.4, 0.0]
    bad[7, 2] = se2.wrap(bad[7, 2] + np.radians(6.0))
    r = relations_error(gt, Relations(rel.t1, rel.t2, bad))
    assert r.trans_errors[7] == pytest.approx(0.5, abs=1e-9)
    assert r.rot_errors_deg[7] == pytest.approx(6.0, abs=1e-9)
    assert r.trans_abs_mean == pytest.approx(0.5 / 100, abs=1e-9)
    assert r.rot_abs_mean_deg == pytest.approx(6.0 / 100, abs=1e-9)
    assert r.trans_sq_mean == pytest.approx(0.25 / 100, abs=1e-9)
    assert r.rot_sq_mean_deg2 == pytest.approx(36.0 / 100, abs=1e-9)
    assert r.trans_abs_std == pytest.approx(np.std([0.5] + [0.0] * 99), abs=1e-9)
    assert r.rot_sq_std_deg2 == pytest.approx(np.std([36.0] + [0.0] * 99), abs=1e-9)


def test_rotational_error_is_wrapped():
    traj = Trajectory(np.array([0.0, 1.0]), np.array([[0, 0, 0.0], [1, 0, np.pi - 0.01]]))
    rel = Relations(np.array([0.0]), np.array([1.0]), np.array([[1.0, 0.0, -np.pi + 0.01]]))
    assert relations_error(traj, rel).rot_errors_deg[0] == pytest.approx(np.degrees(0.02))


def test_missing_and_tolerance_and_max_span():
    path = _path()
    gt = Trajectory(path.stamps[0] + 0.3 * np.arange(len(path)), path.poses)  # poses 0.3 s apart
    rel = _relations(gt, [(0, 1), (10, 20), (30, 200)])
    shifted = Relations(rel.t1 + np.array([0.0, 0.09, 0.0]), rel.t2 + np.array([0.12, 0.0, 0.0]), rel.delta)
    r = relations_error(gt, shifted, tolerance=0.1)
    assert (r.n, r.missing) == (2, 1)  # the first's t2 is 0.12 s from any pose
    assert relations_error(gt, shifted, tolerance=0.13).n == 3
    span = gt.stamps[20] - gt.stamps[10] + 1e-3
    assert relations_error(gt, rel, max_span=span).n == 2  # the (30, 200) relation spans 51 s
    r0 = relations_error(gt, Relations(rel.t1 + 100.0, rel.t2 + 100.0, rel.delta))
    assert (r0.n, r0.missing) == (0, 3) and np.isnan(r0.trans_abs_mean)
    assert set(r.to_json()) >= {"trans_abs_mean", "trans_abs_std", "rot_abs_mean_deg", "rot_abs_std_deg",
                                "trans_sq_mean", "trans_sq_std", "rot_sq_mean_deg2", "rot_sq_std_deg2", "n", "missing"}


def test_align_se2_recovers_planted_motion():
    rng = np.random.default_rng(5)
    src = rng.uniform(-20, 20, (200, 2))
    T = np.array([4.0, -7.5, 2.4])
    dst = se2.transform_points(T, src) + rng.normal(0, 0.01, src.shape)
    np.testing.assert_allclose(align_se2(src, dst), T, atol=5e-3)


def test_ate_offset_and_rotation():
    gt = _path()
    T = np.array([1.5, -2.0, 0.3])
    est = Trajectory(gt.stamps + 0.01, se2.compose(T, gt.poses))  # same path, another frame, stamps jittered
    a = ate(est, gt, align=True)
    assert a.n == len(gt) and a.rmse < 1e-9
    np.testing.assert_allclose(a.T_gt_est, se2.inverse(T), atol=1e-9)
    expected = np.hypot(*(se2.transform_points(T, gt.poses[:, :2]) - gt.poses[:, :2]).T)
    u = ate(est, gt, align=False)
    np.testing.assert_allclose(u.errors, expected, atol=1e-12)
    assert u.rmse == pytest.approx(np.sqrt(np.mean(expected**2)))
    shift = Trajectory(gt.stamps, gt.poses + [0.3, 0.4, 0.0])
    assert ate(shift, gt, align=False).rmse == pytest.approx(0.5)
    assert ate(shift, gt, align=True).rmse < 1e-9


def test_ate_needs_associated_poses():
    gt = _path(n=20)
    with pytest.raises(ValueError, match="no estimated pose"):
        ate(Trajectory(gt.stamps + 50.0, gt.poses), gt)


def test_rpe_planted_scale_error():
    n = 201
    stamps = np.arange(n) * 0.1
    gt = Trajectory(stamps, np.column_stack([np.arange(n) * 0.1, np.zeros(n), np.zeros(n)]))
    est = Trajectory(stamps, np.column_stack([np.arange(n) * 0.11, np.zeros(n), np.zeros(n)]))
    r = rpe(est, gt, delta_m=1.0)
    assert r.n == n - 10
    np.testing.assert_allclose(r.trans_errors, 0.1, atol=1e-9)  # 10 % too long over every 1 m
    assert r.trans_rmse == pytest.approx(0.1) and r.rot_mean_deg == 0.0
    moved = Trajectory(stamps, se2.compose([5.0, 1.0, 1.0], est.poses))
    assert rpe(moved, gt, 1.0).trans_rmse == pytest.approx(0.1)  # RPE ignores the global frame
    with pytest.raises(ValueError):
        rpe(est, gt, 0.0)


def test_pair_relations_keeps_spans_and_pairs_the_nearest_poses():
    gt = _path()
    rel = _relations(gt, _random_pairs(len(gt), 200))
    span = rel.t2 - rel.t1
    shift = np.where(np.arange(len(rel)) % 5 == 0, 1e4, 0.0)  # 1 in 5 long after the trajectory: unmatched
    far = Relations(rel.t1 + shift, rel.t2 + shift, rel.delta)
    kept, ok, est = pair_relations(gt, far, tolerance=0.1, max_span=3.0)
    assert len(kept) == int((np.abs(far.t2 - far.t1) <= 3.0).sum()) < len(rel)
    assert est.shape == (ok.sum(), 3) and 0 < ok.sum() < len(kept)
    np.testing.assert_allclose(est, kept.delta[ok], atol=1e-9)  # the planted relations are exact
    kept, ok, _ = pair_relations(gt, rel)
    assert kept is rel and ok.all() and span.max() > 3.0
