"""hslam batch: manifest parsing and expansion, finished-job detection, the summary plot, and one
batch through a real Dask scheduler with two workers on 127.0.0.1 (simulated logs, a corrupt one)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from hslam.runner.batch import finished_report, job_dir, job_id, load_manifest, result_row
from hslam.cli import main
from hslam.config import load_config
from hslam.errors import ConfigError


def _manifest(tmp_path: Path, data: dict, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _two_logs(tmp_path: Path) -> dict:
    (tmp_path / "logs").mkdir(exist_ok=True)
    return {"logs": [{"path": "logs/a.clf.gz", "ground_truth": "logs/a.tum"},
                     {"path": "logs/b.log", "relations": "logs/b.relations", "name": "bee"}]}


def test_expansion_is_logs_x_configs_x_sweep_product(tmp_path):
    data = _two_logs(tmp_path) | {
        "configs": [{"name": "default"}, {"name": "long", "overrides": {"submaps": {"max_path": 30.0}}}],
        "sweep": {"loops.min_score": [0.5, 0.6, 0.7], "local.min_score": [0.3, 0.4]},
        "loops": False, "retries": 3}
    m = load_manifest(_manifest(tmp_path, data))
    assert len(m.jobs) == 2 * 2 * 3 * 2 and m.retries == 3
    assert len({j.id for j in m.jobs}) == len(m.jobs)
    points = {(j.log.name, j.config_name, j.config.loops.min_score, j.config.local.min_score) for j in m.jobs}
    assert len(points) == 24
    j = next(j for j in m.jobs if j.id == "bee__long__loops.min_score=0.6__local.min_score=0.3")
    assert j.config.submaps.max_path == 30.0 and j.config.loops.min_score == 0.6 and j.config.local.min_score == 0.3
    assert dict(j.sweep) == {"loops.min_score": 0.6, "local.min_score": 0.3}
    default = next(j for j in m.jobs if j.config_name == "default")
    assert default.config.submaps.max_path == load_config().submaps.max_path
    assert "--no-loops" in j.run_args(tmp_path) and "--relations" in j.run_args(tmp_path)
    assert "--ground-truth" not in j.run_args(tmp_path)


def test_relative_paths_resolve_against_the_manifest_folder(tmp_path, monkeypatch):
    sub = tmp_path / "manifests"
    sub.mkdir()
    (tmp_path / "cfg.yaml").write_text("submaps: {max_path: 7.5}\n", encoding="utf-8")
    data = _two_logs(tmp_path) | {"configs": [{"name": "c", "file": "../cfg.yaml",
                                               "overrides": {"loops": {"min_score": 0.9}}}]}
    data["logs"] = [{k: "../" + v if k != "name" else v for k, v in log.items()} for log in data["logs"]]
    path = _manifest(sub, data)
    monkeypatch.chdir(tmp_path / "logs")  # somewhere else: must not matter
    m = load_manifest(path)
    a, b = m.jobs
    assert a.log.path == tmp_path / "logs" / "a.clf.gz" and a.log.ground_truth == tmp_path / "logs" / "a.tum"
    assert a.log.name == "a" and a.log.relations is None and b.log.name == "bee"
    assert b.log.relations == tmp_path / "logs" / "b.relations"
    assert a.config.submaps.max_path == 7.5 and a.config.loops.min_score == 0.9  # file, then overrides


@pytest.mark.parametrize("change, message", [
    ({"logz": []}, "logz: unknown key"),
    ({"logs": [{"path": "x.log", "relation": "x.rel"}]}, "logs[0].relation: unknown key"),
    ({"logs": [{"name": "x"}]}, "logs[0].path: required key is missing"),
    ({"logs": []}, "logs: expected a non-empty list"),
    ({"configs": [{"name": "c", "override": {}}]}, "configs[0].override: unknown key"),
    ({"configs": [{"name": "c", "overrides": {"loops": {"min_scor": 0.5}}}]}, "unknown config key loops.min_scor"),
    ({"configs": [{"name": "c", "overrides": {"loops": {"min_score": "high"}}}]}, "loops.min_score: expected a number"),
    ({"sweep": {"loops.nope": [1, 2]}}, "unknown config key loops.nope"),
    ({"sweep": {"grid.resolution.x": [1]}}, "sweep.grid.resolution.x: resolution is not a config section"),
    ({"sweep": {"loops.min_score": 0.5}}, "sweep.loops.min_score: expected a non-empty list"),
    ({"retries": -1}, "retries: expected an integer >= 0"),
    ({"loops": "yes"}, "loops: expected true or false"),
    ({"logs": [{"path": "a.log"}, {"path": "other/a.log"}]}, "two jobs have the id a__default"),
    ({"configs": [{"name": "c", "file": "missing.yaml"}]}, "no such config file"),
])
def test_bad_manifests_name_the_key(tmp_path, change, message):
    data = {"logs": [{"path": "a.log"}]} | change
    path = _manifest(tmp_path, data)
    with pytest.raises(ConfigError) as e:
        load_manifest(path)
    assert message in str(e.value) and str(path) in str(e.value)


def test_bad_manifest_is_exit_2_with_one_line(tmp_path, capsys):
    path = _manifest(tmp_path, {"logs": [{"path": "a.log"}], "sweeps": {}})
    assert main(["batch", str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sweeps: unknown key" in err


def test_job_id_is_folder_safe_and_stable():
    assert job_id("intel", "my cfg", [("loops.min_score", 0.5)]) == "intel__my_cfg__loops.min_score=0.5"
    assert job_id("a/b", "c", []) == "a_b__c"


def test_job_config_loads_as_the_jobs_config_and_finished_needs_the_same_one(tmp_path):
    m = load_manifest(_manifest(tmp_path, {"logs": [{"path": "a.log"}],
                                           "configs": [{"name": "c", "overrides": {"grid": {"resolution": 0.1}}}]}))
    (job,) = m.jobs
    d = job_dir(tmp_path / "out", job)
    d.mkdir(parents=True)
    (d / "job_config.yaml").write_text(job.config_text(d), encoding="utf-8")
    assert load_config(d / "job_config.yaml") == job.config
    assert finished_report(job, tmp_path / "out") is None  # no report yet
    (d / "report.json").write_text('{"wall_s": 1.0, "scans"', encoding="utf-8")
    assert finished_report(job, tmp_path / "out") is None  # truncated report
    (d / "report.json").write_text(json.dumps({"wall_s": 1.0, "scans": 5}), encoding="utf-8")
    assert finished_report(job, tmp_path / "out") == {"wall_s": 1.0, "scans": 5}
    changed = load_manifest(_manifest(tmp_path, {"logs": [{"path": "a.log"}], "loops": False,
                                                 "configs": [{"name": "c", "overrides": {"grid": {"resolution": 0.1}}}]}))
    assert finished_report(changed.jobs[0], tmp_path / "out") is None  # same id, other command


def test_summary_plot_prefers_relations_and_marks_failures(tmp_path):
    from matplotlib.figure import Figure

    from hslam.plotting import plot_batch_summary

    m = load_manifest(_manifest(tmp_path, {"logs": [{"path": "a.log"}, {"path": "b.log"}],
                                           "configs": [{"name": "x"}, {"name": "y"}]}))
    reports = [{"relations": {"all": {"trans_abs_mean": 0.1 * (i + 1)}}, "ground_truth": {"ate_closed":
               {"rmse_aligned": 9.0}}, "wall_s": 10.0 + i} for i in range(3)]
    rows = [result_row(j, "ok", r) for j, r in zip(m.jobs, reports)] + [result_row(m.jobs[3], "failed", {}, 2, "boom")]
    ax = Figure().add_subplot()
    plot_batch_summary(ax, rows)
    heights = [p.get_height() for p in ax.patches]
    assert heights == pytest.approx([0.1, 0.2, 0.3, 0.0])
    assert "relations" in ax.get_ylabel()
    assert [t.get_text() for t in ax.get_xticklabels()] == ["a", "b"]
    assert ax.patches[2].get_x() - ax.patches[1].get_x() > 1.0  # a gap between the logs


# --- a real cluster ---------------------------------------------------------------------------

@pytest.fixture
def scheduler(tmp_path):
    """A dask scheduler and two single-thread workers on 127.0.0.1, torn down afterwards."""
    from dask.distributed import Client

    info = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(info)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 30
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(info.read_text())["address"]
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "2",
                                       "--nthreads", "1", "--no-dashboard", "--memory-limit", "0",
                                       "--local-directory", str(tmp_path / "dask-worker")],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=40)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


def _sim(out: Path, seed: int) -> None:
    assert main(["sim", "office", "--scans", "200", "--seed", str(seed), "-o", str(out), "--format", "carmen",
                 "--no-progress"]) == 0


def _rows(out: Path) -> dict[str, dict]:
    with open(out / "results.csv", newline="", encoding="utf-8") as f:
        return {r["id"]: r for r in csv.DictReader(f)}


def test_batch_on_a_real_scheduler_retries_failures_and_skips_finished_jobs(tmp_path, scheduler, capsys):
    _sim(tmp_path / "a", 0)
    _sim(tmp_path / "b", 1)
    (tmp_path / "corrupt.clf").write_bytes(bytes(range(256)) * 8)
    fast = {"output": {"figures": False, "write_submaps": False}}
    data = {"logs": [{"path": f"{n}/log.clf.gz", "ground_truth": f"{n}/ground_truth.tum", "name": n} for n in "ab"],
            "configs": [{"name": "default", "overrides": fast},
                        {"name": "short", "overrides": fast | {"submaps": {"max_path": 5.0}}}]}
    good = _manifest(tmp_path, data)
    with_bad = _manifest(tmp_path, data | {"logs": data["logs"] + [{"path": "corrupt.clf"}]}, "bad.yaml")
    out = tmp_path / "out"
    capsys.readouterr()

    assert main(["batch", str(with_bad), "-o", str(out), "--scheduler", scheduler]) == 1
    printed = capsys.readouterr().out
    rows = _rows(out)
    assert set(rows) == {"a__default", "a__short", "b__default", "b__short", "corrupt__default", "corrupt__short"}
    for name in ("a__default", "a__short", "b__default", "b__short"):
        r = rows[name]
        assert r["status"] == "ok" and r["attempts"] == "1" and r["error"] == "" and r["scans"] == "200"
        assert 0.0 < float(r["ate_closed_m"]) < 0.5 and float(r["wall_s"]) > 0 and float(r["peak_rss_mb"]) > 50
        assert r["rel_all_trans_mean_m"] == ""  # no relations given
        assert (out / "runs" / name / "report.json").is_file()
        assert (out / "runs" / name / "job_config.yaml").is_file()
    assert int(rows["a__short"]["submaps"]) > int(rows["a__default"]["submaps"])  # the override reached the run
    for name in ("corrupt__default", "corrupt__short"):
        r = rows[name]
        assert r["status"] == "failed" and r["attempts"] == "1"  # refused (exit 2): not retried
        assert "corrupt.clf" in r["error"] and "unknown log format" in r["error"]
    assert "4 ok, 0 skipped" in printed and "2 failed" in printed
    results = json.loads((out / "results.json").read_text())
    assert [r["id"] for r in results] == list(rows) and (out / "summary.png").stat().st_size > 1000

    assert main(["batch", str(good), "-o", str(out), "--scheduler", scheduler]) == 0
    assert "0 ok, 4 skipped" in capsys.readouterr().out
    assert {r["status"] for r in _rows(out).values()} == {"skipped-done"}
    assert _rows(out)["a__default"]["ate_closed_m"] == rows["a__default"]["ate_closed_m"]  # from the old report


def test_a_crash_is_retried_and_a_refused_input_is_not(tmp_path, monkeypatch):
    """retries are for runs that crashed or were killed; exit status 2 is hslam refusing its input,
    which a retry would refuse again (the corrupt log above ran twice)."""
    from hslam.runner import batch

    codes = []

    def fake(cmd, **kw):
        rc = codes.pop(0)
        if rc == 0:
            (tmp_path / "j" / "report.json").write_text('{"wall_s": 1.0}')
        return subprocess.CompletedProcess(cmd, rc, "", f"hslam: error: exit {rc}\n")

    monkeypatch.setattr(batch.subprocess, "run", fake)
    codes[:] = [1, 0]
    assert batch.run_job_task(["run", "x"], str(tmp_path / "j"), "", 3) | {"report": None} == \
        {"status": "ok", "attempts": 2, "error": "", "report": None}
    codes[:] = [2, 0]
    out = batch.run_job_task(["run", "x"], str(tmp_path / "j"), "", 3)
    assert out["status"] == "failed" and out["attempts"] == 1 and out["error"] == "hslam: error: exit 2"
    codes[:] = [1, 1, -9]
    out = batch.run_job_task(["run", "x"], str(tmp_path / "j"), "", 2)
    assert out["status"] == "failed" and out["attempts"] == 3 and not codes


def test_missing_inputs_are_refused_before_anything_runs(tmp_path, capsys):
    """A typo in one of many paths: found before the cluster starts, not after hours of the other runs."""
    (tmp_path / "a.clf").write_text("FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 h 1.0\n")
    data = {"logs": [{"path": "a.clf", "ground_truth": "a.tum"}, {"path": "b.clf"}, {"path": "a.clf", "name": "c"}]}
    m = _manifest(tmp_path, data)
    out = tmp_path / "out"
    assert main(["batch", str(m), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "2 input files not found" in err and "a.tum" in err and "b.clf" in err and "nothing was run" in err
    assert not out.exists()
    assert main(["batch", str(m), "-o", str(out), "--dry-run"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in listed] == ["missing", "missing", "run"], listed
