"""``hslam demo``: simulate, run the main job, write every output, print the accuracy (no data needed)."""

from __future__ import annotations

import json
import re

from hslam.cli import main
from hslam.io.trajectory import read_tum

SCANS = 300

# What hslam run writes (README, "Commands"); the demo adds the simulated input in sim/.
RUN_OUTPUTS = ["config.yaml", "graph.g2o", "loop_closing.png", "loops.csv", "map.pgm", "map.png", "map.yaml",
               "map_moving.png", "report.json", "submaps.png", "trajectory.kitti", "trajectory.tum",
               "trajectory_open_loop.tum"]


def test_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--scans", str(SCANS), "--quiet"]) == 0
    text = capsys.readouterr().out
    for name in RUN_OUTPUTS:
        assert (out / name).is_file(), name
    assert len(list((out / "submaps").glob("*.npz"))) >= 1
    for name in ("log.clf.gz", "ground_truth.tum", "moving_objects.csv", "world_segments.csv"):
        assert (out / "sim" / name).is_file(), name
    assert len(read_tum(out / "trajectory.tum").stamps) == SCANS
    report = json.loads((out / "report.json").read_text())
    assert report["scans"] == SCANS and "ground_truth" in report
    assert json.loads((out / "report.json").read_text())["log"].endswith("sim/log.clf.gz")
    # The printed accuracy is the report's, and SLAM beats the drifting wheel odometry.
    closed = float(re.search(r"SLAM, loops closed\s+([\d.]+) m", text).group(1))
    wheel = float(re.search(r"wheel odometry\s+([\d.]+) m", text).group(1))
    assert closed == round(report["ground_truth"]["ate_closed"]["rmse_aligned"], 3)
    assert closed < wheel
