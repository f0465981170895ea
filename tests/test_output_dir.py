"""``-o DIR``: checked before any work (a file there fails at once, exit 2, one line); a non-empty
folder is refused unless ``--overwrite``, which removes an earlier run's outputs and nothing else;
``run.json`` says what the outputs were made from; ``--resume`` uses its own non-empty folder."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pytest

from hslam import __version__
from hslam.cli import main
from hslam.config import Config
from hslam.errors import HslamError
from hslam.runner.job import run_job
from hslam.runner.outputs import OUTPUT_FILES, check_output_dir, clear_outputs

SCANS = 120


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("office")
    assert main(["sim", "office", "-o", str(d), "--seed", "2", "--scans", str(SCANS), "--format", "carmen",
                 "--no-progress"]) == 0
    return d / "log.clf.gz"


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("hslam: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_output_is_a_file_fails_before_any_work(log, tmp_path, capsys, monkeypatch):
    target = tmp_path / "results.txt"
    target.write_text("mine\n")

    def no_work(*a, **k):
        raise AssertionError("the log was opened although -o is a file")

    monkeypatch.setattr("hslam.runner.job.open_log", no_work)
    t0 = time.perf_counter()
    assert main(["run", str(log), "-o", str(target), "--quiet"]) == 2
    assert time.perf_counter() - t0 < 5.0
    assert "is a file, not a folder" in _error(capsys) and target.read_text() == "mine\n"
    assert main(["run", str(log), "-o", str(target / "sub"), "--quiet"]) == 2  # a file on the way
    assert "is a file" in _error(capsys)
    for cmd in (["map", str(log)], ["demo", "--scans", "10"], ["batch", str(log)]):
        assert main([*cmd, "-o", str(target)]) == 2, cmd
        assert "is a file, not a folder" in _error(capsys)


def test_non_empty_folder_is_refused_and_left_alone(log, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine\n")
    assert main(["run", str(log), "-o", str(tmp_path), "--quiet"]) == 2
    err = _error(capsys)
    assert "not empty (1 entry: notes.txt)" in err and "--overwrite" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_rerun_into_an_old_output_folder(log, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(log), "-o", str(out), "--quiet"]) == 0
    assert main(["run", str(log), "-o", str(out), "--quiet", "--no-loops"]) == 2  # refused: an earlier run's
    assert "not empty" in _error(capsys)
    # Plant what an earlier, longer run would leave, and a user's own files beside them.
    for k in range(34):
        np.savez(out / "submaps" / f"{k:04d}.npz", x=np.zeros(1))
    (out / "submaps" / "my_notes.txt").write_text("mine\n")
    (out / "notes.txt").write_text("mine\n")
    (out / "mine").mkdir()
    (out / "mine" / "report.json").write_text("{}\n")
    (out / "map_moving.png").write_bytes(b"old")          # written only with dynamic.enabled, off in this re-run
    (out / ".trajectory.tum.x1y2.tmp").write_text("cut")  # a killed run's temporary file
    layer_off = tmp_path / "layer_off.yaml"
    layer_off.write_text("dynamic: {enabled: false}\n")
    assert main(["run", str(log), "-o", str(out), "--quiet", "--overwrite", "-c", str(layer_off)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert len(list((out / "submaps").glob("*.npz"))) == report["submaps"] < 34
    assert (out / "submaps" / "my_notes.txt").read_text() == "mine\n"
    assert (out / "notes.txt").read_text() == "mine\n" and (out / "mine" / "report.json").read_text() == "{}\n"
    assert not (out / "map_moving.png").exists() and not (out / ".trajectory.tum.x1y2.tmp").exists()


def test_clear_outputs_removes_only_hslam_files(tmp_path):
    for name in OUTPUT_FILES:
        (tmp_path / name).write_text("old")
    (tmp_path / "submaps").mkdir()
    (tmp_path / "submaps" / "0000.npz").write_bytes(b"old")
    (tmp_path / "checkpoint").mkdir()
    (tmp_path / "checkpoint" / "job.json").write_text("{}")
    (tmp_path / "run.py").write_text("mine")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "map.png").write_text("mine")
    removed = clear_outputs(tmp_path, keep=[tmp_path / "config.yaml"])  # an input that sits there
    assert "checkpoint/job.json" in removed and "submaps/0000.npz" in removed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.yaml", "data", "run.py"]
    (tmp_path / "checkpoint").mkdir()  # an interrupted run's checkpoint beside a user's file: only the run's go
    for name in ("job.json", "state.json", "state-0000040.npz", ".state.json.ab12.tmp", "notes.txt"):
        (tmp_path / "checkpoint" / name).write_text("x")
    assert sorted(clear_outputs(tmp_path, keep=[tmp_path / "config.yaml"])) == ["checkpoint/.state.json.ab12.tmp", "checkpoint/job.json",
                                               "checkpoint/state-0000040.npz", "checkpoint/state.json"]
    assert [p.name for p in (tmp_path / "checkpoint").iterdir()] == ["notes.txt"]
    assert (tmp_path / "data" / "map.png").read_text() == "mine"


def test_inputs_inside_the_folder_do_not_count(log, tmp_path):
    # As hslam batch does: the job's config file sits in the job's output folder.
    cfg = tmp_path / "job_config.yaml"
    cfg.write_text("submaps:\n  max_path: 15.0\n")
    check_output_dir(tmp_path, keep=[cfg])
    with pytest.raises(HslamError, match="not empty"):
        check_output_dir(tmp_path)
    assert main(["run", str(log), "-c", str(cfg), "-o", str(tmp_path), "--quiet", "--no-loops"]) == 0
    assert cfg.read_text() == "submaps:\n  max_path: 15.0\n"


def test_run_json(log, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(log), "-o", str(out), "--quiet", "--no-loops"]) == 0
    info = json.loads((out / "run.json").read_text())
    data = log.read_bytes()
    assert info["log"]["path"] == str(log.resolve()) and info["log"]["size_bytes"] == len(data)
    assert info["log"]["head_sha256"] == hashlib.sha256(data[:1 << 20]).hexdigest()
    assert info["config_sha256"] == hashlib.sha256((out / "config.yaml").read_bytes()).hexdigest()
    assert info["hslam_version"] == __version__
    assert info["command"] == ["hslam", "run", str(log), "-o", str(out), "--quiet", "--no-loops"]
    assert "run.json" in json.loads((out / "report.json").read_text())["files"]


def test_resume_uses_its_non_empty_folder(log, tmp_path):
    out = tmp_path / "out"

    def crash_after(n):
        seen = [0]

        def progress(k):
            seen[0] += k
            if seen[0] >= n:
                raise KeyboardInterrupt

        return progress

    with pytest.raises(KeyboardInterrupt):
        run_job(log, Config(), out, loops=False, checkpoint_every=40, progress=crash_after(90))
    assert (out / "checkpoint" / "job.json").is_file()
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["resume_command"] == ["hslam", "run", "--resume", str(out), "--quiet"]
    assert len((out / "trajectory.tum").read_text().splitlines()) == SCANS


def test_demo_refuses_a_non_empty_folder_and_overwrites(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine\n")
    assert main(["demo", "-o", str(tmp_path), "--scans", "60", "--quiet"]) == 2
    assert "not empty" in _error(capsys)
    assert main(["demo", "-o", str(tmp_path), "--scans", "60", "--quiet", "--overwrite"]) == 0
    assert main(["demo", "-o", str(tmp_path), "--scans", "60", "--quiet", "--overwrite"]) == 0
    assert (tmp_path / "notes.txt").read_text() == "mine\n" and (tmp_path / "sim" / "log.clf.gz").is_file()


def test_batch_jobs_overwrite_their_own_folder():
    from hslam.runner.batch import Job, LogSpec

    job = Job("j", LogSpec("a", Path("a.log")), "default", (), Config(), True)
    assert "--overwrite" in job.run_args(Path("out/runs/j"))


def test_a_run_killed_before_it_wrote_anything_leaves_a_folder_the_next_run_takes(log, tmp_path, capsys):
    """A run killed hard (SIGKILL, a closed terminal) leaves its lock file and .incomplete, nothing else: the
    next run into the folder was refused as 'not empty (2 entries: .incomplete, .lock)'. Those two are
    hslam's own files, not outputs (a live holder of the lock is refused on its own). Beside real outputs
    the refusal says they are an unfinished run's."""
    from hslam.io.atomic import INCOMPLETE_NAME, LOCK_NAME

    out = tmp_path / "killed"
    out.mkdir()
    (out / LOCK_NAME).write_text("999999\n")
    (out / INCOMPLETE_NAME).write_text("hslam run in progress (pid 999999)\n")
    assert main(["run", str(log), "-o", str(out), "--quiet"]) == 0
    assert (out / "report.json").is_file() and not (out / INCOMPLETE_NAME).exists()
    capsys.readouterr()
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / INCOMPLETE_NAME).write_text("hslam run in progress\n")
    (partial / "trajectory.tum").write_text("")
    assert main(["run", str(log), "-o", str(partial), "--quiet"]) == 2
    err = _error(capsys)
    assert "(1 entry: trajectory.tum; .incomplete marks them as an unfinished run's)" in err


def test_json_outputs_are_strict_json(tmp_path):
    """report.json, run.json and a batch's results.json go through atomic_write_json: a NaN or an
    infinity (a metric over no relation, a figure of an empty run) is null, never the bare NaN that
    strict parsers refuse."""
    from hslam.io.atomic import atomic_write_json

    path = tmp_path / "r.json"
    atomic_write_json(path, {"a": float("nan"), "b": [1.0, float("inf"), {"c": -float("inf")}], "d": np.float64("nan"),
                             "e": (2, "x")})
    assert json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON")) == \
        {"a": None, "b": [1.0, None, {"c": None}], "d": None, "e": [2, "x"]}


def test_an_unknown_flag_is_named_in_its_subcommand_usage(capsys):
    """``hslam run LOG --bogus`` printed the top-level usage (``hslam [-h] [--version] ...``)."""
    with pytest.raises(SystemExit) as e:
        main(["run", "x.log", "--bogus"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "usage: hslam run" in err and "hslam run: error: unrecognized arguments: --bogus" in err
