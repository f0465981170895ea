"""Real-time correlative matcher: kernels against NumPy, plant-and-recover, covariance shape."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from hslam.errors import ConfigError
from hslam.matching import _kernels
from hslam.matching.correlative import floor_covariance, match, prior_share
from hslam.matching.likelihood import LikelihoodGrid
from hslam.matching.search import (MatcherConfig, angular_step, log_prior, rotated_scans, scan_cells,
                                  search_window)
from hslam.options import describe, from_dict
from hslam.se2 import transform_points, wrap

RES = 0.05


def c(k: float) -> float:
    """World coordinate of the centre of cell ``k`` (walls sit on cell centres: no raster bias)."""
    return (k + 0.5) * RES


def room_segments():
    """An 8 m x 6 m room with two boxes and a partition, walls on cell centres."""
    segs = [((c(0), c(0)), (c(160), c(0))), ((c(160), c(0)), (c(160), c(120))),
            ((c(160), c(120)), (c(0), c(120))), ((c(0), c(120)), (c(0), c(0))),
            ((c(100), c(0)), (c(100), c(50))), ((c(30), c(80)), (c(60), c(80)))]
    for x0, y0, x1, y1 in [(40, 30, 50, 45), (120, 80, 135, 90)]:
        segs += [((c(x0), c(y0)), (c(x1), c(y0))), ((c(x1), c(y0)), (c(x1), c(y1))),
                 ((c(x1), c(y1)), (c(x0), c(y1))), ((c(x0), c(y1)), (c(x0), c(y0)))]
    return np.array(segs, dtype=float)


def corridor_segments(length=60.0, width=2.0, door_every=None, door=0.8):
    """Two parallel walls along x (optionally with identical door gaps every ``door_every`` m)."""
    y0, y1 = c(20), c(20) + width
    if door_every is None:
        return np.array([((c(0), y0), (c(0) + length, y0)), ((c(0), y1), (c(0) + length, y1))])
    segs = []
    for x in np.arange(c(0), c(0) + length, door_every):
        segs += [((x, y0), (x + door_every - door, y0)), ((x, y1), (x + door_every - door, y1))]
        segs += [((x + door_every - door, y0), (x + door_every - door, y0 - 0.5))]  # door jamb
    return np.array(segs)


def grid_of(segments, shape):
    """Log-odds grid (+2 on walls, -1 elsewhere) and its likelihood at 0.05 m cells, origin (0, 0)."""
    lo = np.full(shape, -1.0)
    for (x0, y0), (x1, y1) in segments:
        t = np.linspace(0.0, 1.0, int(np.hypot(x1 - x0, y1 - y0) / RES * 4) + 2)
        ix = np.floor((x0 + t * (x1 - x0)) / RES).astype(int)
        iy = np.floor((y0 + t * (y1 - y0)) / RES).astype(int)
        ok = (ix >= 0) & (ix < shape[1]) & (iy >= 0) & (iy < shape[0])
        lo[iy[ok], ix[ok]] = 2.0
    return lo, LikelihoodGrid.from_log_odds(lo, (0.0, 0.0), RES, sigma=RES)


def ray_cast(segments, pose, n_beams=360, max_range=8.0):
    """Endpoints (scan frame) of beams from ``pose`` to the nearest segment; misses dropped."""
    ang = pose[2] + np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)[:, None, :]
    a, b = segments[None, :, 0], segments[None, :, 1]
    e = b - a
    w = a - pose[:2]
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / den
        s = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / den
    r = np.where((np.abs(den) > 1e-12) & (r > 0) & (s >= 0) & (s <= 1), r, np.inf).min(axis=1)
    hit = r < max_range
    rel = ang[hit] - pose[2]
    return np.stack([r[hit] * np.cos(rel), r[hit] * np.sin(rel)], axis=1)


@pytest.fixture(scope="module")
def room():
    segs = room_segments()
    return segs, grid_of(segs, (130, 170))[1]


def random_free_pose(rng):
    while True:
        p = np.array([rng.uniform(0.5, 7.5), rng.uniform(0.5, 5.5), rng.uniform(-np.pi, np.pi)])
        if not (1.7 < p[0] < 2.8 and 1.2 < p[1] < 2.6) and not (5.7 < p[0] < 7.1 and 3.7 < p[1] < 4.9):
            return p


def test_score_volume_matches_numpy():
    rng = np.random.default_rng(10)
    values = rng.random((20, 25)).astype(np.float32)
    cells = rng.integers(-4, 28, (3, 15, 2)).astype(np.int32)
    nx, ny = 3, 2
    got = _kernels._score_volume(values, cells, nx, ny)
    padded = np.zeros((40, 45))
    padded[10:30, 10:35] = values
    for a in range(3):
        for j, oy in enumerate(range(-ny, ny + 1)):
            for k, ox in enumerate(range(-nx, nx + 1)):
                ref = padded[cells[a, :, 1] + oy + 10, cells[a, :, 0] + ox + 10].mean()
                assert got[a, j, k] == pytest.approx(ref, abs=1e-12)


def test_score_volume_sums_points_in_order_inside_and_at_the_edges():
    """Bit for bit the mean of the points in their given order (exhaustive search and branch and
    bound rely on it), whether a point's patch lies inside the grid (the unchecked path) or not."""
    rng = np.random.default_rng(11)
    values = (rng.random((30, 40)) * 3.7).astype(np.float32)
    cells = rng.integers(-5, 45, (4, 60, 2)).astype(np.int32)
    cells[:, :30] = rng.integers(3, 26, (4, 30, 2))  # half well inside
    nx, ny = 3, 2
    got = _kernels._score_volume(values, cells, nx, ny)
    for a in range(4):
        for j, oy in enumerate(range(-ny, ny + 1)):
            for k, ox in enumerate(range(-nx, nx + 1)):
                acc = 0.0
                for cx, cy in cells[a]:
                    r, c = int(cy) + oy, int(cx) + ox
                    if 0 <= r < 30 and 0 <= c < 40:
                        acc += float(values[r, c])
                assert got[a, j, k] == acc / cells.shape[1]


