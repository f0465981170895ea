"""Batches of runs: a manifest of logs x configs (x parameter sweep), run on Dask.

Manifest (YAML; unknown keys are rejected with their key path; relative
paths are resolved against the manifest's folder)::

    logs:                       # required, non-empty
      - path: intel.bag         # any log ``hslam run`` reads
        relations: intel.relations   # optional: Kuemmerle et al. 2009 metric
        ground_truth: truth.tum      # optional: ATE
        name: intel             # optional (default: the file name without suffixes)
    configs:                    # optional (default: one config "default", the built-in defaults)
      - name: default
      - name: short-submaps
        file: ../configs/indoor.yaml       # optional run config
        overrides: {submaps: {max_path: 20.0}}   # optional nested keys on top of it
    sweep:                      # optional: dotted key -> values, cartesian product on each config
      loops.min_score: [0.5, 0.6]
    loops: true                 # optional: false = hslam run --no-loops
    retries: 1                  # optional: extra attempts of a run that crashed (not of one that
                                #   refused its input with exit status 2: that would fail again)

Each job (log x config x sweep point) has a stable id and runs
``python -m hslam run`` in a subprocess inside a Dask task, in its own folder
``DIR/runs/<id>/`` with its resolved config in ``job_config.yaml``. A job
whose folder holds a ``report.json`` and the same ``job_config.yaml`` is
finished and skipped when the batch runs again.
"""

from __future__ import annotations

import itertools
import json
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


from ..config import Config, dump_config, load_config
from ..errors import ConfigError
from ..io.atomic import INCOMPLETE_NAME, atomic_write_json, atomic_write_text
from ..options import from_dict, read_yaml, short, to_dict

_TOP_KEYS = {"logs": True, "configs": False, "sweep": False, "loops": False, "retries": False}
_LOG_KEYS = {"path": True, "relations": False, "ground_truth": False, "name": False}
_CONFIG_KEYS = {"name": True, "file": False, "overrides": False}


@dataclass(frozen=True)
class LogSpec:
    name: str
    path: Path
    relations: Path | None = None
    ground_truth: Path | None = None


@dataclass(frozen=True)
class Job:
    id: str
    log: LogSpec
    config_name: str
    sweep: tuple[tuple[str, object], ...]  # (dotted key, value) in manifest order
    config: Config
    loops: bool

    def run_args(self, out: Path) -> list[str]:
        """``hslam run`` arguments (after ``python -m hslam``) writing into ``out``."""
        # --overwrite: the job folder is the batch's; a rerun replaces an earlier attempt's outputs
        args = ["run", str(self.log.path), "-c", str(out / "job_config.yaml"), "-o", str(out), "--quiet",
                "--overwrite"]
        if not self.loops:
            args.append("--no-loops")
        if self.log.relations is not None:
            args += ["--relations", str(self.log.relations)]
        if self.log.ground_truth is not None:
            args += ["--ground-truth", str(self.log.ground_truth)]
        return args

    def config_text(self, out: Path) -> str:
        """``job_config.yaml``: the resolved config, headed by the command that uses it."""
        return f"# hslam batch job {self.id}: hslam {' '.join(self.run_args(out))}\n" + dump_config(self.config)

    def inputs(self) -> list[Path]:
        """The files the job reads: the log and its references."""
        return [p for p in (self.log.path, self.log.relations, self.log.ground_truth) if p is not None]


@dataclass(frozen=True)
class Manifest:
    path: Path
    jobs: tuple[Job, ...]
    retries: int

    def missing(self) -> list[Path]:
        """Input files of the jobs that do not exist here, each once, in manifest order."""
        return list(dict.fromkeys(p for job in self.jobs for p in job.inputs() if not p.exists()))


def _mapping(data, spec: dict[str, bool], where: str) -> dict:
    """``data`` checked as a mapping with the keys of ``spec`` (key -> required)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {short(data)}")
    unknown = sorted(set(map(str, data)) - set(spec))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(spec))})".lstrip("."))
    missing = [k for k, required in spec.items() if required and k not in data]
    if missing:
        raise ConfigError(f"{where}.{missing[0]}: required key is missing".lstrip("."))
    return data


def _list(data, where: str) -> list:
    if not isinstance(data, list) or not data:
        raise ConfigError(f"{where}: expected a non-empty list, got {short(data)}")
    return data


def _path(value, base: Path, where: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: expected a path, got {short(value)}")
    return (base / Path(value).expanduser()).resolve()


def _logs(data, base: Path) -> list[LogSpec]:
    logs = []
    for i, entry in enumerate(_list(data, "logs")):
        where = f"logs[{i}]"
        entry = _mapping(entry, _LOG_KEYS, where)
        path = _path(entry["path"], base, f"{where}.path")
        refs = {k: _path(entry[k], base, f"{where}.{k}") for k in ("relations", "ground_truth") if k in entry}
        logs.append(LogSpec(name=str(entry.get("name") or path.name.split(".")[0]), path=path, **refs))
    return logs


def _merge(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` applied key by key into nested mappings."""
    out = dict(base)
    for k, v in overrides.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _configs(data, base: Path) -> list[tuple[str, dict]]:
    """``(name, config as plain data)`` per entry of ``configs``."""
    entries = []
    for i, entry in enumerate(_list(data, "configs")):
        where = f"configs[{i}]"
        entry = _mapping(entry, _CONFIG_KEYS, where)
        cfg = load_config(_path(entry["file"], base, f"{where}.file")) if "file" in entry else Config()
        overrides = entry.get("overrides") or {}
        if not isinstance(overrides, dict):
            raise ConfigError(f"{where}.overrides: expected a mapping, got {short(overrides)}")
        entries.append((str(entry["name"]), _merge(to_dict(cfg), overrides)))
    return entries


