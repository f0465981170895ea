"""The layer-free check of what walked through a log (``hslam.eval.transient``), against the simulator's
truth; on the real logs it is applied in ``test_accuracy_real.py``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hslam.cli import main
from hslam.config import load_config
from hslam.eval.moving import inside_objects, read_objects, run_mosaic
from hslam.eval.transient import Cluster, TransientConfig, coverage, link_tracks, sees_through, walking_tracks
from hslam.io import open_log
from hslam.io.trajectory import read_tum
from hslam.mapping.dynamic import moving_cells

ANGLES = np.radians(np.arange(-90.0, 90.5, 1.0))


def test_a_beam_sees_through_what_lies_short_of_its_return():
    ranges = np.full(ANGLES.shape, 5.0)  # a wall 5 m away at every bearing
    ranges[:10] = np.inf                 # ... and no return on the right
    world = np.array([[3.0, 0.0],        # short of the wall: seen through
                      [5.1, 0.0],        # at the wall: not
                      [4.9, 0.0],        # within the margin of it: not
                      [-2.0, 0.0],       # behind the laser, outside the field of view: not
                      [0.0, -3.0]])      # on the right, where the beams return nothing: seen through
    T = np.array([0.0, 0.0, 0.0])
    got = sees_through(ranges, ANGLES, 0.0, 80.0, T, world, margin=0.3)
    assert got.tolist() == [True, False, False, False, True]
    # the same places seen from a laser moved and turned: the test is in the laser's frame
    T2 = np.array([1.0, 2.0, math.pi / 2])
    moved = np.c_[1.0 - world[:, 1], 2.0 + world[:, 0]]
    assert sees_through(ranges, ANGLES, 0.0, 80.0, T2, moved, 0.3).tolist() == got.tolist()


def _cluster(scan, t, x, y):
    c = np.array([x, y])
    return Cluster(scan, t, c, c + np.array([[0.0, -0.1], [0.0, 0.1]]))


def test_tracks_link_a_walk_and_keep_apart_what_cannot_be_it():
    cfg = TransientConfig()
    walk = [_cluster(k, 0.5 * k, 0.6 * k, 0.0) for k in range(6)]           # 1.2 m/s along x
    far = [_cluster(k, 0.5 * k, 0.6 * k, 5.0) for k in (1, 3)]              # another one, 5 m away
    jump = [_cluster(7, 3.5, 20.0, 0.0)]                                    # 17 m in 1 s: not the walker
    tracks = link_tracks(sorted(walk + far + jump, key=lambda c: c.scan), cfg)
    sizes = sorted(len(t) for t in tracks)
    assert sizes == [1, 2, 6]
    longest = max(tracks, key=len)
    assert [c.scan for c in longest] == list(range(6))


@pytest.fixture(scope="module")
def office(tmp_path_factory):
    d = tmp_path_factory.mktemp("transient")
    sim, run = d / "sim", d / "run"
    assert main(["sim", "office", "--moving-objects", "-o", str(sim), "--seed", "0", "--scans", "800",
                 "--format", "carmen", "--no-progress"]) == 0
    assert main(["run", str(sim / "log.clf.gz"), "-o", str(run), "--quiet", "--no-loops"]) == 0
    return sim, run


def test_what_walked_through_the_simulated_office_is_found_and_marked(office):
    """Placed by the truth, the walking tracks' returns lie on the simulator's moving objects (the check's own
    precision); placed by the run, the layer marks the cells of nearly all of them."""
    sim, run = office
    scans = list(open_log(sim / "log.clf.gz").scans())
    gt = read_tum(sim / "ground_truth.tum")
    truth = {round(float(t), 6): p for t, p in zip(gt.stamps, gt.poses)}
    tracks = walking_tracks(scans, np.array([truth[round(s.stamp, 6)] for s in scans]))
    objects = read_objects(sim / "moving_objects.csv")
    on = np.concatenate([inside_objects(c.points, objects[round(c.stamp, 6)], 0.15) for t in tracks for c in t])
    print(len(tracks), "tracks,", on.mean(), "of their returns on a moving object")
    assert len(tracks) >= 4 and on.mean() >= 0.95  # measured: 6 tracks, every return on an object

    est = read_tum(run / "trajectory.tum")
    tracks = walking_tracks(scans, est.poses)  # the simulated laser sits at the base
    cfg = load_config(run / "config.yaml")
    grid = run_mosaic(run, cfg)
    cov = coverage(tracks, grid, moving_cells(grid, cfg.dynamic))
    print(cov.to_json())
    assert cov.tracks >= 4 and cov.share >= 0.95  # measured: 620 of 622 cells
    # with nothing marked the same tracks are not covered: the share measures the layer
    assert coverage(tracks, grid, np.zeros(grid.shape, dtype=bool)).share == 0.0
