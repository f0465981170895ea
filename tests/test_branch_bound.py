"""Branch-and-bound matcher: max-pooling vs naive, exactness vs exhaustive, plant-and-recover, saliency."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import run_without_jit
from hslam.matching import _kernels
from hslam.matching.branch_bound import BranchBoundMatcher, max_pool_stack
from hslam.matching.correlative import match
from hslam.matching.likelihood import LikelihoodGrid
from hslam.matching.search import MatcherConfig, scan_cells, search_window
from hslam.se2 import wrap
from test_correlative import RES, c, corridor_segments, grid_of, random_free_pose, ray_cast, room_segments


@pytest.fixture(scope="module")
def room():
    segs = room_segments()
    return segs, grid_of(segs, (130, 170))[1]


@pytest.mark.parametrize("shape, depth", [((9, 14), 4), ((21, 5), 6), ((1, 1), 1)])
def test_max_pool_stack_matches_naive(shape, depth):
    rng = np.random.default_rng(20)
    values = rng.random(shape).astype(np.float32)
    stack = max_pool_stack(values, depth)
    h, w = shape
    assert stack.shape == (depth, h + (1 << (depth - 1)) - 1, w + (1 << (depth - 1)) - 1)
    for d in range(depth):
        wd = 1 << d
        for r in range(stack.shape[1]):
            for col in range(stack.shape[2]):
                block = values[max(0, r - wd + 1):r + 1, max(0, col - wd + 1):col + 1]
                assert stack[d, r, col] == (block.max() if block.size else 0.0)


def _random_case(rng, max_xy: float, max_theta: float):
    """A random grid (4 % obstacles), 5-59 points, a prior and a window of at most these half-widths."""
    lo = np.where(rng.random((60, 70)) < 0.04, 2.0, -1.0)
    grid = LikelihoodGrid.from_log_odds(lo, (-0.4, 0.3), RES, sigma=0.08)
    pts = rng.uniform(-1.5, 1.5, (rng.integers(5, 60), 2))
    prior = np.array([1.4, 1.8, rng.uniform(-3, 3)])
    return grid, pts, prior, (rng.uniform(0, max_xy), rng.uniform(0, max_xy), rng.uniform(0, max_theta))


def _exhaustive(grid, pts, prior, win):
    cells = scan_cells(pts, prior, win, grid.origin, grid.resolution)
    return _kernels._score_volume(grid.values, cells, win.nx, win.ny)


@pytest.mark.parametrize("depth", [1, 3, 7])
def test_bnb_equals_exhaustive_on_random_grids(depth):
    rng = np.random.default_rng(21 + depth)
    for _ in range(8):
        grid, pts, prior, window = _random_case(rng, max_xy=0.6, max_theta=0.3)
        cfg = MatcherConfig(bnb_depth=depth, refine=False, angular_step_deg=2.0)
        got = BranchBoundMatcher(grid, cfg).match(pts, prior, window)
        vol = _exhaustive(grid, pts, prior, search_window(pts, RES, cfg, window))
        assert got.score == vol.max()  # bit-identical, not approximately
        best = np.unravel_index(np.argmax(vol), vol.shape)
        assert vol[best] == got.score


def test_levels_are_built_as_searches_need_them():
    rng = np.random.default_rng(5)
    lo = np.where(rng.random((60, 70)) < 0.04, 2.0, -1.0)
    grid = LikelihoodGrid.from_log_odds(lo, (-0.4, 0.3), RES, sigma=0.08)
    cfg = MatcherConfig(bnb_depth=7, refine=False, angular_step_deg=2.0)
    m = BranchBoundMatcher(grid, cfg)
    pts = rng.uniform(-1.5, 1.5, (40, 2))
    prior = np.array([1.4, 1.8, 0.3])
    for window, wide in (((0.1, 0.1, 0.05), False), ((2.0, 2.0, 0.1), True), ((0.1, 0.1, 0.05), True)):
        got = m.match(pts, prior, window)  # a narrow window first: the coarse levels wait
        built = m._built
        assert (built == 7) == wide
        assert np.array_equal(m._pooled[:built], max_pool_stack(grid.values, 7)[:built])
        vol = _exhaustive(grid, pts, prior, search_window(pts, RES, cfg, window))
        assert got.score == vol.max()


def test_second_peak_equals_exhaustive_outside_the_exclusion():
    rng = np.random.default_rng(30)
    lo = np.where(rng.random((80, 80)) < 0.05, 2.0, -1.0)
    grid = LikelihoodGrid.from_log_odds(lo, (0.0, 0.0), RES, sigma=0.08)
    cfg = MatcherConfig(refine=False, angular_step_deg=3.0, saliency_distance=0.3, saliency_angle_deg=7.0,
                        saliency_margin=1.0)
    for _ in range(5):
        pts = rng.uniform(-1.5, 1.5, (40, 2))
        prior = np.array([2.0, 2.0, rng.uniform(-3, 3)])
        window = (0.8, 0.7, math.radians(20))
        got = BranchBoundMatcher(grid, cfg).match(pts, prior, window)
        win = search_window(pts, RES, cfg, window)
        vol = _exhaustive(grid, pts, prior, win)
        a, oy, ox = np.unravel_index(np.argmax(vol), vol.shape)
        ia, iy, ix = np.indices(vol.shape)
        near = ((ix - ox) ** 2 + (iy - oy) ** 2 < (0.3 / RES) ** 2) & (np.abs(ia - a) * win.angular_step
                                                                        < math.radians(7.0))
        assert got.second_score == vol[~near].max()


def test_min_score_gives_no_match(room):
    segs, grid = room
    truth = np.array([3.3, 3.1, 0.4])
    pts = np.vstack([ray_cast(segs, truth), np.full((60, 2), 50.0)])  # 60 endpoints off the grid
    assert BranchBoundMatcher(grid, MatcherConfig()).match(pts, truth, min_score=0.9) is None
    assert BranchBoundMatcher(grid, MatcherConfig()).match(pts, truth, min_score=0.8).score > 0.8


def test_plant_and_recover_in_a_wide_window(room):
    """Prior up to 1.5 m and 25 deg off: the branch-and-bound pose is within 0.5 cell and 0.5 deg."""
    segs, grid = room
    rng = np.random.default_rng(22)
    matcher = BranchBoundMatcher(grid, MatcherConfig())
    window = (2.0, 2.0, math.radians(30))
    for _ in range(12):
        truth = random_free_pose(rng)
        pts = ray_cast(segs, truth)
        prior = truth + rng.uniform(-1, 1, 3) * np.array([1.5, 1.5, math.radians(25)])
        got = matcher.match(pts, prior, window)
        assert np.hypot(*(got.pose[:2] - truth[:2])) < 0.5 * RES
        assert abs(math.degrees(wrap(got.pose[2] - truth[2]))) < 0.5
        assert got.score > 0.9 and got.saliency > 0.1  # the room has no look-alike within the window


def test_narrow_bnb_agrees_with_real_time_matcher(room):
    segs, grid = room
    rng = np.random.default_rng(23)
    cfg = MatcherConfig(motion_prior=False)
    matcher = BranchBoundMatcher(grid, cfg)
    for _ in range(10):
        truth = random_free_pose(rng)
        pts = ray_cast(segs, truth)
        prior = truth + rng.uniform(-1, 1, 3) * np.array([0.12, 0.12, 0.07])
        a, b = matcher.match(pts, prior), match(grid, pts, prior, cfg)
        assert a.score == b.score
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)


def test_periodic_corridor_has_a_strong_second_peak():
    """Identical doors every 1.5 m: a shift by one period fits as well as the truth."""
    segs = corridor_segments(door_every=1.5)
    _, grid = grid_of(segs, (80, 1220))
    truth = np.array([30.2, c(20) + 0.9, 0.1])
    pts = ray_cast(segs, truth, max_range=5.0)
    cfg = MatcherConfig(saliency_distance=0.5)
    got = BranchBoundMatcher(grid, cfg).match(pts, truth + [0.1, 0.05, 0.02], (2.0, 1.0, math.radians(10)))
    assert got.second_score > 0.9 * got.score
    assert got.saliency < 0.05


def test_room_peak_is_salient(room):
    segs, grid = room
    truth = np.array([3.3, 3.1, 0.4])
    pts = ray_cast(segs, truth)
    exact = BranchBoundMatcher(grid, MatcherConfig(saliency_margin=1.0)).match(pts, truth, (2.0, 2.0, 0.5))
    assert exact.saliency > 0.2
    capped = BranchBoundMatcher(grid, MatcherConfig(saliency_margin=0.1)).match(pts, truth, (2.0, 2.0, 0.5))
    assert capped.saliency == pytest.approx(0.1)


_NO_JIT_SCRIPT = textwrap.dedent("""
    import json, math, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_correlative import room_segments, grid_of, ray_cast
    from hslam.matching import BranchBoundMatcher, MatcherConfig, match
    segs = room_segments()
    grid = grid_of(segs, (130, 170))[1]
    truth = np.array([3.3, 3.1, 0.4])
    pts = ray_cast(segs, truth, n_beams=40)
    cfg = MatcherConfig(covariance_window_xy=0.1, covariance_window_deg=2.0, angular_step_deg=1.0, refine_levels=2)
    a = match(grid, pts, truth + [0.03, -0.04, 0.01], cfg)
    b = BranchBoundMatcher(grid, cfg).match(pts, truth + [0.03, -0.04, 0.01], (0.3, 0.3, math.radians(3)))
    print(json.dumps([a.pose.tolist(), a.score, b.pose.tolist(), b.score, b.second_score]))
