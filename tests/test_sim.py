"""Simulator: ray caster vs a NumPy reference, routes, odometry error, scenarios,
writers read back through ``hslam.io.open_log``, determinism by seed, atomicity."""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest
import yaml

from hslam.cli import main
from hslam.errors import ConfigError
from hslam.io import open_log
from hslam.io.trajectory import read_tum
from hslam.options import from_dict
from hslam.se2 import between, wrap
from hslam.sim import Simulator, load_scenario, shipped_scenarios
from hslam.sim.motion import OdometryConfig, Path, WheelOdometry
from hslam.sim.raycast import SegmentGrid, _cast_grid, cast
from hslam.sim.world import WorldConfig, box_segments, build_segments, cut_door, rect_segments
from hslam.sim.writer import SimOutputs

# ---------------------------------------------------------------- ray casting


def cast_reference(segments, pose, angles, max_range, circles=(), sides=(), side_owner=()):
    """Brute force: every beam against every segment and circle (plain NumPy)."""
    a = np.asarray(angles) + pose[2]
    d = np.stack([np.cos(a), np.sin(a)], axis=1)[:, None, :]          # (n, 1, 2)
    segs = np.vstack([np.asarray(segments).reshape(-1, 4), np.asarray(sides).reshape(-1, 4)])
    owners = np.concatenate([np.full(len(segs) - len(side_owner), -1), np.asarray(side_owner, dtype=int)])
    p0, e = segs[None, :, :2], segs[None, :, 2:] - segs[None, :, :2]
    w = p0 - np.asarray(pose[:2])
    with np.errstate(divide="ignore", invalid="ignore"):
        den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
        t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / den
        u = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / den
    t = np.where((den != 0) & (t > 1e-9) & (u >= 0) & (u <= 1), t, np.inf)
    circ = np.asarray(circles, dtype=float).reshape(-1, 4)
    f = np.asarray(pose[:2]) - circ[None, :, :2]
    b = (f * d).sum(-1)
    disc = b ** 2 - ((f ** 2).sum(-1) - circ[None, :, 2] ** 2)
    tc = -b - np.sqrt(np.where(disc >= 0, disc, np.nan))
    tc = np.where((disc >= 0) & (tc > 1e-9), tc, np.inf)
    allt = np.concatenate([t, tc], axis=1)
    ids = np.concatenate([owners, circ[:, 3].astype(int)])
    k = np.argmin(allt, axis=1) if allt.shape[1] else np.zeros(len(a), dtype=int)
    r = allt[np.arange(len(a)), k] if allt.shape[1] else np.full(len(a), np.inf)
    owner = np.where(np.isfinite(r) & (r <= max_range), ids[k], -1)
    return np.where(r <= max_range, r, np.inf), owner


@pytest.fixture(scope="module")
def random_world():
    rng = np.random.default_rng(7)
    p0 = rng.uniform(0, 20, (80, 2))
    ang, length = rng.uniform(0, 2 * np.pi, 80), rng.uniform(0.5, 6, 80)
    p1 = p0 + length[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    segs = np.vstack([np.hstack([p0, p1]), rect_segments(-1, -1, 21, 21), [[3, 3, 3, 9], [3, 9, 9, 9]]])
    return segs, rng


@pytest.mark.parametrize("cell", [0.7, 2.5])
def test_grid_cast_matches_brute_force(random_world, cell):
    segs, rng = random_world
    grid = SegmentGrid.build(segs, cell, pad=12.0)
    angles = np.linspace(-np.pi, np.pi, 361)[:-1]
    angles = np.concatenate([angles, [0.0, np.pi / 2, np.pi, -np.pi / 2]])  # axis-parallel beams
    for _ in range(25):
        pose = np.array([*rng.uniform(-0.5, 20.5, 2), rng.uniform(-np.pi, np.pi)])
        got, owner = cast(grid, pose, angles, 12.0)
        want, _ = cast_reference(segs, pose, angles, 12.0)
        assert np.array_equal(np.isinf(got), np.isinf(want))
        np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-9)
        assert np.all(owner == -1)
    assert np.isfinite(got).mean() > 0.5


