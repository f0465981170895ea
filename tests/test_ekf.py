"""EKF over submap poses: augmentation Jacobians, gated relative updates."""

from pathlib import Path

import numpy as np
import pytest

from conftest import run_without_jit
from hslam import se2
from hslam.estimation.ekf import SubmapEKF, _gain_terms
from hslam.runner.checkpoint import Fields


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
    assert ekf.update_relative(i, j, z, R, iterations=1).accepted  # one linearisation: the plain EKF
    np.testing.assert_allclose(ekf.x, dense.x[:, 0], atol=1e-12)
    np.testing.assert_allclose(ekf.P, 0.5 * (dense.P + dense.P.T), atol=1e-12)


def _joseph_numpy(P, KPHt, KSKt):
    """The covariance update as whole-matrix NumPy operations (the reference of ``_joseph_fused``)."""
    P -= KPHt
    P -= KPHt.T
    P += KSKt
    P += P.T.copy()
    P *= 0.5


@pytest.mark.parametrize("n, capacity", [(3, 3), (63, 63), (130, 200), (257, 300)])
def test_fused_covariance_update_equals_the_numpy_sequence(n, capacity):
    from hslam.estimation.ekf import _joseph_fused

    rng = np.random.default_rng(n)
    A = rng.normal(size=(capacity, capacity))
    big = A @ A.T + np.eye(capacity)
    ref = big.copy()
    PHt, K = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 1e-2
    S = np.diag(rng.uniform(0.5, 2.0, 3))
    _joseph_fused(big[:n, :n], K, PHt, K @ S)  # a view with the spare capacity's row stride, as in the filter
    _joseph_numpy(ref[:n, :n], K @ PHt.T, (K @ S) @ K.T)
    np.testing.assert_allclose(big, ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())  # BLAS sums in its own order
    assert np.array_equal(big, big.T) and np.array_equal(big[n:], ref[n:]) and np.array_equal(big[:, n:], ref[:, n:])


def test_fused_covariance_update_without_jit():
    code = ("import numpy as np\n"
            "from hslam.estimation import ekf\n"
            "from tests.test_ekf import _joseph_numpy\n"
            "assert not hasattr(ekf._joseph_fused, 'py_func'), 'jit active'\n"
            "rng = np.random.default_rng(0); A = rng.normal(size=(20, 20)); P = A @ A.T; Q = P.copy()\n"
            "K, H = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))\n"
            "ekf._joseph_fused(P, K, H, K, 8); _joseph_numpy(Q, K @ H.T, K @ K.T)\n"
            "assert np.allclose(P, Q, rtol=1e-12, atol=1e-12), 'mismatch'\n")
    run_without_jit(code)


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


def _loop_with_heading_error(deg: float) -> tuple[SubmapEKF, np.ndarray, np.ndarray]:
    """Submap 1 at the origin with an uncertain heading (20 deg), submap 2 10 m ahead with an
    uncertain position, and a tight measurement of submap 2 in submap 1's frame as seen from a
    heading ``deg`` off: ``z = R(-theta_1) (t_2 - t_1)`` is nonlinear in ``theta_1``."""
    ekf = SubmapEKF()
    ekf.add_submap(0, [0.0, 0.0, 0.0], np.diag([1e-3, 1e-3, np.radians(20.0)]) ** 2)
    ekf.add_submap(0, [10.0, 0.0, 0.0], np.diag([2.0, 2.0, np.radians(20.0)]) ** 2)
    true_1 = np.array([0.0, 0.0, np.radians(deg)])
    z = se2.between(true_1, ekf.pose(2))
    return ekf, z, np.diag([1e-3, 1e-3, 1e-4]) ** 2


def test_iterated_update_fits_a_large_correction_better_than_one_linearisation():
    # the posterior's predicted relative pose should reproduce a tight measurement; one linearised
    # update leaves a residual from the linearisation of the rotation, the IEKF does not
    residual = {}
    for it in (1, 10):
        ekf, z, R = _loop_with_heading_error(15.0)
        assert ekf.update_relative(1, 2, z, R, iterations=it, probability=1 - 1e-12).accepted
        d = ekf.predict_relative(1, 2)[0] - z
        residual[it] = float(np.hypot(d[0], d[1]))
    assert residual[10] < 0.2 * residual[1] and residual[10] < 0.01, residual


def test_small_corrections_converge_to_the_plain_update():
    ekf1, z, R = _loop_with_heading_error(0.01)
    ekf2, _, _ = _loop_with_heading_error(0.01)
    ekf1.update_relative(1, 2, z, R, iterations=1)
    ekf2.update_relative(1, 2, z, R)
    np.testing.assert_allclose(ekf1.x, ekf2.x, atol=1e-5)


def test_an_update_that_breaks_an_earlier_measurement_leaves_the_state_unchanged():
    ekf, z, R = _loop_with_heading_error(5.0)
    # an earlier, tight measurement that agrees with the prior: the 5 deg correction pulls it out of its gate
    earlier = (np.array([1]), np.array([2]), ekf.predict_relative(1, 2)[0][None], (np.eye(3) * 1e-6)[None])
    x, P = ekf.x, ekf.P
    g = ekf.update_relative(1, 2, z, R, probability=1 - 1e-12, keep=earlier)
    assert not g.accepted and g.broken == 1
    np.testing.assert_array_equal(ekf.x, x)
    np.testing.assert_array_equal(ekf.P, P)
    # the check on the posterior's blocks is the gate at the posterior the update writes
    g = ekf.update_relative(1, 2, z, R, probability=1 - 1e-12)
    assert g.accepted and not np.allclose(ekf.x, x)
    assert not ekf.gate_many(*earlier, probability=1 - 1e-12)[0]