def _set_dotted(data: dict, key: str, value, full: str = "") -> dict:
    """A copy of nested ``data`` with dotted ``key`` set to ``value``."""
    head, _, rest = key.partition(".")
    if not rest:
        return {**data, head: value}
    inner = data.get(head)
    if not isinstance(inner, dict):
        raise ConfigError(f"sweep.{full or key}: {head} is not a config section")
    return {**data, head: _set_dotted(inner, rest, value, full or key)}


def _sweep_points(data) -> list[tuple[tuple[str, object], ...]]:
    if data is None:
        return [()]
    if not isinstance(data, dict):
        raise ConfigError(f"sweep: expected a mapping of dotted keys to lists, got {short(data)}")
    for key, values in data.items():
        _list(values, f"sweep.{key}")
    keys = [str(k) for k in data]
    return [tuple(zip(keys, combo)) for combo in itertools.product(*data.values())]


def job_id(log: str, config: str, sweep) -> str:
    """``log__config[__key=value...]`` with characters unsafe in a folder name replaced by ``_``."""
    text = "__".join([log, config] + [f"{k}={v}" for k, v in sweep])
    return re.sub(r"[^A-Za-z0-9._=+-]", "_", text)


def load_manifest(path: str | Path) -> Manifest:
    """Parse and expand a manifest; every job's config is validated here, before anything runs."""
    path = Path(path)
    data = read_yaml(path, "manifest")
    try:
        return _expand(path, _mapping(data, _TOP_KEYS, ""))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def _expand(path: Path, data: dict) -> Manifest:
    base = path.resolve().parent
    loops, retries = data.get("loops", True), data.get("retries", 1)
    if not isinstance(loops, bool):
        raise ConfigError(f"loops: expected true or false, got {short(loops)}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ConfigError(f"retries: expected an integer >= 0, got {short(retries)}")
    logs = _logs(data["logs"], base)
    configs = _configs(data.get("configs") or [{"name": "default"}], base)
    points = _sweep_points(data.get("sweep"))
    jobs, seen = [], {}
    for log, (name, cfg_data), point in itertools.product(logs, configs, points):
        for key, value in point:
            cfg_data = _set_dotted(cfg_data, key, value)
        try:
            cfg = from_dict(Config, cfg_data)
        except ConfigError as e:
            raise ConfigError(f"config {name}{' with sweep ' + str(dict(point)) if point else ''}: {e}") from None
        job = Job(job_id(log.name, name, point), log, name, point, cfg, loops)
        if job.id in seen:
            raise ConfigError(f"two jobs have the id {job.id} ({seen[job.id]} and {log.path}): give them distinct names")
        seen[job.id] = log.path
        jobs.append(job)
    return Manifest(path=path, jobs=tuple(jobs), retries=retries)


def job_dir(out: Path, job: Job) -> Path:
    return Path(out).resolve() / "runs" / job.id


def finished_report(job: Job, out: Path) -> dict | None:
    """The report of ``job`` when a previous batch finished it with the same config and command."""
    d = job_dir(out, job)
    if (d / INCOMPLETE_NAME).exists():  # a run died after its report, before its very last step
        return None
    try:
        report = json.loads((d / "report.json").read_text(encoding="utf-8"))
        same = (d / "job_config.yaml").read_text(encoding="utf-8") == job.config_text(d)
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    return report if same and isinstance(report, dict) and "wall_s" in report else None


def run_job_task(args: list[str], out: str, config_text: str, retries: int) -> dict:
    """Dask task: write ``job_config.yaml``, run ``python -m hslam <args>`` (retrying a failure
    ``retries`` times, but not exit status 2: hslam refused the input, and would again); returns
    status, attempts, the last stderr line of a failure and the report."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    (d / "report.json").unlink(missing_ok=True)  # a stale report must not pass for this run's
    atomic_write_text(d / "job_config.yaml", config_text)
    t0 = time.perf_counter()
    for attempt in range(1, retries + 2):
        proc = subprocess.run([sys.executable, "-m", "hslam", *args], capture_output=True, text=True)
        if proc.returncode == 0:
            report = json.loads((d / "report.json").read_text(encoding="utf-8"))
            return {"status": "ok", "attempts": attempt, "error": "", "report": report}
        if proc.returncode == 2:  # a bad log, reference or config: the same again on a retry
            break
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    error = lines[-1].strip() if lines else f"exit status {proc.returncode}"
    return {"status": "failed", "attempts": attempt, "error": error, "report": {"wall_s": time.perf_counter() - t0}}


def run_jobs(client, jobs, out: Path, retries: int, on_done=None) -> dict[str, dict]:
    """Run ``jobs`` on the Dask ``client``; job id -> :func:`run_job_task`'s outcome.
    A task that dies (e.g. its worker was killed) is a failed job, not a batch failure."""
    from dask.distributed import as_completed

    futures = {}
    for job in jobs:
        d = job_dir(out, job)
        fut = client.submit(run_job_task, job.run_args(d), str(d), job.config_text(d), retries, pure=False)
        futures[fut] = job
    outcomes = {}
    for fut in as_completed(futures):
        try:
            outcome = fut.result()
        except Exception as e:  # noqa: BLE001 - any task failure is reported in the job's row
            outcome = {"status": "failed", "attempts": 0, "error": f"{type(e).__name__}: {e}", "report": {}}
        outcomes[futures[fut].id] = outcome
        if on_done is not None:
            on_done(futures[fut], outcome)
    return outcomes


def _get(report: dict, *keys):
    for k in keys:
        if not isinstance(report, dict) or k not in report:
            return None
        report = report[k]
    return report


def result_row(job: Job, status: str, report: dict, attempts: int = 0, error: str = "") -> dict:
    """One row of the results table (None where the job has no such figure)."""
    row = {"id": job.id, "log": job.log.name, "config": job.config_name, "sweep": dict(job.sweep),
           "status": status, "attempts": attempts}
    for part in ("all", "span10"):
        for key, name in (("trans_abs_mean", "trans_mean_m"), ("rot_abs_mean_deg", "rot_mean_deg"),
                          ("n", "n"), ("missing", "missing")):
            row[f"rel_{part}_{name}"] = _get(report, "relations", part, key)
    row["ate_closed_m"] = _get(report, "ground_truth", "ate_closed", "rmse_aligned")
    row["ate_open_loop_m"] = _get(report, "ground_truth", "ate_open_loop", "rmse_aligned")
    for key in ("scans", "submaps", "loops_accepted", "loops_rejected", "wall_s", "scans_per_s", "peak_rss_mb"):
        row[key] = _get(report, key)
    row["error"] = error
    return row


def write_results(out: Path, rows: list[dict]) -> None:
    """``results.json``, ``results.csv`` (sweep values as ``sweep.<key>`` columns) and ``summary.png``."""
    import csv
    import io

    from ..plotting import batch_summary_figure, save_figure

    out = Path(out)
    atomic_write_json(out / "results.json", rows, indent=2)
    sweep_keys = list(dict.fromkeys(k for r in rows for k in r["sweep"]))
    flat = [{**{k: v for k, v in r.items() if k != "sweep"}, **{f"sweep.{k}": r["sweep"].get(k) for k in sweep_keys}}
            for r in rows]
    fields = ["id", "log", "config", *(f"sweep.{k}" for k in sweep_keys)] + [k for k in rows[0] if k not in
                                                                             ("id", "log", "config", "sweep")]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(flat)
    atomic_write_text(out / "results.csv", buf.getvalue())
    save_figure(batch_summary_figure(rows), out / "summary.png")


def run_batch(manifest: Manifest, out: Path, connect, on_done=None) -> list[dict]:
    """Run the manifest's unfinished jobs into ``out`` and write the results; the rows in job order.

    ``connect()`` is a context manager yielding a Dask client; it is entered only when some
    job is left to run. ``on_done(job, outcome)`` is called as each job finishes.
    """
    rows = {}
    pending = []
    for job in manifest.jobs:
        report = finished_report(job, out)
        if report is None:
            pending.append(job)
        else:
            rows[job.id] = result_row(job, "skipped-done", report)
    if pending:
        with connect() as client:
            outcomes = run_jobs(client, pending, out, manifest.retries, on_done)
        for job in pending:
            o = outcomes[job.id]
            rows[job.id] = result_row(job, o["status"], o["report"], o["attempts"], o["error"])
    ordered = [rows[job.id] for job in manifest.jobs]
    write_results(out, ordered)
    return ordered