def test_moving_shapes_match_brute_force(random_world):
    segs, rng = random_world
    grid = SegmentGrid.build(segs, 1.0, pad=15.0)
    angles = np.radians(np.arange(-180.0, 180.0, 0.5))
    for _ in range(10):
        pose = np.array([*rng.uniform(0, 20, 2), rng.uniform(-np.pi, np.pi)])
        circles = np.column_stack([rng.uniform(0, 20, (4, 2)), rng.uniform(0.2, 1.0, 4), np.arange(4)])
        far = np.hypot(*(circles[:, :2] - pose[:2]).T) > circles[:, 2] + 0.1
        circles = circles[far]
        sides = box_segments(*rng.uniform(0, 20, 2), 0.3, 4.5, 1.8)
        if np.min(np.hypot(*(sides[:, :2] - pose[:2]).T)) < 3.0:
            continue
        owner_ids = np.full(4, 9)
        got, owner = cast(grid, pose, angles, 15.0, circles, sides, owner_ids)
        want, want_owner = cast_reference(segs, pose, angles, 15.0, circles, sides, owner_ids)
        assert np.array_equal(np.isinf(got), np.isinf(want))
        np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-9)
        assert np.array_equal(owner, want_owner)


def test_grid_kernel_pure_python_matches(random_world):
    """The kernel's Python body (what NUMBA_DISABLE_JIT=1 runs) agrees with the compiled one."""
    segs, _ = random_world
    grid = SegmentGrid.build(segs, 1.3, pad=10.0)
    angles = np.linspace(-3, 3, 41)
    ny, nx = grid.shape
    out_py, out_jit = np.empty(41), np.empty(41)
    args = (10.3, 7.7, angles, 10.0, grid.segments, *grid.origin, grid.cell, nx, ny, grid.start, grid.items)
    _cast_grid.py_func(*args, out_py)
    _cast_grid(*args, out_jit)
    np.testing.assert_array_equal(out_py, out_jit)


def test_planted_room_ranges():
    """A 10 x 6 m room seen from (4, 2): ranges are the analytic distances to the walls."""
    grid = SegmentGrid.build(rect_segments(0, 0, 10, 6), 1.0, pad=30.0)
    r, _ = cast(grid, [4.0, 2.0, 0.0], np.radians([0, 90, 180, -90, 45]), 30.0)
    np.testing.assert_allclose(r, [6.0, 4.0, 4.0, 2.0, 4.0 * math.sqrt(2)], atol=1e-12)
    r, _ = cast(grid, [4.0, 2.0, 0.0], np.radians([0.0]), 5.0)
    assert np.isinf(r[0])  # beyond max range
    r, _ = cast(grid, [100.0, 2.0, 0.0], np.radians([180.0]), 30.0)
    assert np.isinf(r[0])  # outside the grid: farther than max range from every wall


def test_door_cuts_a_gap():
    segs = cut_door(rect_segments(0, 0, 10, 4), (5.0, 0.0), 1.0)
    assert len(segs) == 5
    grid = SegmentGrid.build(segs, 1.0, pad=10.0)
    r, _ = cast(grid, [5.0, 2.0, 0.0], np.radians([-90.0, -80.0, -70.0]), 10.0)
    assert np.isinf(r[0]) and np.isinf(r[1])  # through the gap (|x - 5| < 0.5 on the wall)
    assert r[2] == pytest.approx(2.0 / math.cos(math.radians(20)), abs=1e-9)  # beside it


# ---------------------------------------------------------------- motion and odometry


def test_route_respects_speed_turn_rate_and_legs():
    route = Path([[0, 0], [20, 0], [20, 10], [0, 10]], True, 1.0, math.radians(45), 1.5)
    dt = 0.01
    s = np.array([route.state(t) for t in np.arange(0, route.duration * 1.5, dt)])
    step = np.hypot(np.diff(s[:, 0]), np.diff(s[:, 1]))
    assert step.max() <= 1.0 * dt + 1e-9
    assert np.abs(wrap(np.diff(s[:, 2]))).max() <= math.radians(45) * dt + 1e-9
    off = np.minimum.reduce([np.abs(s[:, 1]), np.abs(s[:, 1] - 10), np.abs(s[:, 0]), np.abs(s[:, 0] - 20)])
    assert off.max() <= 1.5 * (math.sqrt(2) - 1) + 1e-6  # corner arcs cut at most this much
    np.testing.assert_allclose(route.state(route.duration)[:3], route.state(0.0)[:3], atol=1e-9)
    assert route.duration == pytest.approx(2 * (17 + 7) + 4 * (math.pi / 2 * 1.5) / min(1.0, math.radians(45) * 1.5))


