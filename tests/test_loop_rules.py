"""The loop closer's acceptance rules, on a stub matcher: what score a match needs in a narrow and in a
wide search window, and which returns go into the query cloud."""

from __future__ import annotations

import numpy as np
import pytest

from hslam.estimation.ekf import SubmapEKF
from hslam.estimation.loops import LoopCloser, LoopConfig, query_cloud
from hslam.mapping.grid import GridConfig
from hslam.mapping.store import SubmapStore
from hslam.matching.branch_bound import SearchResult
from hslam.matching.search import MatcherConfig
from hslam.preprocess import PreprocessConfig


class _Stub:
    """A branch-and-bound matcher that finds the robot where the chain says, with a given score."""

    def __init__(self, score: float, pose):
        self.score, self.pose = score, np.asarray(pose, float)

    def match(self, cloud, prior, window=None, min_score=0.0):
        return SearchResult(self.pose, self.score, 0.0, np.diag([1e-4, 1e-4, 1e-5]), cloud.shape[0])


def _closer_and_ekf():
    cfg = LoopConfig()
    closer = LoopCloser(cfg, MatcherConfig(), PreprocessConfig(), SubmapStore(GridConfig(), budget_mb=1.0))
    ekf = SubmapEKF()
    for k in range(3):
        ekf.add_submap(k, np.array([5.0, 0.0, 0.0]), np.diag([0.05, 0.05, 0.01]) ** 2)
    return cfg, closer, ekf


def _verify(closer, ekf, score: float, window):
    T_j_laser = np.array([1.0, 0.0, 0.0])
    T_i_laser = np.array([16.0, 0.0, 0.0])  # submap 3 is 15 m on from submap 0: what the chain predicts
    closer._matcher = lambda i: _Stub(score, T_i_laser)
    return closer._verify(0, 0, 3, T_i_laser, window, np.zeros((50, 2)), T_j_laser, ekf, np.zeros((3, 3)), None, 0.0)


@pytest.mark.parametrize("score", [0.45, 0.5])
def test_a_narrow_window_match_between_the_two_thresholds_is_applied(score):
    cfg, closer, ekf = _closer_and_ekf()
    assert cfg.min_score < score < cfg.min_score_wide
    a = _verify(closer, ekf, score, (cfg.min_window_xy, cfg.min_window_xy, np.radians(cfg.min_window_deg)))
    assert a.reason == "accepted" and a.accepted


def _confirm(closer, ekf, score: float, path: float):
    """Verify closer's pending match on submap 0 again, narrowly, with a new cloud after ``path`` metres."""
    T_j_laser = np.array([1.0, 0.0, 0.0])
    pending = closer._pending[0]
    T_i_laser, window = closer._hypothesis(pending, 3, T_j_laser, ekf)
    closer._matcher = lambda i: _Stub(score, T_i_laser)
    return closer._verify(0, 0, 3, T_i_laser, window, np.zeros((50, 2)), T_j_laser, ekf, np.zeros((3, 3)),
                          pending, path)


WIDE = [(3.0, 3.0, np.radians(5.0)), (0.5, 0.5, np.radians(30.0))]


@pytest.mark.parametrize("wide", WIDE)
def test_a_strong_wide_window_match_is_applied_after_one_confirmation(wide):
    cfg, closer, ekf = _closer_and_ekf()
    assert _verify(closer, ekf, cfg.min_score_wide + 0.05, wide).reason == "pending"
    a = _confirm(closer, ekf, cfg.min_score + 0.05, 2.0)
    assert a.reason == "accepted" and a.accepted and not closer._pending


@pytest.mark.parametrize("wide", WIDE)
def test_a_weaker_wide_window_match_waits_for_more_confirmations(wide):
    cfg, closer, ekf = _closer_and_ekf()
    assert cfg.wide_confirmations == 2
    assert _verify(closer, ekf, 0.5, wide).reason == "pending"  # between min_score and min_score_wide
    a = _confirm(closer, ekf, 0.45, 2.0)
    assert a.reason == "pending" and not a.accepted and closer._pending[0].left == 1
    a = _confirm(closer, ekf, 0.45, 4.0)
    assert a.reason == "accepted" and a.accepted and not closer._pending


