"""Lidar-only: poses a scan cannot tell apart widen the drift to the next submap (``local.lidar_ambiguity``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hslam.config import Config
from hslam.eval.metrics import relations_error
from hslam.io import open_log
from hslam.io.relations import read_relations
from hslam.local_slam import ambiguity
from hslam.mapping.grid import GridConfig
from hslam.mapping.submaps import Submap, SubmapConfig
from hslam.runner import checkpoint
from hslam.runner.slam import run_slam
from hslam.types import MatchResult, Trajectory


def _match(x, y, th, score):
    return MatchResult(np.array([x, y, th]), score, None, 100)


def test_the_spread_of_the_positions_within_the_margin():
    kept = _match(1.0, 2.0, 0.1, 0.50)
    level = _match(1.0, 2.3, 0.1, 0.50)          # 0.3 m away, the same score: an even chance
    below = _match(1.0, 2.0 - 0.4, 0.1, 0.475)   # 0.4 m away, half the margin below: a chance of 1/4
    turned = _match(1.0, 2.0, 0.1 + math.radians(4.0), 0.52)  # the same position, turned: no position spread
    far = _match(3.0, 2.0, 0.1, 0.44)            # 2 m away but more than the margin below: told apart
    var = ambiguity(kept, [kept, level, turned, far], margin=0.05)
    assert var == pytest.approx([0.5 * 0.09, 0.5 * 0.09, 0.0])
    assert ambiguity(kept, [kept, below], margin=0.05) == pytest.approx([0.25 * 0.16, 0.25 * 0.16, 0.0])
    assert ambiguity(kept, [kept, far, turned], margin=0.05) is None
    assert ambiguity(kept, [kept], margin=0.05) is None
    above = _match(1.0, 2.3, 0.1, 0.53)          # higher, by less than the margin (kept by the prior's rule)
    assert ambiguity(kept, [kept, above], margin=0.05) == pytest.approx([0.8 * 0.09, 0.8 * 0.09, 0.0])


def test_ambiguity_joins_the_successor_covariance_and_survives_a_checkpoint(tmp_path):
    sub = Submap(0, SubmapConfig(), GridConfig(resolution=0.5))
    sub.record(0, np.zeros(3))
    sub.record(1, np.array([1.0, 0.0, 0.0]))
    before = sub.successor_covariance()
    sub.add_ambiguity([0.04, 0.04, 0.001])
    sub.add_ambiguity([0.01, 0.01, 0.0])
    assert np.allclose(np.diag(sub.successor_covariance() - before), [0.05, 0.05, 0.001])
    checkpoint.write(tmp_path, {"submap": sub.to_state()}, 2)
    _, fields = checkpoint.read(tmp_path)
    back = Submap.from_state(SubmapConfig(), GridConfig(resolution=0.5), fields.section("submap"))
    assert np.array_equal(back.ambiguity, sub.ambiguity)
    assert np.array_equal(back.successor_covariance(), sub.successor_covariance())


@pytest.mark.realdata
def test_lidar_only_fr_clinic(datasets):
    """Issue 15: with the wheel odometry ignored (constant velocity), all relations within 1.5x of the wheel run
    (0.1128 m). In two of its corridors something walking ahead holds the scans still and the guess "back where
    the last scan was" scores as well as the robot's speed; loops could not bend the chain there until that
    ambiguity widened it. Measured: 0.397 m without it, 0.147 m with it. The figure is fragile: four changes to
    the wide search measured in the eleventh session each ended this run metres off (README), so a failure here
    after a change to the lidar-only search is a real regression, not noise."""
    cfg = Config()
    cfg = dataclasses.replace(cfg, odometry=dataclasses.replace(cfg.odometry, source="constant_velocity"))
    folder = datasets / "freiburg"
    result = run_slam(open_log(folder / "fr-clinic.bag", cfg.reader), cfg)
    every = relations_error(Trajectory(result.stamps, result.world_poses()), read_relations(folder / "fr-clinic.relations"))
    assert every.missing == 0
    assert result.counts["ambiguous_matches"] > 0
    assert every.trans_abs_mean <= 1.5 * 0.1128, every.to_json()