def test_u_turn_is_made_on_the_spot():
    route = Path([[0, 0], [10, 0]], True, 1.0, 1.0, 1.0)
    spins = route.pieces[route.pieces[:, 3] == 0]
    assert len(spins) == 2 and np.allclose(spins[:, 5], math.pi)
    x, y, th, v, w = route.state(10.0 + math.pi / 2)
    assert (x, y, v) == pytest.approx((10.0, 0.0, 0.0)) and w == pytest.approx(1.0)


def _drive(cfg, seed, length, steps=200):
    odo = WheelOdometry(cfg, np.random.default_rng(seed))
    truth = np.column_stack([np.linspace(0, length, steps + 1), np.zeros(steps + 1), np.zeros(steps + 1)])
    for a, b in zip(truth[:-1], truth[1:]):
        odo.step(a, b)
    return odo.pose


def test_odometry_without_error_is_exact_and_bias_scales():
    exact = OdometryConfig(trans_noise=0, rot_noise=0, rot_per_trans_noise=0, scale_bias=0, turn_bias=0,
                           drift_deg_per_m=0)
    np.testing.assert_allclose(_drive(exact, 0, 30.0), [30.0, 0, 0], atol=1e-12)
    biased = OdometryConfig(trans_noise=0, rot_noise=0, rot_per_trans_noise=0, scale_bias=0.02, turn_bias=0,
                            drift_deg_per_m=0)
    np.testing.assert_allclose(_drive(biased, 0, 30.0), [30.6, 0, 0], atol=1e-12)
    drift = OdometryConfig(trans_noise=0, rot_noise=0, rot_per_trans_noise=0, scale_bias=0, turn_bias=0,
                           drift_deg_per_m=0.1)
    assert _drive(drift, 0, 30.0)[2] == pytest.approx(math.radians(3.0))


def test_odometry_error_grows_with_distance():
    cfg = OdometryConfig(scale_bias=0, turn_bias=0, drift_deg_per_m=0)
    short = np.array([_drive(cfg, s, 10.0, 50) for s in range(300)])
    long = np.array([_drive(cfg, s, 40.0, 50) for s in range(300)])
    ratio = long[:, 2].var() / short[:, 2].var()   # heading variance is linear in distance
    assert 3.0 < ratio < 5.3
    assert np.std(long[:, 0] - 40.0) == pytest.approx(cfg.trans_noise * math.sqrt(40.0), rel=0.15)


# ---------------------------------------------------------------- scenarios


@pytest.mark.parametrize("name", ["office", "corridor", "city", "building"])
def test_shipped_scenario_route_keeps_clear_of_walls(name):
    sc = load_scenario(name)
    sim = Simulator(sc)
    around = np.radians(np.arange(0.0, 360.0, 2.0))
    for t in np.arange(0.0, sim.route.duration, 0.5):
        r, _ = cast(sim.grid, sim.route.state(t)[:3], around, sc.laser.max_range)
        assert r.min() >= sc.clearance, f"{name}: t={t:.1f} s is {r.min():.2f} m from a wall"


def test_shipped_scenarios_and_their_sizes():
    assert {"office", "corridor", "city", "building"} <= set(shipped_scenarios())
    office, corridor, city, building = (load_scenario(n) for n in ("office", "corridor", "city", "building"))
    assert office.laser.beams == 180 and office.laser.max_range == 30.0 and 1800 <= office.scans <= 2200
    assert city.scans >= 36500 and 50 <= city.laser.max_range <= 80 and 5 <= city.motion.speed <= 10
    assert 10 <= city.laser.rate_hz <= 20
    assert building.laser.max_range == 50.0 and building.scans >= 9000  # a 1.8 km path: loops after 300-600 m
    for sc in (office, corridor, city, building):  # the route closes loops: at least one full lap in the default run
        assert Simulator(sc).route.duration * sc.laser.rate_hz < sc.scans