def test_discretize_kernel_matches_numpy():
    rng = np.random.default_rng(14)
    pts = rng.uniform(-5, 5, (50, 2))
    angles = rng.uniform(-4, 4, 9)
    got = _kernels._discretize(pts, angles, 1.3, -0.7, -2.0, 0.4, RES)
    ref = np.floor((rotated_scans(pts, angles) + [1.3, -0.7] - [-2.0, 0.4]) / RES)
    np.testing.assert_array_equal(got, ref)
    far = _kernels._discretize(np.array([[1e12, -1e12]]), np.zeros(1), 0.0, 0.0, 0.0, 0.0, RES)
    np.testing.assert_array_equal(far[0, 0], [10 ** 9, -10 ** 9])


def _numpy_refine(grid, pts, start, step, levels, prior, inv_var, weight):
    """Reference pattern search on SciPy bilinear interpolation."""
    moves = np.array(sorted(itertools.product((-1, 0, 1), repeat=3), key=lambda m: sum(map(abs, m))))
    pose = np.array(start, dtype=float)
    for _ in range(levels):
        f = []
        for cand in pose + moves * step:
            cs, sn = np.cos(cand[2]), np.sin(cand[2])
            world = pts @ np.array([[cs, sn], [-sn, cs]]) + cand[:2]
            u, v = (world / grid.resolution - 0.5).T
            lik = map_coordinates(grid.values.astype(float), [v, u], order=1, mode="grid-constant").mean()
            d = cand - prior
            d[2] = wrap(d[2])
            f.append(lik - 0.5 * weight * (inv_var @ d ** 2))
        pose = (pose + moves * step)[int(np.argmax(f))]
        step = step / 2
    return pose


@pytest.mark.parametrize("weight", [0.0, 0.05])
def test_refine_kernel_matches_numpy(room, weight):
    segs, grid = room
    truth = np.array([3.31, 3.12, 0.41])
    pts = ray_cast(segs, truth, n_beams=90)
    start, prior = np.array([3.3, 3.1, 0.4]), np.array([3.35, 3.05, 0.45])
    step, inv_var = np.array([0.025, 0.025, 0.002]), np.array([100.0, 100.0, 130.0])
    got = _kernels._refine(grid.values, 0.0, 0.0, RES, pts, start, step, 4, prior, inv_var, weight)
    np.testing.assert_allclose(got, _numpy_refine(grid, pts, start, step, 4, prior, inv_var, weight), atol=1e-12)
    assert np.hypot(*(got[:2] - truth[:2])) < 0.5 * RES


