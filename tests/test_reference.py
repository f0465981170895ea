"""Lattice signature of relations files (hslam.eval.reference) and tools/reference_resolution.py."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hslam import se2
from hslam.eval.metrics import relations_error
from hslam.eval.reference import lattice_lengths, lattice_report, odometry_residuals, rounding_walk
from hslam.types import Relations, Trajectory

REPO = Path(__file__).resolve().parents[1]


def _world(n=3000, seed=1):
    """A smooth true path, odometry that drifts from it by a random walk, and that walk."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.2
    heading = np.cumsum(rng.normal(0, 0.05, n))
    xy = np.cumsum(0.3 * np.stack([np.cos(heading), np.sin(heading)], axis=1), axis=0)
    truth = np.column_stack([xy, heading])
    walk = np.cumsum(rng.normal(0, 0.018, (n, 2)), axis=0)
    odom = truth.copy()
    odom[:, :2] -= walk
    return t, truth, odom, walk


def _relations(t, poses):
    i = np.arange(len(t) - 1)
    return Relations(t[i], t[i + 1], se2.between(poses[i], poses[i + 1]))


def test_lattice_lengths():
    assert np.allclose(lattice_lengths(0.05, 2), 0.05 * np.sqrt([0, 1, 2, 4, 5, 8]))


def test_rounded_reference_is_found_and_its_floor_is_what_the_truth_scores():
    t, truth, odom, walk = _world()
    ref = odom.copy()
    ref[:, :2] += np.round(walk / 0.05) * 0.05   # a grid matcher's correction, no sub-cell step
    relations = _relations(t, ref)
    report = lattice_report(odometry_residuals(Trajectory(t, odom), relations), cell=0.05)
    assert report.quantised and report.on_lattice == 1.0
    assert 0.3 < report.exact_zero < 0.7
    assert report.step_sigma == pytest.approx(0.018, rel=0.15)
    truth_error = relations_error(Trajectory(t, truth), relations).trans_abs_mean
    assert truth_error > 0.015                    # even the truth is far from a rounded reference
    assert report.floor == pytest.approx(truth_error, rel=0.1)


def test_continuous_reference_is_not_quantised():
    t, truth, odom, _ = _world()
    report = lattice_report(odometry_residuals(Trajectory(t, odom), _relations(t, truth)), cell=0.05)
    assert not report.quantised and report.floor is None
    assert report.exact_zero == 0.0


def test_rounding_walk_is_deterministic_and_monotone():
    assert rounding_walk(0.01, 0.05) == rounding_walk(0.01, 0.05)
    zeros = [rounding_walk(s, 0.05, steps=20_000)[0] for s in (0.005, 0.01, 0.02, 0.04)]
    assert zeros == sorted(zeros, reverse=True)


def test_empty_residuals_are_an_error():
    with pytest.raises(ValueError, match="no relation"):
        lattice_report([])


def test_freiburg_references(datasets):
    """mit-csail's relations are rounded to a 5 cm lattice; intel's and fr079's are not."""
    out = subprocess.run([sys.executable, str(REPO / "tools" / "reference_resolution.py"),
                          "--datasets", str(datasets / "freiburg")],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in out.splitlines() if line.startswith("| ") and "---" not in line}
    assert rows["mit-csail"][3] == "True" and rows["intel"][3] == "False" and rows["fr079"][3] == "False"
    assert float(rows["mit-csail"][1]) > 0.4        # half its relations equal raw odometry exactly
    assert 0.02 < float(rows["mit-csail"][5].split()[0]) < 0.03