def test_city_short_run_sees_streets():
    sim = Simulator(load_scenario("city"), scans=300, moving_objects=True)
    frames = list(sim.frames())
    hit = np.array([np.mean(f.ranges < 75.0) for f in frames])
    assert len(frames) == 300 and 0.2 < hit.mean() < 0.95
    assert frames[-1].truth[0] > 200  # 30 s at 8 m/s along the first street
    assert sum(f.objects[:, 4].sum() for f in frames) > 0


def _write_yaml(path, data):
    path.write_text(yaml.safe_dump(data))
    return path


def test_scenario_rejects_unknown_keys_and_bad_yaml(tmp_path):
    base = {"name": "t", "motion": {"waypoints": [[1, 1], [5, 1]]}, "world": {"rects": [{"rect": [0, 0, 6, 2]}]}}
    assert load_scenario(_write_yaml(tmp_path / "ok.yaml", base)).name == "t"
    with pytest.raises(ConfigError, match="laser.beems"):
        load_scenario(_write_yaml(tmp_path / "a.yaml", base | {"laser": {"beems": 3}}))
    with pytest.raises(ConfigError, match="colour"):
        load_scenario(_write_yaml(tmp_path / "b.yaml", base | {"colour": "red"}))
    with pytest.raises(ConfigError, match=r"world.rects\[0\].size"):
        load_scenario(_write_yaml(tmp_path / "c.yaml", base | {"world": {"rects": [{"size": 1}]}}))
    (tmp_path / "d.yaml").write_text("laser: {beams: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(tmp_path / "d.yaml")
    with pytest.raises(ConfigError, match="neither a shipped one"):
        load_scenario("no-such-scenario")
    assert main(["sim", "no-such-scenario", "-o", str(tmp_path / "x")]) == 2


def test_world_config_builds_doors_in_every_copy():
    cfg = from_dict(WorldConfig, {"rects": [{"rect": [0, 0, 4, 4], "step": [4, 0], "count": [3, 1]}],
                                  "doors": [{"at": [2, 0], "step": [4, 0], "count": 3, "width": 1.0}]})
    segs = build_segments(cfg)
    assert len(segs) == 3 * 5
    assert np.isclose(np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]).sum(), 3 * 16 - 3)


# ---------------------------------------------------------------- writers and read-back


def _run(out, *extra):
    assert main(["sim", "office", "-o", str(out), "--scans", "300", "--no-progress", *extra]) == 0
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())}


@pytest.fixture(scope="module")
def office_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("office")
    hashes = _run(out, "--moving-objects", "--seed", "3")
    frames = list(Simulator(load_scenario("office"), seed=3, moving_objects=True, scans=300).frames())
    return out, hashes, frames


@pytest.mark.parametrize("name", ["log.clf.gz", "log.bag"])
def test_logs_read_back_as_written(office_run, name):
    out, _, frames = office_run
    scans = list(open_log(out / name).scans())
    assert len(scans) == len(frames) == 300
    sim = Simulator(load_scenario("office"))
    tol = 1e-9 if name.endswith(".gz") else 2e-6  # text with mm ranges vs float32
    for s, f in zip(scans, frames):
        assert s.stamp == pytest.approx(f.stamp, abs=1e-6)
        np.testing.assert_allclose(s.ranges, f.ranges, atol=tol)
        np.testing.assert_allclose(s.odom[:2], f.odom[:2], atol=1e-6)
        assert abs(wrap(s.odom[2] - f.odom[2])) < 1e-6
        np.testing.assert_allclose(s.angles, sim.angles, atol=1e-6)
    no_return = np.concatenate([s.ranges for s in scans]) == np.float32(81.91) if tol > 1e-9 else \
        np.concatenate([s.ranges for s in scans]) == 81.91
    assert 0 < no_return.sum() and all(np.all(s.ranges[s.ranges > 81] >= s.range_max) for s in scans)


