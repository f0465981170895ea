"""Odometry time-offset estimation."""

import numpy as np
import pytest

from hslam.runner.calibration import best_offset, estimate_time_offset
from hslam.config import Config
from hslam.io import open_log


def _turning(tau: float, n: int = 400, seed: int = 0):
    """Heading of a robot turning back and forth, and its odometry delayed by ``tau``."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.1, 0.3, n))
    yaw = lambda s: 0.8 * np.sin(0.7 * s) + 0.3 * np.sin(2.3 * s)  # noqa: E731
    return t, yaw(t) + rng.normal(0, 1e-3, n), yaw(t - tau)


@pytest.mark.parametrize("tau", [-0.15, -0.05, 0.0, 0.08, 0.2])
def test_planted_offset_is_recovered(tau):
    t, slam, odom = _turning(tau)
    # odometry read at stamp + offset should match: offset = +tau undoes a delay of tau
    found, ratio = best_offset(t, slam, odom, max_offset=0.3)
    assert found == pytest.approx(tau, abs=0.015)
    assert (ratio < 0.9) == (tau != 0.0)


def test_no_gain_means_no_offset():
    t, slam, _ = _turning(0.0)
    found, ratio = best_offset(t, slam, slam.copy(), max_offset=0.3)
    assert found == 0.0 and ratio == pytest.approx(1.0)


@pytest.mark.realdata
@pytest.mark.parametrize("name, expected", [("fr079", -0.12), ("intel", 0.0)])
def test_real_logs(datasets, name, expected):
    cfg = Config()
    reader = open_log(datasets / "freiburg" / f"{name}.bag", cfg.reader)
    tau, _ = estimate_time_offset(reader, cfg, seconds=120.0, max_offset=0.3)
    assert tau == pytest.approx(expected, abs=0.02)  # measured: fr079's odometry lags ~0.12 s


def _carmen(path, records: str):
    path.write_text(records)
    return open_log(path, Config().reader)


def test_a_log_with_odometry_in_each_record_is_not_probed(tmp_path, monkeypatch):
    """FLASER records carry their odometry: no offset can apply, so the log's first 120 s are not run
    through local SLAM only to find that out (5 s of the simulated city's 150)."""
    from hslam import pipeline

    monkeypatch.setattr(pipeline.Pipeline, "run", lambda *a, **k: pytest.fail("probed a FLASER log"))
    lines = "".join(f"FLASER 3 1.0 1.0 1.0 {0.1 * i} 0 0 {0.1 * i} 0 0 {i}.0 h {i}.0\n" for i in range(300))
    assert estimate_time_offset(_carmen(tmp_path / "f.clf", lines), Config(), 120.0, 0.3) is None


def test_the_probe_does_not_repeat_the_logs_warnings(tmp_path, caplog):
    """The probe reads the log's head a second time; its bad records were warned about twice."""
    beams = " ".join(["1.5"] * 5)
    text = "".join(f"ODOM {0.1 * i} 0 0 0 0 0 {i}.0 h {i}.0\nRAWLASER1 0 -0.5 1.25 0.25 30.0 0.01 0 5 {beams} 0 "
                   f"{i}.5 h {i}.5\n" for i in range(20))
    text += "RAWLASER1 0 -0.5 1.25 0.25 30.0 0.01 0 x\n"
    reader = _carmen(tmp_path / "r.clf", text)
    with caplog.at_level("WARNING"):
        estimate_time_offset(reader, Config(), 120.0, 0.3)
    assert not caplog.records, caplog.text
    with caplog.at_level("WARNING"):
        list(reader.scans())
    assert len(caplog.records) == 1 and "r.clf:41" in caplog.text, caplog.text
