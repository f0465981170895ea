"""``hslam sim`` and ``hslam sim perturb`` as a user runs them: ``-o DIR`` follows ``hslam run``'s
rules (a file, an unwritable place, a non-empty folder without ``--overwrite``: one line, exit 2,
checked before any work), ``--carmen-name`` names a file of its own, and the progress bar is drawn
only on a terminal (tests/test_tty.py: it is drawn there)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hslam.cli import main
from hslam.io.carmen import write_carmen_flaser
from hslam.types import Scan

SCANS = "10"


@pytest.fixture
def corrected(tmp_path) -> Path:
    """A tiny corrected CARMEN log (FLASER pose fields differ from the odometry)."""
    angles = np.radians(np.arange(-90.0, 90.5, 1.0))
    scans = [Scan(index=i, stamp=100.0 + i, angles=angles, ranges=np.full(181, 3.0), range_min=0.0,
                  range_max=80.0, odom=np.array([0.1 * i, 0.0, 0.0]), pose=np.array([0.1 * i, 0.01 * i, 0.0]))
             for i in range(20)]
    path = tmp_path / "corrected.log"
    with open(path, "w", encoding="ascii") as f:
        write_carmen_flaser(f, scans)
    return path


def one_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("hslam: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def sim(out, *extra) -> int:
    return main(["sim", "office", "-o", str(out), "--scans", SCANS, "--no-progress", *extra])


def perturb(log, out, *extra) -> int:
    return main(["sim", "perturb", str(log), "-o", str(out), *extra])


def test_output_is_a_file(tmp_path, corrected, capsys):
    target = tmp_path / "afile"
    target.write_text("mine\n")
    for run in (lambda o: sim(o), lambda o: perturb(corrected, o)):
        assert run(target) == 2
        err = one_error(capsys)
        assert err == f"hslam: error: -o {target}: is a file, not a folder (give a folder for the outputs)"
        assert run(target / "sub") == 2  # a file on the way
        assert "is a file, not a folder" in one_error(capsys)
    assert target.read_text() == "mine\n"


def test_output_that_cannot_be_written(tmp_path, corrected, capsys):
    for run in (lambda o: sim(o), lambda o: perturb(corrected, o)):
        assert run("/proc/x") == 2
        assert one_error(capsys).startswith("hslam: error: -o /proc/x: cannot write there (")


def test_a_bad_log_leaves_no_folder_behind(tmp_path, capsys):
    raw = tmp_path / "raw.log"
    raw.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\n")
    assert perturb(raw, tmp_path / "p") == 2
    one_error(capsys)
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("name", ["ground_truth.tum", "log.bag", "moving_objects.csv", "scenario.yaml",
                                  "world_segments.csv", ".lock", ".incomplete", "", ".", "..", "sub/log.clf",
                                  "../log.clf"])
def test_a_carmen_name_that_is_no_file_of_its_own_is_refused(name, tmp_path, corrected, capsys):
    for run in (lambda o: sim(o, "--carmen-name", name), lambda o: perturb(corrected, o, "--carmen-name", name)):
        assert run(tmp_path / "o") == 2
        assert "--carmen-name" in one_error(capsys)
        assert not (tmp_path / "o").exists() and not (tmp_path / "log.clf").exists()


def _files(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


SIM_FILES = ["ground_truth.tum", "log.bag", "log.clf.gz", "scenario.yaml", "world_segments.csv"]


def test_a_non_empty_folder_is_refused_and_left_alone(tmp_path, corrected, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "report.json").write_text("{}\n")  # a finished hslam run's, say
    for run in (lambda: sim(out), lambda: perturb(corrected, out)):
        assert run() == 2
        err = one_error(capsys)
        assert "the folder is not empty (1 entry: report.json)" in err and "--overwrite" in err
        assert _files(out) == ["report.json"]


def test_overwrite_replaces_an_earlier_sims_files_and_keeps_the_rest(tmp_path, corrected):
    out = tmp_path / "o"
    assert sim(out, "--moving-objects", "--seed", "1") == 0
    assert _files(out) == sorted([*SIM_FILES, "moving_objects.csv"])
    first = (out / "log.clf.gz").read_bytes()
    (out / "notes.txt").write_text("mine\n")
    (out / ".log.bag.x1y2.tmp").write_text("a killed sim's\n")
    assert sim(out, "--seed", "5") == 2  # not empty
    assert sim(out, "--seed", "5", "--overwrite") == 0
    assert _files(out) == sorted([*SIM_FILES, "notes.txt"])  # no moving_objects.csv beside the new log
    assert (out / "log.clf.gz").read_bytes() != first and (out / "notes.txt").read_text() == "mine\n"
    # perturb into the same folder: sim's files it does not write go too, its own LOG inside stays
    log = out / corrected.name
    log.write_bytes(corrected.read_bytes())
    assert perturb(log, out, "--overwrite") == 0
    assert _files(out) == ["corrected.log", "ground_truth.tum", "log.clf.gz", "notes.txt"]


def test_the_log_inside_the_folder_does_not_count(tmp_path, corrected):
    assert perturb(corrected, tmp_path) == 0  # tmp_path holds corrected.log only
    assert _files(tmp_path) == ["corrected.log", "ground_truth.tum", "log.clf.gz"]


def test_the_suite_regenerates_its_cache_over_a_partial_one(tmp_path):
    from hslam.runner import suite

    s = suite.Settings(tmp_path, tmp_path / "out", tmp_path / "cache", None, tmp_path / "city.yaml", None)
    for case in (suite.Case("sim", "office", 0), suite.Case("radish", "edmonton", 1)):
        assert "--overwrite" in suite.generate_command(case, s)


def test_no_progress_bar_into_a_pipe(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hslam", "sim", "office", "-o", str(tmp_path / "o"), "--scans", "30",
                        "--format", "carmen"], capture_output=True, text=True, cwd=Path(__file__).parents[1],
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # no "0%|          | 0/30 ..."