@pytest.mark.parametrize("wide", WIDE)
def test_a_wide_window_match_below_min_score_is_refused(wide):
    cfg, closer, ekf = _closer_and_ekf()
    a = _verify(closer, ekf, cfg.min_score - 0.05, wide)
    assert a.reason == "low score" and not a.accepted and not closer._pending


def test_a_confirmation_below_min_score_does_not_confirm():
    cfg, closer, ekf = _closer_and_ekf()
    assert _verify(closer, ekf, 0.5, WIDE[0]).reason == "pending"
    a = _confirm(closer, ekf, cfg.min_score - 0.05, 2.0)
    assert a.reason == "low score" and not a.accepted


def test_a_narrow_window_match_below_min_score_is_refused():
    cfg, closer, ekf = _closer_and_ekf()
    a = _verify(closer, ekf, cfg.min_score - 0.05, (0.5, 0.5, np.radians(5.0)))
    assert a.reason == "low score" and not a.accepted


def test_the_query_cloud_keeps_only_returns_within_the_range():
    cfg = LoopConfig(cloud_subsample=0.0)
    hits = np.array([[1.0, 0.0], [19.0, 0.0], [0.0, -21.0], [30.0, 30.0]])
    recent = [(np.zeros(3), hits), (np.array([1.0, 0.0, 0.0]), np.array([[18.5, 0.0]]))]
    T_now = np.array([1.0, 0.0, 0.0])  # the second scan is the current one
    near = query_cloud(recent, T_now, cfg, max_range=20.0)
    # in the current frame: (0, 0), (18, 0), (-1, -21) -> 21.02 m, (29, 30), (18.5, 0)
    np.testing.assert_allclose(np.sort(near[:, 0]), [0.0, 18.0, 18.5])
    assert len(query_cloud(recent, T_now, cfg)) == 5  # no range: every point


def _offset_match(closer, ekf, i: int, offset: float, path: float):
    """A narrow-window match of submap ``i`` that finds the robot (1 m into submap 3) ``offset`` metres
    farther along x than the chain predicts, with a cloud taken after ``path`` metres."""
    cfg = closer.cfg
    T_j_laser = np.array([1.0, 0.0, 0.0])
    predicted = ekf.predict_relative(i, 3)[0] + T_j_laser  # the chain runs along x: no rotation
    closer._matcher = lambda k: _Stub(0.6, predicted + [offset, 0.0, 0.0])
    window = (cfg.min_window_xy, cfg.min_window_xy, np.radians(cfg.min_window_deg))
    return closer._verify(int(10 * path), i, 3, predicted, window, np.zeros((50, 2)), T_j_laser, ekf,
                          np.zeros((3, 3)), None, path)


def test_a_gated_match_is_applied_when_an_independent_cloud_agrees_with_it():
    """Two query clouds, cloud_path apart, that put the robot at the same place 0.45 m from where the
    filter predicts it (submaps 0 and 1 seeing it): the filter is wrong, and both are applied."""
    cfg, closer, ekf = _closer_and_ekf()
    assert _offset_match(closer, ekf, 0, 0.45, 0.0).reason == "gate"
    assert _offset_match(closer, ekf, 1, 0.45, 0.5 * cfg.cloud_path).reason == "gate"  # the same cloud, mostly
    a = _offset_match(closer, ekf, 1, 0.45, 1.5 * cfg.cloud_path)
    assert a.reason == "accepted" and a.accepted
    assert [b.reason for b in closer.attempts] == ["joint"] and closer.attempts[0].i == 0
    assert len(closer._applied) == 2 and closer._joined == [closer._applied[0][:4]]  # the earlier one, then this
    assert ekf.predict_relative(0, 3)[0][0] == pytest.approx(15.45, abs=0.05)


