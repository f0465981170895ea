"""Checkpoint and resume: a run killed with SIGKILL at a random point and
continued with ``--resume`` ends with the same outputs as a run left alone."""

import os
import pickle
import random
import signal
import subprocess
import sys
import time

import pytest

from hslam.cli import main

FILES = ["trajectory.tum", "trajectory_open_loop.tum", "loops.csv", "graph.g2o", "map.pgm"]


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("resume_sim")
    assert main(["sim", "office", "-o", str(d), "--scans", "700", "--seed", "5", "--format", "carmen",
                 "--no-progress"]) == 0
    return d / "log.clf.gz"


def _run(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "hslam", "run", *map(str, args), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kw)


def test_kill_9_then_resume_gives_the_same_outputs(sim_log, tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert _run(sim_log, "-o", whole, "--checkpoint-every", "50").wait(timeout=300) == 0
    assert not (whole / "checkpoint").exists(), "a finished run removes its checkpoint"

    proc = _run(sim_log, "-o", killed, "--checkpoint-every", "50")
    state = killed / "checkpoint" / "state.pkl"
    deadline = time.time() + 120
    while not state.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert state.exists(), "no checkpoint was written"
    time.sleep(random.Random(7).uniform(0.0, 1.0))  # a random point after the first checkpoint
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with open(state, "rb") as f:
        done = pickle.load(f)["scans"]
    assert 0 < done < 700, f"the kill came too late to test anything (checkpoint at {done})"
    assert not (killed / "trajectory.tum").exists()

    resumed = subprocess.run([sys.executable, "-m", "hslam", "run", "--resume", str(killed), "--quiet"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    for name in FILES:
        assert (killed / name).read_bytes() == (whole / name).read_bytes(), name


def test_resume_without_checkpoint_is_one_clear_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "hslam", "run", "--resume", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "no checkpoint" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_a_crafted_checkpoint_cannot_run_code(tmp_path):
    """A ``state.pkl`` whose ``__reduce__`` calls ``os.system`` is refused, and nothing runs."""
    import os
    import pickle

    from hslam.config import Config
    from hslam.errors import HslamError
    from hslam.pipeline import CHECKPOINT, Pipeline

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    (tmp_path / CHECKPOINT).write_bytes(pickle.dumps({"version": 1, "scans": 0, "state": Evil()}))
    with pytest.raises(HslamError, match="os|posix|system"):
        Pipeline(Config(), checkpoint_dir=tmp_path, checkpoint_every=10)._resume()
    assert not marker.exists()
    (tmp_path / CHECKPOINT).write_bytes(pickle.dumps({"version": 1, "state": [1, 2]}))
    with pytest.raises(HslamError, match="not an hslam checkpoint"):
        Pipeline(Config(), checkpoint_dir=tmp_path, checkpoint_every=10)._resume()


def _killed_run(sim_log, cwd, name="killed"):
    """A run into the relative folder ``name`` under ``cwd``, killed after its first checkpoint."""
    proc = _run(sim_log, "-o", name, "--checkpoint-every", "50", cwd=cwd)
    state = cwd / name / "checkpoint" / "state.pkl"
    deadline = time.time() + 120
    while not state.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert state.exists(), "no checkpoint was written"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return cwd / name


def _resume(folder, cwd=None):
    return subprocess.run([sys.executable, "-m", "hslam", "run", "--resume", str(folder), "--quiet"],
                          capture_output=True, text=True, timeout=300, cwd=cwd)


def test_resume_from_another_directory_and_refusals(sim_log, tmp_path):
    import json
    import shutil

    (tmp_path / "a").mkdir()
    folder = _killed_run(sim_log, tmp_path / "a")
    # the run was started with a relative -o inside a/; resumed from elsewhere it finds its spilled submaps
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    job = copy / "checkpoint" / "job.json"
    original = job.read_text()

    data = json.loads(original)
    data["config"]["grid"]["p_hit"] = 0.8  # an edited config
    job.write_text(json.dumps(data))
    r = _resume(copy)
    assert r.returncode == 2 and "config was changed" in r.stderr and "Traceback" not in r.stderr

    job.write_text('{"log": 3}')  # a malformed job
    r = _resume(copy)
    assert r.returncode == 2 and "'log' is missing or not a str" in r.stderr and "Traceback" not in r.stderr

    other = tmp_path / "other.clf.gz"  # the log changed under the run
    other.write_bytes(sim_log.read_bytes()[:-1000])
    data = json.loads(original)
    data["log"] = str(other)
    job.write_text(json.dumps(data))
    r = _resume(copy)
    assert r.returncode == 2 and "is not the log this run started on" in r.stderr

    job.write_text(original)
    r = _resume(copy, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (copy / "trajectory.tum").exists()
