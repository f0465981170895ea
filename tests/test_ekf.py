"""EKF over submap poses: augmentation Jacobians, gated relative updates."""

import numpy as np
import pytest

from hslam import se2
from hslam.estimation.ekf import SubmapEKF


def _numeric_jac(f, x, eps=1e-6):
    y0 = f(x)
    J = np.zeros((y0.size, x.size))
    for k in range(x.size):
        dx = np.zeros_like(x)
        dx[k] = eps
        d = f(x + dx) - f(x - dx)
        d[2] = se2.wrap(d[2])
        J[:, k] = d / (2 * eps)
    return J


def test_compose_and_between_jacobians_match_numeric():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.normal(size=3) * [5, 5, 2]
        b = rng.normal(size=3) * [5, 5, 2]
        ja, jb = se2.compose_jacobians(a, b)
        np.testing.assert_allclose(ja, _numeric_jac(lambda v: se2.compose(v, b), a), atol=1e-6)
        np.testing.assert_allclose(jb, _numeric_jac(lambda v: se2.compose(a, v), b), atol=1e-6)
        ja, jb = se2.between_jacobians(a, b)
        np.testing.assert_allclose(ja, _numeric_jac(lambda v: se2.between(v, b), a), atol=1e-6)
        np.testing.assert_allclose(jb, _numeric_jac(lambda v: se2.between(a, v), b), atol=1e-6)


def test_augmentation_propagates_covariance_like_monte_carlo():
    rng = np.random.default_rng(1)
    R = np.diag([0.05, 0.02, 0.01]) ** 2
    steps = [np.array([2.0, 0.1, 0.3]), np.array([1.5, -0.2, -0.5]), np.array([3.0, 0.0, 0.2])]
    ekf = SubmapEKF(origin_sigma=(1e-9, 1e-9, 1e-9))
    for k, r in enumerate(steps):
        ekf.add_submap(k, r, R)
    samples = []
    L = np.linalg.cholesky(R)
    for _ in range(20000):
        m = np.zeros(3)
        for r in steps:
            m = se2.compose(m, r + L @ rng.normal(size=3))
        samples.append(m)
    samples = np.array(samples)
    np.testing.assert_allclose(ekf.pose(3), se2.compose(se2.compose(se2.compose(np.zeros(3), steps[0]), steps[1]), steps[2]))
    np.testing.assert_allclose(ekf.covariance(3), np.cov(samples.T), rtol=0.15, atol=2e-5)


def test_loop_update_moves_all_submaps_and_gate_rejects_outliers():
    R = np.diag([0.02, 0.02, 0.005]) ** 2
    truth = [np.zeros(3)]
    ekf = SubmapEKF()
    drift = np.array([0.0, 0.0, 0.01])  # odometry turns a little too much each step
    square = [np.array([10.0, 0.0, np.pi / 2])] * 4
    for k, r in enumerate(square):
        truth.append(se2.compose(truth[-1], r))
        ekf.add_submap(k, r + drift, R)
    before = ekf.poses()
    bad = ekf.update_relative(0, 4, np.array([5.0, 5.0, 1.0]), np.diag([0.01, 0.01, 0.001]) ** 2)
    assert not bad.accepted
    np.testing.assert_array_equal(ekf.poses(), before)
    z = se2.between(truth[0], truth[4])
    g = ekf.update_relative(0, 4, z, np.diag([0.01, 0.01, 0.001]) ** 2)
    assert g.accepted
    err_before = np.linalg.norm(before[4, :2] - truth[4][:2])
    err_after = np.linalg.norm(ekf.pose(4)[:2] - truth[4][:2])
    assert err_after < 0.2 * err_before
    moved = np.abs(ekf.poses()[1:4] - before[1:4]).sum(axis=1)
    assert np.all(moved > 1e-3), moved  # every intermediate submap follows the loop
    P = ekf.P
    assert np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)


def test_angle_residual_is_wrapped_across_pi():
    ekf = SubmapEKF()
    ekf.add_submap(0, np.array([1.0, 0.0, np.pi - 0.01]), np.diag([0.01, 0.01, 0.02]) ** 2)
    g = ekf.update_relative(0, 1, np.array([1.0, 0.0, -np.pi + 0.01]), np.diag([0.01, 0.01, 0.02]) ** 2)
    assert g.accepted
    assert abs(g.innovation[2] - 0.02) < 1e-9
    assert abs(se2.wrap(ekf.pose(1)[2] - (np.pi - 0.0)) ) < 0.02


def test_block_update_equals_filterpys_dense_joseph_update():
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(4)
    ekf = SubmapEKF()
    for k in range(6):
        ekf.add_submap(k, rng.normal(size=3) * [3, 3, 0.5], np.diag(rng.uniform(0.01, 0.1, 3)) ** 2)
    i, j = 1, 5
    z = se2.compose(ekf.predict_relative(i, j)[0], [0.05, -0.03, 0.01])
    R = np.diag([0.02, 0.02, 0.005]) ** 2
    dense = ExtendedKalmanFilter(dim_x=ekf.x.size, dim_z=3)
    dense.x, dense.P = ekf.x.reshape(-1, 1), ekf.P
    Ji, Jj = se2.between_jacobians(ekf.pose(i), ekf.pose(j))
    H = np.zeros((3, ekf.x.size))
    H[:, 3 * i:3 * i + 3], H[:, 3 * j:3 * j + 3] = Ji, Jj
    dense.update(z.reshape(3, 1), HJacobian=lambda x: H,
                 Hx=lambda x: se2.between(x[3 * i:3 * i + 3, 0], x[3 * j:3 * j + 3, 0]).reshape(3, 1), R=R)
    assert ekf.update_relative(i, j, z, R).accepted
    np.testing.assert_allclose(ekf.x, dense.x[:, 0], atol=1e-12)
    np.testing.assert_allclose(ekf.P, 0.5 * (dense.P + dense.P.T), atol=1e-12)


def test_vectorised_relative_prediction_equals_the_single_one():
    rng = np.random.default_rng(9)
    ekf = SubmapEKF(capacity=2)
    for k in range(7):
        ekf.add_submap(k, rng.normal(size=3) * [3, 3, 1.0], np.diag(rng.uniform(0.01, 0.1, 3)) ** 2)
    ekf.update_relative(0, 6, se2.compose(ekf.predict_relative(0, 6)[0], [0.1, 0.0, 0.02]), np.eye(3) * 1e-2)
    z, S = ekf.predict_relative_many([0, 2, 3, 5], 7)
    for row, i in enumerate([0, 2, 3, 5]):
        z1, S1 = ekf.predict_relative(i, 7)
        np.testing.assert_allclose(z[row], z1, atol=1e-12)
        np.testing.assert_allclose(S[row], S1, atol=1e-12)
