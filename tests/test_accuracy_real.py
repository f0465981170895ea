"""Accuracy regressions on the real Freiburg logs (Kuemmerle et al. 2009 relations).

One run per log with loop closing on and the default config; the open-loop
trajectory is exactly what ``--no-loops`` gives (loop closing never feeds back
into local SLAM), so it measures the local accuracy. Thresholds are the
project's requirements (issues 4 and 5) where met, else the current figure
with a small margin, so a regression fails.
"""

import dataclasses

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from hslam.config import Config
from hslam.eval.metrics import relations_error
from hslam.eval.transient import coverage, walking_tracks
from hslam.io import open_log
from hslam.io.relations import read_relations
from hslam.mapping.dynamic import filtered_mosaic, moving_cells
from hslam.runner.slam import run_slam
from hslam.types import Trajectory

# dataset: (all relations after loop closing, local <= 10 s: trans m, rot deg)
LIMITS = {
    "intel": (0.0229, 0.020, 1.0),  # Cartographer's 0.0229 m (issue 11): measured 0.0212 m
    "fr079": (0.050, 0.030, 1.0),  # Cartographer's 0.0452 m: measured 0.04522 m
    "mit-csail": (0.0319, 0.031, 1.0),  # Cartographer's 0.0319 m: measured 0.0305 m; local requirement 0.020 m is below the reference's own floor (~0.025 m, hslam.eval.reference); measured 0.0275 m
    # not met: Cartographer's 0.1078 m (issue 11); measured 0.113 m once the return to the start closes
    # (0.264 m before it did) and 0.0886 m locally, worse than its raw odometry's 0.0743 m there
    "fr-clinic": (0.13, 0.095, 1.0),
}
# the frame each relations file describes, measured with the raw odometry on relations <= 10 s:
# fr079's fit laser poses (0.0559 m against 0.0579 m as base poses; its bag says the laser is 0.04 m ahead),
# fr-clinic's base poses (0.0743 against 0.0818 m); intel and mit-csail have no offset
FRAME = {"fr079": "laser"}
# the moving-object layer on mit-csail: at least this many moving cells, at most this share of the map's free
# cells, and at most this share of them next to a wall (measured: 15329 of 689913 free, 6096 next to a wall:
# grazing beams and registration noise still mark wall edges)
MARKED = (5000, 0.05, 0.5)


# the layer-free check of what walked through (hslam.eval.transient) on these logs: at least this many
# walking tracks, and at least this share of their cells near a cell the layer marks moving (measured at
# 866275b: fr079 61 tracks, 1230 of 1280 cells; fr-clinic 14 tracks, 184 of 199)
WALKED = {"fr079": (20, 0.9), "fr-clinic": (8, 0.9)}


@pytest.fixture(scope="module")
def runs(datasets):
    """``runs(name) -> (config, RunResult)`` of a log with the default config, run once for this module; the
    logs the moving-object check uses again are kept, the others dropped after their test."""
    kept: dict = {}

    def run(name):
        if name not in kept:
            cfg = Config()
            result = run_slam(open_log(datasets / "freiburg" / f"{name}.bag", cfg.reader), cfg)
            if name not in WALKED:
                return cfg, result
            kept[name] = (cfg, result)
        return kept[name]
    return run


@pytest.mark.realdata
@pytest.mark.parametrize("name", sorted(LIMITS))
def test_relations_accuracy(datasets, runs, name):
    cfg, result = runs(name)
    folder = datasets / "freiburg"
    relations = read_relations(folder / f"{name}.relations")
    frame = FRAME.get(name, "base")
    closed = relations_error(Trajectory(result.stamps, result.world_poses(frame=frame)), relations)
    open_loop = Trajectory(result.stamps, result.world_poses(open_loop=True, frame=frame))
    local = relations_error(open_loop, relations, max_span=10.0)
    all_limit, local_trans, local_rot = LIMITS[name]
    assert closed.missing == 0 and local.missing == 0
    assert len(result.stamps) == result.T_submap_laser.shape[0]
    assert closed.trans_abs_mean <= all_limit, closed.to_json()
    assert local.trans_abs_mean <= local_trans, local.to_json()
    assert local.rot_abs_mean_deg <= local_rot, local.to_json()
    # loop closing must help, not hurt, the global figure
    open_all = relations_error(open_loop, relations)
    assert closed.trans_abs_mean < open_all.trans_abs_mean
    assert np.all(np.isfinite(result.covariance))


@pytest.mark.realdata
def test_moving_object_layer_keeps_the_accuracy(datasets):
    """mit-csail with the moving-object layer off and on (issue 15): on, all relations stay within 3 % of
    the figure off (the layer only watches: the same trajectory), and it finds moving cells, a small share
    of the map's free cells and not mostly wall edges (``MARKED``)."""
    folder = datasets / "freiburg"
    relations = read_relations(folder / "mit-csail.relations")
    error = {}
    for enabled in (False, True):
        base = Config()
        cfg = dataclasses.replace(base, dynamic=dataclasses.replace(base.dynamic, enabled=enabled))
        result = run_slam(open_log(folder / "mit-csail.bag", cfg.reader), cfg)
        error[enabled] = relations_error(Trajectory(result.stamps, result.world_poses()), relations).trans_abs_mean
    assert error[True] <= 1.03 * error[False], error
    grid = filtered_mosaic(result.grids, result.submap_poses, cfg.grid, cfg.dynamic, cfg.output.mosaic_resolution,
                           [m.extent for m in result.grids.meta])
    moving = moving_cells(grid, cfg.dynamic)
    free = int((grid.observed & (grid.logodds < 0)).sum())
    by_wall = binary_dilation(grid.logodds > cfg.dynamic.occupied_above, np.ones((3, 3), bool))
    print("all relations off / on", error, "moving cells", moving.sum(), "of", free, "free, next to a wall",
          (moving & by_wall).sum())
    assert MARKED[0] <= moving.sum() <= MARKED[1] * free
    assert (moving & by_wall).sum() <= MARKED[2] * moving.sum()


@pytest.mark.realdata
@pytest.mark.parametrize("name", sorted(WALKED))
def test_the_moving_object_layer_marks_what_walked_through(datasets, runs, name):
    """Issue 15: ``map_moving.png`` of fr079 and fr-clinic shows the people who walked through. No truth of
    them exists, so they are found without the layer (``hslam.eval.transient``: returns whose place the scans
    a second before and after both see through, linked into tracks that travel a metre or more), and the
    layer must mark the cells of nearly all of them."""
    cfg, result = runs(name)
    at = {round(float(t), 6): k for k, t in enumerate(result.stamps)}
    scans = [s for s in open_log(datasets / "freiburg" / f"{name}.bag", cfg.reader).scans() if round(s.stamp, 6) in at]
    laser = result.world_poses(frame="laser")[[at[round(s.stamp, 6)] for s in scans]]
    tracks = walking_tracks(scans, laser)
    grid = filtered_mosaic(result.grids, result.submap_poses, cfg.grid, cfg.dynamic, cfg.output.mosaic_resolution,
                           [m.extent for m in result.grids.meta])
    cov = coverage(tracks, grid, moving_cells(grid, cfg.dynamic))
    print(name, cov.to_json())
    least, share = WALKED[name]
    assert cov.tracks >= least and cov.share >= share, cov.to_json()