def test_angular_step_follows_olson():
    pts = np.array([[10.0, 0.0], [1.0, 1.0]])
    cfg = MatcherConfig(min_angular_step_deg=1e-6)
    assert angular_step(pts, 0.05, cfg) == pytest.approx(math.acos(1 - 0.05 ** 2 / (2 * 10.0 ** 2)))
    assert angular_step(pts, 0.05, MatcherConfig(min_angular_step_deg=1.0)) == pytest.approx(math.radians(1.0))
    assert angular_step(pts, 0.05, MatcherConfig(angular_step_deg=0.5)) == pytest.approx(math.radians(0.5))


def test_config_is_documented_and_strict():
    assert all(doc for _, _, doc in describe(MatcherConfig))
    assert from_dict(MatcherConfig, {"covariance_window_xy": 0.3}).covariance_window_xy == 0.3
    with pytest.raises(ConfigError, match="unknown config key"):
        from_dict(MatcherConfig, {"covariance_widow_xy": 0.3})
    with pytest.raises(ConfigError):
        MatcherConfig(temperature=0.0)


def test_malformed_points_raise(room):
    _, grid = room
    for bad in (np.zeros((0, 2)), np.zeros((5, 3)), np.array([[np.nan, 1.0]])):
        with pytest.raises(ValueError):
            match(grid, bad, np.zeros(3), MatcherConfig())


def test_plant_on_lattice_recovers_exactly(room):
    """Prior off by whole cells and steps: the lattice matcher must land on the truth."""
    segs, grid = room
    rng = np.random.default_rng(11)
    cfg = MatcherConfig(refine=False, motion_prior=False)
    for _ in range(25):
        truth = random_free_pose(rng)
        pts = ray_cast(segs, truth)
        step = angular_step(pts, RES, cfg)
        k = rng.integers(-3, 4, 2)
        j = rng.integers(-int(math.radians(5) / step), int(math.radians(5) / step) + 1)
        prior = truth - np.array([k[0] * RES, k[1] * RES, j * step])
        got = match(grid, pts, prior, cfg)
        np.testing.assert_allclose(got.pose[:2], truth[:2], atol=1e-9)
        assert abs(wrap(got.pose[2] - truth[2])) < 1e-9
        assert got.score > 0.9


def test_plant_and_recover_refined(room):
    """Off-lattice truth, prior anywhere in the window: refined pose within 0.5 cell and 0.5 deg."""
    segs, grid = room
    rng = np.random.default_rng(12)
    cfg = MatcherConfig()
    errs = []
    for _ in range(40):
        truth = random_free_pose(rng)
        pts = ray_cast(segs, truth)
        prior = truth + rng.uniform(-1, 1, 3) * np.array([0.13, 0.13, math.radians(4.5)])
        got = match(grid, pts, prior, cfg)
        errs.append([np.hypot(*(got.pose[:2] - truth[:2])), abs(wrap(got.pose[2] - truth[2]))])
    errs = np.array(errs)
    assert errs[:, 0].max() < 0.5 * RES
    assert np.degrees(errs[:, 1].max()) < 0.5
    assert errs[:, 0].mean() < 0.2 * RES  # refinement beats the lattice's +-0.5 cell


def test_refinement_improves_on_lattice(room):
    segs, grid = room
    rng = np.random.default_rng(13)
    lattice, refined = [], []
    for _ in range(15):
        truth = random_free_pose(rng)
        pts = ray_cast(segs, truth)
        prior = truth + rng.uniform(-1, 1, 3) * np.array([0.1, 0.1, 0.05])
        for cfg, out in ((MatcherConfig(refine=False), lattice), (MatcherConfig(), refined)):
            out.append(np.hypot(*(match(grid, pts, prior, cfg).pose[:2] - truth[:2])))
    assert np.mean(refined) < 0.6 * np.mean(lattice)