def test_gated_matches_that_disagree_or_are_stale_stay_refused():
    cfg, closer, ekf = _closer_and_ekf()
    assert _offset_match(closer, ekf, 0, 0.5, 0.0).reason == "gate"
    assert _offset_match(closer, ekf, 1, -0.5, 1.5 * cfg.cloud_path).reason == "gate"  # elsewhere
    late = (cfg.confirm_within + 1) * cfg.cloud_path
    assert _offset_match(closer, ekf, 1, 0.5, late).reason == "gate"  # the first is too old by then
    assert not closer.attempts and not closer._applied
    assert ekf.predict_relative(0, 3)[0][0] == pytest.approx(15.0, abs=1e-9)


def _match_at(closer, ekf, i: int, x: float, path: float, window=None, drift: float = 0.0):
    """A match of submap ``i`` that finds the robot (in submap 3, 1 m in) at world x ``x``: the chain's
    submaps sit 5 m apart along x, so submap ``i`` sees it at ``x - 5 i``; ``drift``: the std (m, rad) of
    the submaps' internal drift that its covariance carries."""
    cfg = closer.cfg
    T_j_laser = np.array([1.0, 0.0, 0.0])
    found = np.array([x - 5.0 * i, 0.0, 0.0])
    closer._matcher = lambda k: _Stub(0.6, found)
    window = window or (cfg.min_window_xy, cfg.min_window_xy, np.radians(cfg.min_window_deg))
    return closer._verify(int(10 * path), i, 3, found, window, np.zeros((50, 2)), T_j_laser, ekf,
                          np.eye(3) * drift ** 2, None, path)


def test_a_loop_that_two_independent_clouds_contradict_is_taken_out():
    """A wrong loop (submap 0 puts the robot 0.5 m too far; its covariance, with the submaps' drift, still
    admits it) is accepted; two clouds cloud_path apart then agree on the true place and are refused for
    breaking it: the wrong one goes, the two are applied, and the filter is what it would be had the
    wrong one never been applied."""
    cfg, closer, ekf = _closer_and_ekf()
    wrong = _match_at(closer, ekf, 0, 16.5, 0.0, drift=0.1)
    assert wrong.reason == "accepted"
    closer.attempts.append(wrong)  # as step() records it
    assert ekf.predict_relative(0, 3)[0][0] > 15.2
    assert _match_at(closer, ekf, 0, 16.0, 1.0).reason == "inconsistent"
    assert [e.i for e in closer._conflicts] == [0]
    a = _match_at(closer, ekf, 0, 16.0, 1.0 + 1.5 * cfg.cloud_path)
    assert a.reason == "accepted" and a.accepted
    assert [(t.i, t.reason, t.accepted) for t in closer.attempts] == [(0, "retracted", False), (0, "joint", True)]
    assert [(i, j) for i, j, *_ in closer._applied] == [(0, 3), (0, 3)]
    (i, j, z), = closer.take_retracted()
    assert (i, j) == (0, 3) and z[0] == pytest.approx(15.5) and closer.take_retracted() == []
    assert [e[5] for e in ekf._journal] == [True, True, True, False, True, True]  # the 3 links, then the loops
    # the same filter as one that never saw the wrong loop
    _, _, fresh = _closer_and_ekf()
    for _, _, _, z, R, _ in ekf._journal[4:]:
        fresh.update_relative(0, 3, z, R, gated=False)
    np.testing.assert_allclose(ekf.poses(), fresh.poses(), atol=1e-12)
    np.testing.assert_allclose(ekf.P, fresh.P, atol=1e-12)
    assert ekf.predict_relative(0, 3)[0][0] == pytest.approx(15.0, abs=0.01)