def _random_chain(seed: int, n: int) -> tuple[np.random.Generator, SubmapEKF]:
    """An EKF over ``n + 1`` submaps chained by random steps and covariances, and the generator after it."""
    rng = np.random.default_rng(seed)
    ekf = SubmapEKF()
    for k in range(n):
        ekf.add_submap(k, rng.normal(size=3) * [3, 3, 0.5], np.diag(rng.uniform(0.01, 0.3, 3)) ** 2)
    return rng, ekf


def test_the_posterior_preview_equals_the_written_posterior():
    rng, ekf = _random_chain(5, 8)
    i, j = rng.integers(0, 4, 30), rng.integers(4, 9, 30)
    loop = se2.compose(ekf.predict_relative(2, 7)[0], [0.3, -0.2, 0.05])
    blocks, hx = ekf._linearise(ekf._x, 2, 7)
    U, S = _gain_terms(ekf._P[:ekf._n, :ekf._n], blocks, np.eye(3) * 1e-3)
    y = (loop - hx[:, 0])
    y[2] = se2.wrap(y[2])
    xp = ekf._x[:, 0].copy()
    xp[:ekf._n] += U @ np.linalg.solve(S, y)
    zp, Sp = ekf._predict_pairs(i, j, x=xp, minus=(U, np.linalg.inv(S)))
    ekf.update_relative(2, 7, loop, np.eye(3) * 1e-3, iterations=1, probability=1 - 1e-12)
    zw, Sw = ekf._predict_pairs(i, j)
    np.testing.assert_allclose(zp, zw, atol=1e-9)
    np.testing.assert_allclose(Sp, Sw, atol=1e-9)


def test_gate_many_equals_gate_one_by_one():
    rng, ekf = _random_chain(3, 10)
    i, j = rng.integers(0, 5, 40), rng.integers(5, 11, 40)
    z = np.array([se2.compose(ekf.predict_relative(a, b)[0], rng.normal(size=3) * [2.0, 2.0, 0.5])
                  for a, b in zip(i, j)])
    R = np.repeat(np.eye(3)[None] * 1e-2, 40, axis=0)
    many = ekf.gate_many(i, j, z, R)
    one = np.array([ekf.gate(a, b, zz, rr).accepted for a, b, zz, rr in zip(i, j, z, R)])
    np.testing.assert_array_equal(many, one)
    assert 0 < many.sum() < many.size  # both outcomes are exercised


def test_a_restored_filter_goes_on_as_the_original():
    rng, ekf = _random_chain(6, 4)  # 5 submaps in a capacity of 16: spare state is saved too
    state = ekf.to_state()
    assert sorted(state) == ["P", "journal", "n", "start", "x"] and state["x"].shape == (48, 1)
    assert state["P"].shape == (48, 48) and len(state["journal"]["kind"]) == 4  # the chain's four augmentations
    back = SubmapEKF()
    back.restore(Fields(state, Path("checkpoint")))
    for f in (ekf, back):  # the same steps, past the capacity, and a loop
        steps = np.random.default_rng(7)
        for k in range(4, 20):
            f.add_submap(k, steps.normal(size=3) * [3, 3, 0.5], np.diag(steps.uniform(0.01, 0.3, 3)) ** 2)
        z = se2.compose(f.predict_relative(3, 20)[0], [0.2, -0.1, 0.03])
        assert f.update_relative(3, 20, z, np.eye(3) * 1e-3).accepted
    assert back.covariance_nbytes == ekf.covariance_nbytes
    np.testing.assert_array_equal(back.x, ekf.x)
    np.testing.assert_array_equal(back.P, ekf.P)


def test_a_loop_taken_out_leaves_the_filter_that_never_had_it():
    """``without`` replays the journal without the loops named: the same filter, to rounding, as one
    that was never given them; the other entries keep their numbers, and only loops can go."""
    rng, ekf = _random_chain(8, 6)
    twin = SubmapEKF()
    for kind, a, _, v, R, _ in ekf._journal:
        twin.add_submap(a, v, R)
    loops = [(0, 4, [0.2, -0.1, 0.02]), (1, 6, [-0.3, 0.2, -0.04]), (2, 5, [0.1, 0.1, 0.01])]
    entries = []
    for n, (i, j, e) in enumerate(loops):
        z = se2.compose(ekf.predict_relative(i, j)[0], e)
        g = ekf.update_relative(i, j, z, np.eye(3) * 1e-2)
        assert g.accepted and g.entry == 6 + n
        entries.append(g.entry)
        if n != 1:
            twin.update_relative(i, j, z, np.eye(3) * 1e-2)
    out = ekf.without([entries[1]])
    np.testing.assert_allclose(out.x, twin.x, atol=1e-9)
    np.testing.assert_allclose(out.P, twin.P, atol=1e-12)
    assert [e[5] for e in out._journal] == [True] * 7 + [False, True]
    np.testing.assert_array_equal(ekf.without([]).x, ekf.x)  # the replay itself changes nothing
    with pytest.raises(ValueError, match="not loop entries"):
        ekf.without([2])
    # a checkpoint keeps the journal: the restored filter takes the loop out the same way
    back = SubmapEKF()
    back.restore(Fields(ekf.to_state(), Path("checkpoint")))
    np.testing.assert_array_equal(back.without([entries[1]]).x, out.x)
    ekf.adopt(out)
    np.testing.assert_array_equal(ekf.x, out.x)
