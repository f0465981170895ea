"""The run measures how far the matches move per metre of wheel odometry (report.json ``odom_scale``) and
warns when the two disagree by more than ``odometry.scale_warning``. Measured only: the trajectory is the
same with the warning off.

Real laser (Radish seattle) with synthetic odometry whose translation reads 10 % too far
(``hslam sim perturb --scale 0.10``) against the default 1 %.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.realdata


def _hslam(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hslam", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def perturbed(datasets, tmp_path_factory):
    root = tmp_path_factory.mktemp("scale")
    log = datasets / "radish" / "seattle-corrected.log.gz"
    logs = {}
    for scale in (0.01, 0.10):
        d = root / f"scale-{scale}"
        done = _hslam("sim", "perturb", log, "-o", d, "--seed", 0, "--scale", scale, "--no-progress")
        assert done.returncode == 0, done.stderr
        logs[scale] = d / "log.clf.gz"
    return root, logs


def test_a_wheel_scale_ten_percent_off_is_measured_and_warned_about(perturbed):
    root, logs = perturbed
    reports = {}
    for scale, log in logs.items():
        out = root / f"run-{scale}"
        done = _hslam("run", log, "-o", out, "--quiet")
        assert done.returncode == 0, done.stderr
        reports[scale] = (json.loads((out / "report.json").read_text()), done.stderr)
    for scale, (report, stderr) in reports.items():
        # the odometry reads (1 + scale) m per metre driven: the matches move 1 / (1 + scale) m per odometry metre
        # (measured 0.994 and 0.917: the motion prior holds the matches a little towards the odometry)
        assert report["odom_scale"] == pytest.approx(1.0 / (1.0 + scale), abs=0.015), (scale, report["odom_scale"])
        assert report["odom_scale_path_m"] > 30.0, report["odom_scale_path_m"]
        warned = [line for line in stderr.splitlines() if "odometry.scale_warning" in line]
        if scale == 0.10:
            assert len(warned) == 1 and "% shorter than the wheel odometry's" in warned[0], stderr
            assert str(logs[scale]) in warned[0] and "of straight driving" in warned[0], warned
        else:
            assert not warned, stderr


def test_the_measure_only_watches(perturbed, tmp_path):
    """scale_warning 0 silences the warning; the trajectory is byte for byte the one of the run that warned."""
    root, logs = perturbed
    quiet = tmp_path / "quiet.yaml"
    quiet.write_text("odometry: {scale_warning: 0}\n")
    out = tmp_path / "run"
    done = _hslam("run", logs[0.10], "-o", out, "-c", quiet, "--quiet")
    assert done.returncode == 0, done.stderr
    assert "scale_warning" not in done.stderr
    warned = root / "run-0.1" / "trajectory.tum"
    if not warned.exists():  # this test alone: run the default config here too
        assert _hslam("run", logs[0.10], "-o", tmp_path / "default", "--quiet").returncode == 0
        warned = tmp_path / "default" / "trajectory.tum"
    assert (out / "trajectory.tum").read_bytes() == warned.read_bytes()


def test_lidar_only_runs_measure_no_scale(perturbed, tmp_path):
    root, logs = perturbed
    out = tmp_path / "lidar"
    done = _hslam("run", logs[0.10], "-o", out, "--odometry", "constant_velocity", "--quiet")
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["odom_scale"] is None and "scale_warning" not in done.stderr