""")


def test_pure_python_path_agrees_with_jit():
    tests = os.path.dirname(os.path.abspath(__file__))
    script = _NO_JIT_SCRIPT.format(tests=tests)
    no_jit = json.loads(run_without_jit(script))
    jit = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert jit.returncode == 0, jit.stderr
    np.testing.assert_allclose(np.hstack([np.ravel(v) for v in no_jit]),
                               np.hstack([np.ravel(v) for v in json.loads(jit.stdout)]), atol=1e-12)


def test_best_is_the_first_search_of_match():
    """``best`` (the local matcher's wide heading search) finds the exhaustive lattice maximum, as ``match`` does."""
    rng = np.random.default_rng(40)
    for _ in range(6):
        grid, pts, center, window = _random_case(rng, max_xy=0.4, max_theta=0.6)
        cfg = MatcherConfig(refine=False, angular_step_deg=2.0)
        pose, score = BranchBoundMatcher(grid, cfg).best(pts, center, window)
        win = search_window(pts, RES, cfg, window)
        vol = _exhaustive(grid, pts, center, win)
        assert score == vol.max() == BranchBoundMatcher(grid, cfg).match(pts, center, window).score
        found = _exhaustive(grid, pts, pose, search_window(pts, RES, cfg, (0.0, 0.0, 0.0)))
        assert found[0, 0, 0] == score  # the pose returned is the candidate that scored it
    assert BranchBoundMatcher(grid, MatcherConfig()).best(pts, center, window, min_score=1.0) is None


def test_a_crop_to_what_the_points_reach_finds_the_same_best():
    """Local SLAM's wide search pools only the cells within reach of its window (``LikelihoodGrid.crop``)."""
    rng = np.random.default_rng(41)
    lo = np.where(rng.random((80, 90)) < 0.04, 2.0, -1.0)
    grid = LikelihoodGrid.from_log_odds(lo, (-0.4, 0.3), RES, sigma=0.08)
    cfg = MatcherConfig(refine=False, angular_step_deg=2.0)
    for _ in range(6):
        pts = rng.uniform(-1.0, 1.0, (40, 2))
        center, window = np.array([rng.uniform(1, 3), rng.uniform(1, 3), rng.uniform(-3, 3)]), (0.3, 0.2, 0.5)
        reach = np.hypot(pts[:, 0], pts[:, 1]).max()
        margin = np.array(window[:2]) + reach + RES
        crop = grid.crop(center[:2] - margin, center[:2] + margin)
        assert crop.values.size < grid.values.size
        full = BranchBoundMatcher(grid, cfg).best(pts, center, window)
        part = BranchBoundMatcher(crop, cfg).best(pts, center, window)
        assert part[1] == full[1]
        np.testing.assert_allclose(part[0], full[0], atol=1e-12)
    missed = grid.crop((50.0, 50.0), (51.0, 51.0))
    assert missed.values.shape == (1, 1) and missed.values[0, 0] == 0.0
