"""Checkpoint and resume: a run killed with SIGKILL at a random point and
continued with ``--resume`` ends with the same outputs as a run left alone."""

import json
import os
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
    state = killed / "checkpoint" / "state.json"
    deadline = time.time() + 120
    while not state.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert state.exists(), "no checkpoint was written"
    time.sleep(random.Random(7).uniform(0.0, 1.0))  # a random point after the first checkpoint
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = json.loads(state.read_text())["scans"]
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


def test_an_old_pickle_checkpoint_is_never_opened(tmp_path):
    """A ``state.pkl`` (what hslam wrote before checkpoints were data only) is refused unread: its
    ``__reduce__`` would create a file."""
    import pickle

    from hslam.config import Config
    from hslam.errors import HslamError
    from hslam.runner.slam import run_slam

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    (tmp_path / "state.pkl").write_bytes(pickle.dumps({"version": 1, "scans": 0, "state": Evil()}))
    with pytest.raises(HslamError, match="written by an older hslam.*rerun without --resume"):
        run_slam(None, Config(), checkpoint_dir=tmp_path, checkpoint_every=10, resume=True)
    assert not marker.exists()


def _killed_run(sim_log, cwd, name="killed"):
    """A run into the relative folder ``name`` under ``cwd``, killed after its first checkpoint."""
    proc = _run(sim_log, "-o", name, "--checkpoint-every", "50", cwd=cwd)
    state = cwd / name / "checkpoint" / "state.json"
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


class _Stop(Exception):
    pass


def _stopped_at(cfg, log, folder, at: int, monkeypatch):
    """Run with a checkpoint every 25 scans, stopped (as by a kill) ``at`` scans in."""
    from hslam.io import open_log
    from hslam.pipeline import Pipeline
    from hslam.runner.slam import run_slam

    real = Pipeline._step

    def step(state, scan):
        if state.store.persistent and len(state.stamps) == at:  # not the time-offset pre-pass's run
            raise _Stop
        real(state, scan)

    with monkeypatch.context() as m:
        m.setattr(Pipeline, "_step", staticmethod(step))
        with pytest.raises(_Stop):
            run_slam(open_log(log, cfg.reader), cfg, checkpoint_dir=folder, checkpoint_every=25)


def _same_result(a, b):
    import numpy as np

    for name in ("stamps", "scan_submap", "T_submap_laser", "submap_poses", "submap_poses_open_loop", "covariance"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(a.grids) == len(b.grids)
    for ga, gb in zip(a.grids, b.grids):
        assert np.array_equal(ga.origin, gb.origin) and np.array_equal(ga.logodds, gb.logodds)
        assert np.array_equal(ga.observed, gb.observed)
        assert (ga.moving is None) == (gb.moving is None)
        assert ga.moving is None or np.array_equal(ga.moving, gb.moving)
    assert [(e[0], e[1], e[2].tolist(), e[3].tolist()) for e in a.edges] == \
        [(e[0], e[1], e[2].tolist(), e[3].tolist()) for e in b.edges]
    key = lambda t: (t.scan, t.i, t.j, t.z.tolist(), t.covariance.tolist(), t.score, t.saliency,  # noqa: E731
                     repr(t.mahalanobis2), t.accepted, t.reason)
    assert [key(t) for t in a.loops] == [key(t) for t in b.loops]


@pytest.mark.parametrize("variant", ["default", "constant_velocity+dynamic"])
def test_resume_at_any_checkpoint_is_the_uninterrupted_run(sim_log, tmp_path, monkeypatch, variant):
    """Stopped after 60, 260 and 530 scans (checkpoints at 50, 250, 525) and resumed in process: the
    result equals the run left alone in every array, grid, edge and loop attempt; the moving layer,
    the constant-velocity source and pending loop matches go through the checkpoint too."""
    import dataclasses

    from hslam.config import Config
    from hslam.io import open_log
    from hslam.runner.slam import run_slam

    cfg = Config()
    if variant != "default":
        cfg = dataclasses.replace(cfg, odometry=dataclasses.replace(cfg.odometry, source="constant_velocity"),
                                  dynamic=dataclasses.replace(cfg.dynamic, enabled=True))
    whole = run_slam(open_log(sim_log, cfg.reader), cfg)
    assert whole.counts["loops_accepted"] > 0 and any(t.reason == "pending" for t in whole.loops) \
        or variant != "default", "the log closes no loops: the test would not cover the loop closer's state"
    for at in (60, 260, 530):
        folder = tmp_path / f"{variant}-{at}"
        _stopped_at(cfg, sim_log, folder, at, monkeypatch)
        resumed = run_slam(open_log(sim_log, cfg.reader), cfg, checkpoint_dir=folder, checkpoint_every=25,
                           resume=True)
        _same_result(resumed, whole)


def test_checkpoint_round_trip_keeps_every_value(sim_log, tmp_path, monkeypatch):
    """to_state -> npz + JSON -> restore -> to_state gives the same tree, array for array."""
    import numpy as np

    from hslam.runner import checkpoint
    from hslam.config import Config
    from hslam.pipeline import Pipeline

    cfg = Config()
    _stopped_at(cfg, sim_log, tmp_path, 400, monkeypatch)
    scans, fields = checkpoint.read(tmp_path)
    assert scans == 400
    state = Pipeline(cfg, checkpoints=checkpoint.Checkpoints(tmp_path, 25))._resume(scans, fields)
    again = tmp_path / "again"
    again.mkdir()
    checkpoint.write(again, state.to_state(), scans)
    assert json.loads((again / "state.json").read_text())["state"] == \
        json.loads((tmp_path / "state.json").read_text())["state"]
    with np.load(tmp_path / checkpoint.npz_name(400)) as a, np.load(again / checkpoint.npz_name(400)) as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k], equal_nan=True), k
