"""A cheap slice of the generalization suite (``python tools/benchmark.py --suite`` runs it whole):
logs the defaults were never tuned on, with the default config.

* Radish logs (real laser, corrected poses) with synthetic odometry drift from
  ``hslam sim perturb``: seattle at seed 1 (the seed that went wrong before: 0.441 m),
  edmonton at seed 1 (a scan per metre: before, no loop was even attempted).
* A short city at a seed other than the one configs/city.yaml was written on.

Each run is the CLI end to end (``hslam run --ground-truth``); the ATE is rigidly aligned.
"""

from __future__ import annotations

import json

import pytest

from hslam.cli import main

pytestmark = pytest.mark.realdata


def _run(log, truth, out, *extra) -> dict:
    assert main(["run", str(log), "-o", str(out), "--quiet", "--ground-truth", str(truth), *extra]) == 0
    return json.loads((out / "report.json").read_text())["ground_truth"]


def _perturbed(datasets, tmp_path, name: str, seed: int):
    d = tmp_path / f"{name}-s{seed}"
    log = datasets / "radish" / f"{name}-corrected.log.gz"
    assert main(["sim", "perturb", str(log), "-o", str(d), "--seed", str(seed)]) == 0
    return d / "log.clf.gz", d / "ground_truth.tum"


def test_seattle_perturbed_meets_the_target_and_loops_help(datasets, tmp_path):
    log, truth = _perturbed(datasets, tmp_path, "seattle", 1)
    g = _run(log, truth, tmp_path / "run")
    closed, open_loop = g["ate_closed"]["rmse_aligned"], g["ate_open_loop"]["rmse_aligned"]
    # the target: ATE <= max(0.10 m, 0.0003 x path) (seattle's path is 190 m)
    assert closed <= 0.10, (closed, open_loop)
    assert closed <= open_loop, "loop closing made the path worse"
    # precision as the issue asks of the city (>= 0.95); the one miss measured is a right place with a
    # 2.1 deg error its own covariance (2 deg) explains, beyond loop_precision_recall's 2 deg bound
    assert g["loops"]["precision"] >= 0.95 and g["loops"]["accepted"] >= 5, g["loops"]


def test_edmonton_perturbed_closes_loops_at_a_scan_per_metre(datasets, tmp_path):
    log, truth = _perturbed(datasets, tmp_path, "edmonton", 1)
    g = _run(log, truth, tmp_path / "run")
    closed, open_loop = g["ate_closed"]["rmse_aligned"], g["ate_open_loop"]["rmse_aligned"]
    # loops are tried and accepted now that the closer counts metres, not scans (before: none tried);
    # measured 95 tried, 2 accepted, both right
    assert g["loops"]["attempts"] >= 50 and g["loops"]["accepted"] >= 2, g["loops"]
    assert g["loops"]["false_accepted"] == 0, g["loops"]
    assert closed < open_loop, (closed, open_loop)
    # measured 0.164 m, open loop 0.182 m, since its no-return value (51.1 m) is read as no-returns (before:
    # 0.174 / 0.396; 0.180 m before the cross-submap confirmation, 0.423 m before metres); the target 0.10 m
    # is not met yet
    assert closed <= 0.18, closed


def test_outdoor_campus_perturbed_meets_the_target(datasets, tmp_path):
    # sparse outdoor scans a metre apart score a low mean likelihood because little of each scan
    # overlaps the map: with local.min_score 0.15, 197 of 2008 scans kept the odometry and the
    # open loop erred 11.5 m (closed 11.3 m); measured now: 58 kept, open 4.70 m, closed 0.380 m
    log, truth = _perturbed(datasets, tmp_path, "freiburg-campus", 0)
    g = _run(log, truth, tmp_path / "run")
    closed, open_loop = g["ate_closed"]["rmse_aligned"], g["ate_open_loop"]["rmse_aligned"]
    assert open_loop <= 6.0, open_loop
    assert closed <= 0.53 and closed < open_loop, (closed, open_loop)  # the campus target


def test_corridor_submaps_carry_no_length_bias(tmp_path):
    # without grid.hit_margin range noise eroded surfaces from the viewer's side and every submap came out
    # 0.22 % too long: 0.085 m here; measured with the margin 0.046 m (the target is 0.05 m)
    sim = tmp_path / "corridor"
    assert main(["sim", "corridor", "-o", str(sim), "--seed", "2", "--format", "carmen", "--no-progress"]) == 0
    g = _run(sim / "log.clf.gz", sim / "ground_truth.tum", tmp_path / "run")
    assert g["ate_closed"]["rmse_aligned"] <= 0.05, g["ate_closed"]
    assert g["loops"]["false_accepted"] == 0, g["loops"]


def test_short_city_at_another_seed_accepts_no_false_loop(tmp_path):
    sim = tmp_path / "city"
    assert main(["sim", "city", "-o", str(sim), "--seed", "3", "--scans", "4000", "--format", "carmen",
                 "--no-progress"]) == 0
    g = _run(sim / "log.clf.gz", sim / "ground_truth.tum", tmp_path / "run", "-c", "configs/city.yaml")
    closed, open_loop = g["ate_closed"]["rmse_aligned"], g["ate_open_loop"]["rmse_aligned"]
    assert g["loops"]["false_accepted"] == 0, g["loops"]  # a street block away looks the same: gate, confirm
    # 4000 scans are the first 3.2 km, before the route repeats: few loops, the ATE is the open loop's
    # (measured 4.71 m open, 4.89 m closed); the 2.5 m is for the whole route (tools/benchmark.py --suite)
    assert closed <= 1.05 * open_loop, (closed, open_loop)


def test_large_building_closes_its_big_loops_at_the_right_room(tmp_path):
    """``hslam sim building`` at seed 2: 100 m corridors the laser cannot place the robot along, identical rooms
    7 m apart. Before ``submaps.drift_odometry_scale`` the chain was sure of its position along them to a tenth
    of a metre when it was metres off: the gate refused the true big-loop matches and took the room next door
    (3.27 m, loop precision 0.75; the open loop 0.85 m)."""
    sim = tmp_path / "building"
    assert main(["sim", "building", "-o", str(sim), "--seed", "2", "--format", "carmen", "--no-progress"]) == 0
    g = _run(sim / "log.clf.gz", sim / "ground_truth.tum", tmp_path / "run")
    closed, open_loop = g["ate_closed"]["rmse_aligned"], g["ate_open_loop"]["rmse_aligned"]
    # the Radish rule for a 1.79 km path, max(0.10, 0.0003 x path): 0.54 m
    assert closed <= 0.54 and closed < open_loop, (closed, open_loop)
    assert g["loops"]["precision"] >= 0.95, g["loops"]