def test_ground_truth_and_moving_objects_files(office_run):
    out, _, frames = office_run
    gt = read_tum(out / "ground_truth.tum")
    np.testing.assert_allclose(gt.poses, [f.truth for f in frames], atol=1e-6)
    np.testing.assert_allclose(gt.stamps, [f.stamp for f in frames], atol=1e-6)
    rows = np.genfromtxt(out / "moving_objects.csv", delimiter=",", names=True, dtype=None, encoding="ascii")
    assert len(rows) == 300 * 4 and set(rows["id"]) == {0, 1, 2, 3}
    np.testing.assert_array_equal(rows["beams_hit"], np.concatenate([f.objects[:, 4] for f in frames]))
    assert rows["beams_hit"].sum() > 100
    odom_err = np.hypot(*(np.array([f.odom[:2] for f in frames]) - gt.poses[:, :2] + gt.poses[0, :2]).T)
    assert odom_err[-1] > odom_err[10]  # the odometry drifts away from the truth
    sc = yaml.safe_load((out / "scenario.yaml").read_text())
    assert sc["seed"] == 3 and sc["scans"] == 300 and sc["moving_objects"]["enabled"] is True


def test_same_seed_same_files_other_seed_other_files(office_run, tmp_path):
    _, hashes, _ = office_run
    again = _run(tmp_path / "again", "--moving-objects", "--seed", "3")
    assert again == hashes
    other = _run(tmp_path / "other", "--moving-objects", "--seed", "4")
    assert other["log.clf.gz"] != hashes["log.clf.gz"] and other["log.bag"] != hashes["log.bag"]
    assert other["ground_truth.tum"] == hashes["ground_truth.tum"]  # the truth does not depend on the seed


def test_robotlaser1_for_other_beam_counts(tmp_path):
    sc = {"name": "lab", "scans": 40, "laser": {"beams": 91, "fov_deg": 90.0, "max_range": 8.0, "rate_hz": 10.0},
          "world": {"rects": [{"rect": [0, 0, 12, 8]}]},
          "motion": {"waypoints": [[2, 2], [10, 2], [10, 6], [2, 6]], "speed": 1.0}}
    path = _write_yaml(tmp_path / "lab.yaml", sc)
    out = tmp_path / "out"
    assert main(["sim", str(path), "-o", str(out), "--format", "carmen", "--carmen-name", "lab.clf",
                 "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["ground_truth.tum", "lab.clf", "scenario.yaml",
                                                     "world_segments.csv"]
    text = (out / "lab.clf").read_text()
    assert text.count("\nROBOTLASER1 ") == 40 and "FLASER" not in text.replace("# ROBOTLASER1", "")
    frames = list(Simulator(load_scenario(path)).frames())
    scans = list(open_log(out / "lab.clf").scans())
    assert len(scans) == 40
    np.testing.assert_allclose(scans[5].angles, np.radians(np.arange(-45.0, 45.5, 1.0)), atol=1e-9)
    np.testing.assert_allclose(scans[5].ranges, frames[5].ranges, atol=1e-9)
    assert scans[5].range_max == pytest.approx(8.0)


def test_failed_run_leaves_no_files(tmp_path):
    sim = Simulator(load_scenario("office"), scans=50, moving_objects=True)
    with pytest.raises(RuntimeError, match="planted"):
        with SimOutputs(tmp_path, ["carmen", "bag"], sim) as outputs:
            for frame in sim.frames():
                outputs.write(frame)
                if frame.index == 20:
                    raise RuntimeError("planted failure")
    assert list(tmp_path.iterdir()) == []


def test_open_route_ends_early():
    sc = load_scenario("office")
    motion = dataclasses.replace(sc.motion, waypoints=[[1.5, 1.5], [20, 1.5]], loop=False)
    frames = list(Simulator(dataclasses.replace(sc, motion=motion), scans=1000).frames())
    assert len(frames) == int(18.5 / 0.6 * 4) + 1
    assert frames[-1].truth[0] == pytest.approx(20.0, abs=0.2)
    np.testing.assert_allclose(between(frames[0].truth, frames[-1].truth)[:2], [18.5, 0.0], atol=0.2)