def test_one_contradicting_cloud_or_two_that_disagree_leave_the_loop_in():
    cfg, closer, ekf = _closer_and_ekf()
    closer.attempts.append(_match_at(closer, ekf, 0, 16.5, 0.0, drift=0.1))  # as step() records it
    assert closer.attempts[0].reason == "accepted"
    before = ekf.poses()
    assert _match_at(closer, ekf, 0, 16.0, 1.0).reason == "inconsistent"
    assert _match_at(closer, ekf, 0, 15.8, 1.0 + 1.5 * cfg.cloud_path).reason == "gate"  # elsewhere
    late = 1.0 + (cfg.confirm_within + 1) * cfg.cloud_path
    assert _match_at(closer, ekf, 0, 16.0, late).reason == "inconsistent"  # the first is too old by then
    assert _match_at(closer, ekf, 0, 16.0, late + 0.5 * cfg.cloud_path).reason == "inconsistent"  # same cloud
    np.testing.assert_array_equal(ekf.poses(), before)
    assert [t.reason for t in closer.attempts] == ["accepted"] and closer.take_retracted() == []


@pytest.mark.parametrize("wide", [False, True])
@pytest.mark.parametrize("x, joins", [(15.5, True), (15.9, False)])
def test_gate_refused_matches_join_only_within_the_bound(wide, x, joins):
    """Two agreeing clouds 0.5 m from the prediction (squared Mahalanobis distance 29: 1.34 gate
    distances) are applied together, from narrow windows or confirming wide ones (lidar-only fr-clinic);
    0.9 m (95: 2.4 gate distances, beyond joint_sigma_ratio 1.5) are not, however many agree: a street
    of identical blocks aliases every cloud alike (sim city seed 9: 84 and 65)."""
    cfg, closer, ekf = _closer_and_ekf()
    reasons = []
    for k in range(3):
        path = 1.5 * cfg.cloud_path * k
        if wide:
            assert _match_at(closer, ekf, 0, x + 1.0, path, window=WIDE[0]).reason == "pending"
            a = _confirm(closer, ekf, 0.6, path + cfg.cloud_path)
        else:
            a = _match_at(closer, ekf, 0, x + 1.0, path)
        reasons.append(a.reason)
        if a.accepted:
            break
    assert reasons == (["gate", "accepted"] if joins else ["gate"] * 3)
    assert [t.reason for t in closer.attempts] == (["joint"] if joins else [])
    assert ekf.predict_relative(0, 3)[0][0] == pytest.approx(x if joins else 15.0, abs=0.05 if joins else 1e-9)


def test_a_checkpoint_keeps_the_conflicts_and_the_journal():
    """Interrupted between the two clouds that take a wrong loop out, a resumed closer takes it out too."""
    from pathlib import Path

    from hslam.runner.checkpoint import Fields
    cfg, closer, ekf = _closer_and_ekf()
    closer.attempts.append(_match_at(closer, ekf, 0, 16.5, 0.0, drift=0.1))
    assert _match_at(closer, ekf, 0, 16.0, 1.0).reason == "inconsistent"
    _, back, back_ekf = _closer_and_ekf()
    back.restore(Fields(closer.to_state(), Path("checkpoint")), ekf.n_submaps)
    back_ekf.restore(Fields(ekf.to_state(), Path("checkpoint")))
    assert [(q.i, sorted(q.suspects)) for q in back._conflicts] == [(0, [3])]
    for c, e in ((closer, ekf), (back, back_ekf)):
        assert _match_at(c, e, 0, 16.0, 1.0 + 1.5 * cfg.cloud_path).reason == "accepted"
    np.testing.assert_array_equal(back_ekf.x, ekf.x)
    assert [t.reason for t in back.attempts] == [t.reason for t in closer.attempts] == ["retracted", "joint"]


