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
def runs(datasets, tmp_path_factory):
    """Seattle perturbed with odometry 1 % and 10 % long, each run once with the default config:
    ``{scale: (log, run folder, report, stderr)}``."""
    root = tmp_path_factory.mktemp("scale")
    log = datasets / "radish" / "seattle-corrected.log.gz"
    out = {}
    for scale in (0.01, 0.10):
        d = root / f"scale-{scale}"
        done = _hslam("sim", "perturb", log, "-o", d, "--seed", 0, "--scale", scale, "--no-progress")
        assert done.returncode == 0, done.stderr
        run = root / f"run-{scale}"
        done = _hslam("run", d / "log.clf.gz", "-o", run, "--quiet")
        assert done.returncode == 0, done.stderr
        out[scale] = (d / "log.clf.gz", run, json.loads((run / "report.json").read_text()), done.stderr)
    return out


def test_a_wheel_scale_ten_percent_off_is_measured_and_warned_about(runs):
    for scale, (log, _, report, stderr) in runs.items():
        # the odometry reads (1 + scale) m per metre driven: the matches move 1 / (1 + scale) m per odometry metre
        # (measured 0.994 and 0.917: the motion prior holds the matches a little towards the odometry)
        assert report["odom_scale"] == pytest.approx(1.0 / (1.0 + scale), abs=0.015), (scale, report["odom_scale"])
        assert report["odom_scale_path_m"] > 30.0, report["odom_scale_path_m"]
        warned = [line for line in stderr.splitlines() if "odometry.scale_warning" in line]
        if scale == 0.10:
            assert len(warned) == 1 and "% shorter than the wheel odometry's" in warned[0], stderr
            assert str(log) in warned[0] and "of straight driving" in warned[0], warned
        else:
            assert not warned, stderr


def test_the_measure_only_watches(runs, tmp_path, monkeypatch):
    """scale_warning 0 silences the warning, and the trajectory is byte for byte the one of the run that warned;
    a run with the measurement switched off entirely (in process) places every scan where the CLI run did."""
    import numpy as np

    from hslam.config import Config
    from hslam.io import open_log
    from hslam.io.trajectory import read_tum
    from hslam.local_slam import LocalSLAM
    from hslam.runner.slam import run_slam

    log, run, _, _ = runs[0.10]
    quiet = tmp_path / "quiet.yaml"
    quiet.write_text("odometry: {scale_warning: 0}\n")
    out = tmp_path / "run"
    done = _hslam("run", log, "-o", out, "-c", quiet, "--quiet")
    assert done.returncode == 0, done.stderr
    assert "scale_warning" not in done.stderr
    assert (out / "trajectory.tum").read_bytes() == (run / "trajectory.tum").read_bytes()

    cfg = Config()
    measured = run_slam(open_log(log, cfg.reader), cfg)
    monkeypatch.setattr(LocalSLAM, "_measure_scale", lambda self, step, told: None)
    blind = run_slam(open_log(log, cfg.reader), cfg)
    assert measured.calibration["odom_scale"] is not None and blind.calibration["odom_scale"] is None
    assert np.array_equal(measured.T_submap_laser, blind.T_submap_laser)
    assert np.array_equal(measured.submap_poses, blind.submap_poses)
    assert np.allclose(read_tum(run / "trajectory.tum").stamps, measured.stamps, atol=1e-6)


def test_lidar_only_runs_measure_no_scale(runs, tmp_path):
    log = runs[0.10][0]
    out = tmp_path / "lidar"
    done = _hslam("run", log, "-o", out, "--odometry", "constant_velocity", "--quiet")
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["odom_scale"] is None and "scale_warning" not in done.stderr
