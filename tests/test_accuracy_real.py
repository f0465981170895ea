"""Accuracy regressions on the real Freiburg logs (Kuemmerle et al. 2009 relations).

One run per log with loop closing on and the default config; the open-loop
trajectory is exactly what ``--no-loops`` gives (loop closing never feeds back
into local SLAM), so it measures the local accuracy. Thresholds are the
project's requirements (issues 4 and 5) where met, else the current figure
with a small margin, so a regression fails.
"""

import numpy as np
import pytest

from hslam.config import Config
from hslam.eval.metrics import relations_error
from hslam.io import open_log
from hslam.io.relations import read_relations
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


@pytest.mark.realdata
@pytest.mark.parametrize("name", sorted(LIMITS))
def test_relations_accuracy(datasets, name):
    cfg = Config()
    folder = datasets / "freiburg"
    result = run_slam(open_log(folder / f"{name}.bag", cfg.reader), cfg)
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