def _wide_match(closer, ekf, i: int, score: float, path: float, offset: float = 0.0):
    """A wide-window match of submap ``i`` that finds the robot (1 m into submap 3) where the chain
    predicts, ``offset`` metres farther along x, with a cloud taken after ``path`` metres."""
    T_j_laser = np.array([1.0, 0.0, 0.0])
    T_i_laser = ekf.predict_relative(i, 3)[0] + T_j_laser + np.array([offset, 0.0, 0.0])
    closer._matcher = lambda _: _Stub(score, T_i_laser)
    return closer._verify(0, i, 3, T_i_laser, WIDE[0], np.zeros((50, 2)), T_j_laser, ekf, np.zeros((3, 3)),
                          None, path)


def test_a_wide_match_of_the_next_old_submap_confirms_a_pending_one():
    """Campus with harsh odometry: submap 29 matched widely at scan 981 and waited; the robot moved on and
    the next cloud matched submap 30, widely too, in agreement, and also waited: neither was ever applied
    (the cloud no longer overlapped 29 enough to verify 29's hypothesis), and the big loop stayed open.
    A wide match of another old submap from an independent cloud that agrees now confirms the pending one."""
    cfg, closer, ekf = _closer_and_ekf()
    assert _wide_match(closer, ekf, 0, cfg.min_score_wide + 0.05, 0.0).reason == "pending"
    a = _wide_match(closer, ekf, 1, cfg.min_score + 0.05, cfg.cloud_path)
    assert a.reason == "accepted" and a.accepted and not closer._pending


def test_only_an_independent_agreeing_match_of_another_submap_confirms():
    cfg, closer, ekf = _closer_and_ekf()
    assert _wide_match(closer, ekf, 0, cfg.min_score_wide + 0.05, 0.0).reason == "pending"
    a = _wide_match(closer, ekf, 1, cfg.min_score_wide + 0.05, 0.5 * cfg.cloud_path)  # the same cloud, mostly
    assert a.reason == "pending" and set(closer._pending) == {0, 1}
    cfg, closer, ekf = _closer_and_ekf()
    assert _wide_match(closer, ekf, 0, cfg.min_score_wide + 0.05, 0.0).reason == "pending"
    a = _wide_match(closer, ekf, 1, cfg.min_score_wide + 0.05, cfg.cloud_path, offset=2.0)  # elsewhere
    assert a.reason == "pending" and set(closer._pending) == {0, 1}
    cfg, closer, ekf = _closer_and_ekf()  # a weak pending match wants two confirmations: this is one
    assert _wide_match(closer, ekf, 0, cfg.min_score + 0.05, 0.0).reason == "pending"
    a = _wide_match(closer, ekf, 1, cfg.min_score_wide + 0.05, cfg.cloud_path)
    assert a.reason == "pending" and set(closer._pending) == {1} and closer._pending[1].left == 1


def test_the_applied_loops_arrays_grow_with_the_list_and_follow_a_replacement():
    """The loops in the EKF as arrays, extended by what was appended since the last call, equal a
    conversion of the whole list every time; a list replaced (a loop taken out) is converted afresh, and
    arrays handed out before are not changed by later appends."""
    from hslam.estimation.loops import _GrowingArrays, _loop_arrays
    rng = np.random.default_rng(3)
    table, loops, handed = _GrowingArrays(), [], []
    for k in range(40):
        loops.append((int(rng.integers(30)), int(rng.integers(30)), rng.normal(size=3), rng.normal(size=(3, 3)), k))
        got, want = table(loops), _loop_arrays(loops)
        for g, w in zip(got, want):
            assert g.dtype == w.dtype and np.array_equal(g, w)
        handed.append((k + 1, [a.copy() for a in got], got))
    for n, copies, views in handed:
        assert all(np.array_equal(c, v) and len(v) == n for c, v in zip(copies, views))
    kept = loops[::2]
    for g, w in zip(table(kept), _loop_arrays(kept)):
        assert np.array_equal(g, w)
    assert [len(a) for a in table([])] == [0, 0, 0, 0]
