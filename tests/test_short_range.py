"""A short-range laser (a TurtleBot's 3.5 m): no free space beyond its reach, no match pulled back by the
returns at its reach, so the matched path is as long as the driven one."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hslam import se2
from hslam.config import Config
from hslam.io import open_log
from hslam.io.trajectory import read_tum
from hslam.preprocess import PreprocessConfig, scan_points
from hslam.runner.slam import run_slam
from hslam.sim import Simulator, load_scenario
from hslam.sim.writer import SimOutputs
from hslam.types import Scan


def _scan(ranges, range_max=80.0):
    ranges = np.asarray(ranges, dtype=float)
    return Scan(index=0, stamp=0.0, ranges=ranges, angles=np.linspace(-1.0, 1.0, ranges.size), range_max=range_max)


def test_no_return_beams_mark_free_space_only_to_the_lasers_reach():
    cfg = PreprocessConfig(free_cap=10.0)
    scan = _scan([1.0, 3.2, 81.9, 2.0, 81.9])
    capped = scan_points(scan, cfg, reach=3.4)  # the longest return of the scans before: 3.4 m
    assert capped.reach == pytest.approx(3.4)
    assert np.hypot(*capped.misses.T) == pytest.approx([3.4, 3.4])
    longer = scan_points(_scan([1.0, 3.9, 81.9]), cfg, reach=3.4)  # a longer return raises the reach first
    assert longer.reach == pytest.approx(3.9) and np.hypot(*longer.misses.T) == pytest.approx([3.9])
    far = scan_points(_scan([1.0, 25.0, 81.9]), cfg, reach=3.4)  # a long-range laser: free_cap as before
    assert np.hypot(*far.misses.T) == pytest.approx([10.0])
    plain = scan_points(scan, cfg)  # without a reach (e.g. the evaluation's scan fits): as before
    assert np.hypot(*plain.misses.T) == pytest.approx([10.0, 10.0]) and plain.reach == np.inf
    blind = scan_points(_scan([81.9, 81.9]), cfg, reach=0.0)  # no return seen yet: nothing known of the reach
    assert np.hypot(*blind.misses.T) == pytest.approx([10.0, 10.0]) and blind.reach == 0.0


@pytest.fixture(scope="module")
def short_range_office(tmp_path_factory):
    """The simulated office seen by a forward-looking 3.5 m laser (180 beams over 180 deg), 500 scans:
    the ring corridor's first 75 m, 3 m wide."""
    sc = load_scenario("office")
    sc = dataclasses.replace(sc, laser=dataclasses.replace(sc.laser, max_range=3.5))
    sim = Simulator(sc, seed=0, scans=500)
    out = tmp_path_factory.mktemp("short_range")
    with SimOutputs(out, ["carmen"], sim, header="short-range office") as o:
        for frame in sim.frames():
            o.write(frame)
    return o.paths["carmen"], o.paths["truth"]


def _path_ratio(log, truth, cfg: Config) -> float:
    result = run_slam(open_log(log, cfg.reader), cfg, loops=False)
    gt = read_tum(truth)
    est = result.world_poses(open_loop=True)
    matched = np.hypot(*np.diff(est[:, :2], axis=0).T).sum()
    driven = np.hypot(*np.diff(gt.poses[: len(est), :2], axis=0).T).sum()
    return matched / driven


def test_a_short_range_lasers_matched_path_is_as_long_as_the_driven_one(short_range_office):
    """Before: the no-returns cleared the walls ahead to 10 m and the returns at 3.5 m pulled every match
    back: the matched path was 12 % short (open-loop ATE 2.4 m over the whole office)."""
    log, truth = short_range_office
    ratio = _path_ratio(log, truth, Config())
    assert ratio == pytest.approx(1.0, abs=0.02)


def test_without_the_reach_margin_the_path_comes_out_short(short_range_office):
    """The margin is what holds it: matching every return pulls the path back again."""
    log, truth = short_range_office
    cfg = Config()
    cfg = dataclasses.replace(cfg, local=dataclasses.replace(cfg.local, reach_margin=0.0))
    assert _path_ratio(log, truth, cfg) < 0.97


def test_a_long_range_laser_matches_every_return(tmp_path):
    """Reach 30 m, over preprocess.free_cap: the margin leaves nothing out (the same trajectory as without it),
    and the no-returns keep their free space to free_cap."""
    sim = Simulator(load_scenario("office"), seed=0, scans=300)
    with SimOutputs(tmp_path, ["carmen"], sim, header="office") as o:
        for frame in sim.frames():
            o.write(frame)
    runs = []
    for margin in (0.5, 0.0):
        cfg = Config()
        cfg = dataclasses.replace(cfg, local=dataclasses.replace(cfg.local, reach_margin=margin))
        runs.append(run_slam(open_log(o.paths["carmen"], cfg.reader), cfg, loops=False).world_poses())
    np.testing.assert_array_equal(runs[0], runs[1])