def test_covariance_is_long_along_a_corridor():
    segs = corridor_segments()
    _, grid = grid_of(segs, (80, 1220))
    truth = np.array([30.0, c(20) + 0.9, 0.2])
    pts = ray_cast(segs, truth, max_range=6.0)
    for cfg in (MatcherConfig(), MatcherConfig(motion_prior=False)):
        got = match(grid, pts, truth + [0.02, -0.01, 0.01], cfg)
        cov = got.covariance
        # Along x the surface is flat over the window; across it is one sharp peak.
        assert cov[0, 0] > 8 * cov[1, 1]
        assert np.sqrt(cov[0, 0]) > 0.05
        assert abs(got.pose[1] - truth[1]) < 0.5 * RES
        np.testing.assert_allclose(cov, cov.T)
        assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_covariance_of_a_room_is_floored_and_small(room):
    segs, grid = room
    truth = np.array([3.3, 3.1, 0.4])
    got = match(grid, ray_cast(segs, truth), truth, MatcherConfig())
    std = np.sqrt(np.diag(got.covariance))
    assert np.all(std[:2] >= 0.5 * RES - 1e-9) and np.all(std[:2] < 1.5 * RES)


def test_a_match_without_its_covariance_is_the_same_match(room):
    segs, grid = room
    truth = np.array([3.3, 3.1, 0.4])
    scan, prior = ray_cast(segs, truth), truth + [0.07, -0.04, 0.02]
    full = match(grid, scan, prior, MatcherConfig(), window=(0.2, 0.2, 0.05))
    bare = match(grid, scan, prior, MatcherConfig(), window=(0.2, 0.2, 0.05), covariance=False)
    assert bare.covariance is None and full.covariance.shape == (3, 3)
    assert np.array_equal(bare.pose, full.pose) and bare.score == full.score and bare.n_points == full.n_points


def test_floor_covariance_raises_small_eigenvalues_only():
    sigma = np.diag([4.0, 1e-8, 1e-8])
    out = floor_covariance(sigma, np.array([0.1, 0.1, 0.01]))
    np.testing.assert_allclose(out, np.diag([4.0, 0.01, 1e-4]))


def test_motion_prior_breaks_ties_toward_the_prior():
    """In a featureless corridor only the prior fixes x: the match must stay at the prior's x."""
    segs = corridor_segments()
    _, grid = grid_of(segs, (80, 1220))
    truth = np.array([30.0, c(20) + 0.9, 0.0])
    pts = ray_cast(segs, truth, max_range=6.0)
    prior = truth + [0.1, 0.0, 0.0]
    got = match(grid, pts, prior, MatcherConfig())
    assert abs(got.pose[0] - prior[0]) < RES


def test_the_prior_decides_along_a_featureless_corridor_and_not_in_a_room(room):
    """prior_share: along a corridor the scan cannot place the robot, so the posterior keeps the prior's spread
    (share near 1 along x, near 0 across); in a room with walls both ways the scan pins x and y."""
    segs = corridor_segments()
    _, grid = grid_of(segs, (80, 1220))
    truth = np.array([30.0, c(20) + 0.9, 0.0])
    got = match(grid, ray_cast(segs, truth, max_range=6.0), truth, MatcherConfig(), window=(0.2, 0.2, 0.05),
                covariance=False, share=True)
    u = got.prior_share
    assert u.shape == (2, 2) and np.allclose(u, u.T)
    assert u[0, 0] > 0.8 and u[1, 1] < 0.1, u
    segs, grid = room
    truth = np.array([3.3, 3.1, 0.4])
    got = match(grid, ray_cast(segs, truth), truth, MatcherConfig(), window=(0.2, 0.2, 0.05), share=True)
    assert np.linalg.eigvalsh(got.prior_share).max() < 0.1, got.prior_share
    # the same pose and score as without it, and none without a motion prior
    bare = match(grid, ray_cast(segs, truth), truth, MatcherConfig(), window=(0.2, 0.2, 0.05))
    assert np.array_equal(bare.pose, got.pose) and bare.score == got.score and bare.prior_share is None
    assert match(grid, ray_cast(segs, truth), truth, MatcherConfig(motion_prior=False), share=True).prior_share is None


