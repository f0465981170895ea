"""A logger's no-return value below reader.no_return_range: found, read as no-returns, with a warning."""

from __future__ import annotations

import io
import logging

import numpy as np
import pytest

from hslam.io import ReaderConfig, open_log
from hslam.io.carmen import write_carmen_flaser
from hslam.io.no_return import find_spike
from hslam.preprocess import PreprocessConfig, classify
from hslam.types import Scan

MARK = 51.15  # edmonton's no-return value


def _room_scans(n=80, beams=180, open_beams=range(60, 120), mark=MARK, seed=1):
    """A robot driving down a hall: walls 2-20 m away, and ``open_beams`` looking out of an open end
    that the laser reports as ``mark`` (with its centimetre jitter)."""
    rng = np.random.default_rng(seed)
    scans = []
    for i in range(n):
        r = rng.uniform(2.0, 20.0, beams)
        idx = np.fromiter(open_beams, int)
        r[idx] = mark + rng.integers(-6, 2, idx.size) * 0.01
        scans.append(Scan(index=i, stamp=10.0 + 0.5 * i, ranges=np.round(r, 2), angles=np.zeros(beams),
                          range_max=80.0, odom=np.array([0.1 * i, 0.0, 0.0]), pose=np.array([0.1 * i, 0.0, 0.0]),
                          T_base_laser=np.zeros(3)))
    return scans


def _write(path, scans):
    buf = io.StringIO()
    write_carmen_flaser(buf, scans)
    path.write_text(buf.getvalue())
    return path


def test_a_spike_at_the_top_of_the_readings_on_many_beams_is_found():
    rng = np.random.default_rng(0)
    far = rng.uniform(0.5, 30.0, 20000)
    beams = rng.integers(0, 180, far.size)
    marks = MARK + rng.integers(-6, 2, 600) * 0.01
    spike = find_spike(np.r_[far, marks], np.r_[beams, rng.integers(0, 180, marks.size)])
    assert spike is not None
    assert spike.start == pytest.approx(51.09) and spike.top == pytest.approx(51.16)
    assert spike.fraction == pytest.approx(600 / 20600)


def test_far_returns_that_thin_out_are_no_spike():
    rng = np.random.default_rng(0)
    r = rng.exponential(8.0, 50000)  # a hall: many near returns, ever fewer far ones, the largest ~90 m
    r = r[r < 79.0]
    assert find_spike(r, rng.integers(0, 180, r.size)) is None


def test_one_beam_repeating_its_reading_is_no_spike():
    """A robot standing before one far wall repeats that beam's reading scan after scan."""
    rng = np.random.default_rng(0)
    r = np.r_[rng.uniform(0.5, 10.0, 18000), np.full(400, 25.3)]
    beams = np.r_[rng.integers(0, 180, 18000), np.full(400, 90)]
    assert find_spike(r, beams) is None


def test_a_carmen_logs_no_return_value_becomes_misses_with_a_warning(tmp_path, caplog):
    log = _write(tmp_path / "hall.clf", _room_scans())
    with caplog.at_level(logging.WARNING):
        reader = open_log(log)
        scans = list(reader.scans())
    assert reader.config.no_return_range == pytest.approx(MARK - 0.06)
    assert reader.no_return_found == pytest.approx(MARK - 0.06)
    assert all(s.range_max == pytest.approx(MARK - 0.06) for s in scans)
    hit, miss = classify(scans[0], PreprocessConfig())
    assert miss[60:120].all() and not miss[:60].any() and hit[:60].all()
    warned = [r.getMessage() for r in caplog.records if "no-return value" in r.getMessage()]
    assert len(warned) == 1 and str(log) in warned[0] and "51.09-51.16 m" in warned[0]
    assert "reader.detect_no_return: false" in warned[0]


def test_detection_off_keeps_them_returns(tmp_path):
    log = _write(tmp_path / "hall.clf", _room_scans())
    reader = open_log(log, ReaderConfig(detect_no_return=False))
    scan = next(iter(reader.scans()))
    assert scan.range_max == 80.0
    hit, _ = classify(scan, PreprocessConfig())
    assert hit[60:120].all()


def test_a_log_without_a_marker_is_read_as_before(tmp_path, caplog):
    scans = _room_scans(open_beams=range(0))
    log = _write(tmp_path / "room.clf", scans)
    with caplog.at_level(logging.WARNING):
        reader = open_log(log)
        assert all(s.range_max == 80.0 for s in reader.scans())
    assert reader.no_return_found is None
    assert not [r for r in caplog.records if "no-return" in r.getMessage()]


def test_hslam_info_shows_the_found_limit(tmp_path, capsys):
    from hslam.cli import main

    log = _write(tmp_path / "hall.clf", _room_scans())
    assert main(["info", str(log)]) == 0
    out = capsys.readouterr().out
    assert "no-return at >= 51.09 m (the log's no-return value, found in it" in out


def test_real_logs_edmonton_has_one_and_the_freiburg_logs_none(datasets):
    edmonton = open_log(datasets / "radish" / "edmonton-corrected.log.gz")
    assert edmonton.no_return_found == pytest.approx(51.09)
    for name in ("intel.bag", "fr079.bag", "mit-csail.clf.gz", "fr-clinic.bag"):
        reader = open_log(datasets / "freiburg" / name)
        assert reader.no_return_found is None, name
    for name in ("csail", "seattle", "freiburg-101", "freiburg-campus"):
        reader = open_log(datasets / "radish" / f"{name}-corrected.log.gz")
        assert reader.no_return_found is None, name