def test_prior_share_of_a_flat_surface_is_the_identity_and_of_a_spike_zero():
    cfg = MatcherConfig()
    win = search_window(np.array([[1.0, 0.0], [0.0, 1.0]]), RES, cfg, (0.2, 0.2, 0.02))
    flat = cfg.temperature * log_prior(win, cfg)  # a score equal everywhere: only the prior is left
    np.testing.assert_allclose(prior_share(flat, win, cfg), np.eye(2), atol=1e-9)
    spike = flat.copy()
    spike[:, win.ny, win.nx] += 1.0  # one cell scores far above the rest
    assert np.abs(prior_share(spike, win, cfg)).max() < 1e-6
    # cells so wide that the prior's weight off the centre underflows (grid.resolution 4 m, found by
    # test_hostile): nothing was searched, the prior decided (not a singular matrix)
    coarse = search_window(np.array([[1.0, 0.0], [0.0, 1.0]]), 4.0, cfg, (0.2, 0.2, 0.02))
    flat = cfg.temperature * log_prior(coarse, cfg)
    np.testing.assert_allclose(prior_share(flat, coarse, cfg), np.eye(2))


def test_scan_cells_discretise_rotated_points():
    pts = np.array([[1.0, 0.0], [0.0, 2.0]])
    win = search_window(pts, RES, MatcherConfig(), window=(0.1, 0.1, math.radians(90)))
    cells = scan_cells(pts, np.array([1.0, 1.0, 0.0]), win, (0.0, 0.0), RES)
    mid = win.angle_offsets.shape[0] // 2
    np.testing.assert_array_equal(cells[mid], [[40, 20], [20, 60]])


def _hits(scan):
    ok = (scan.ranges > scan.range_min) & (scan.ranges < min(scan.range_max, 40.0)) & np.isfinite(scan.ranges)
    return np.c_[scan.ranges[ok] * np.cos(scan.angles[ok]), scan.ranges[ok] * np.sin(scan.angles[ok])]


@pytest.mark.realdata
def test_real_intel_scans_match_the_corrected_poses(datasets):
    """Intel (corrected log): match each scan against the endpoints of the 15 scans before it,
    placed at their corrected poses, from a prior up to 12 cm / 4 deg off; the match must land on
    the corrected pose (itself good to a couple of cm). Branch and bound from 1 m / 20 deg off too."""
    from hslam.io.carmen import CarmenReader
    from hslam.matching.branch_bound import BranchBoundMatcher

    scans = list(itertools.islice(CarmenReader(datasets / "corrected" / "intel-corrected.log.gz").scans(), 400))
    rng = np.random.default_rng(40)
    cfg = MatcherConfig()
    err, prior_err, bnb_err = [], [], []
    for k in range(20, 400, 5):
        world = np.vstack([transform_points(s.pose, _hits(s)) for s in scans[k - 15:k]])
        x0, y0 = scans[k].pose[:2] - 15.0
        ix, iy = np.floor((world - (x0, y0)) / RES).astype(int).T
        ok = (ix >= 0) & (ix < 600) & (iy >= 0) & (iy < 600)
        lo = np.full((600, 600), -1.0)
        lo[iy[ok], ix[ok]] = 2.0
        grid = LikelihoodGrid.from_log_odds(lo, (x0, y0), RES, cfg.smoothing_sigma)
        truth, pts = scans[k].pose, _hits(scans[k])
        prior = truth + rng.uniform(-1, 1, 3) * np.array([0.12, 0.12, math.radians(4)])
        got = match(grid, pts, prior, cfg).pose
        err.append([np.hypot(*(got[:2] - truth[:2])), abs(wrap(got[2] - truth[2]))])
        prior_err.append(np.hypot(*(prior[:2] - truth[:2])))
        if k % 25 == 0:
            far = truth + rng.uniform(-1, 1, 3) * np.array([1.0, 1.0, math.radians(20)])
            got = BranchBoundMatcher(grid, cfg).match(pts, far, (1.2, 1.2, math.radians(25))).pose
            bnb_err.append(np.hypot(*(got[:2] - truth[:2])))
    err = np.array(err)
    assert np.median(err[:, 0]) < 0.035 and np.percentile(err[:, 0], 90) < 0.06
    assert np.median(err[:, 0]) < 0.3 * np.median(prior_err)
    assert np.degrees(np.median(err[:, 1])) < 0.5 and np.degrees(err[:, 1].max()) < 2.0
    assert np.median(bnb_err) < 0.035 and max(bnb_err) < 0.1
