"""One run of the main job: open the log, run the pipeline, write every
output and the report. Shared by ``hslam run`` and ``hslam batch``.

The run holds ``DIR/.lock`` (``fcntl.flock``) throughout, so a second run into
the same folder is refused, and ``DIR/.incomplete`` exists from the start until
the very last step (after ``report.json``): a folder holding it has partial
outputs (a crash, a full disk, a kill). Both files are gone after a run that
finished, and after one that failed before writing anything.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from pathlib import Path

from ..config import Config
from ..errors import HslamError
from ..io import open_log
from ..io.atomic import INCOMPLETE_NAME, atomic_write_text, check_unlocked, held_output
from ..options import from_dict, to_dict
from ..pipeline import peak_rss_mb
from .checkpoint import remove as remove_checkpoint
from .outputs import CHECKPOINT_DIR, check_output_dir, clear_outputs, config_hash, log_fingerprint, run_info, \
    write_all, write_report, write_run_info
from .slam import run_slam

_log = logging.getLogger(__name__)


def _read_references(ground_truth, relations):
    """Read the reference files before the run, so a bad one fails at once."""
    truth = rel = None
    if ground_truth is not None:
        from ..io.trajectory import read_tum
        truth = read_tum(ground_truth)
    if relations is not None:
        from ..io.relations import read_relations
        rel = read_relations(relations)
    return truth, rel


# A reference that does not fit the log (another log's ground truth or relations) is found only once the
# run has its stamps. The run's outputs are complete then: they are kept, the report says why the scoring
# is missing (``{"error": ...}``) and a warning names the file; ``hslam eval`` scores them against the
# right file later.

def _score_truth(result, truth, path) -> dict:
    from ..eval.consistency import ground_truth_report

    try:
        return ground_truth_report(result, truth)
    except ValueError as e:
        return _not_scored(path, str(e))


def _accuracy(result, relations, path) -> dict:
    from ..eval.metrics import relations_error
    from ..types import Trajectory

    traj = Trajectory(result.stamps, result.world_poses())
    full = relations_error(traj, relations)
    if full.n == 0:
        return _not_scored(path, f"none of its {full.missing} relations has poses of this run within 0.1 s of "
                                 "both stamps (another log's relations?)")
    if full.missing:
        _log.warning("%s: %d of its %d relations have no pose of this run within 0.1 s of both stamps; the metric "
                     "requires missing = 0", path, full.missing, full.missing + full.n)
    return {"all": full.to_json(), "span10": relations_error(traj, relations, max_span=10.0).to_json()}


def _check_truth_span(reader, truth, path, tolerance: float = 0.1) -> None:
    """Refuse, before the run, a ground truth whose poses all end before the log's first scan (the log's
    end is known only once it is read: a ground truth that starts after it is found at the end)."""
    quiet, reader.quiet = reader.quiet, True  # the run's own pass warns about what this peek reads
    try:
        with contextlib.closing(reader.scans()) as scans:
            first = next(scans, None)
    finally:
        reader.quiet = quiet
    if first is not None and len(truth) and truth.stamps[-1] < first.stamp - tolerance:
        raise HslamError(f"{path}: its poses end at stamp {truth.stamps[-1]:.3f}, before the log's first scan "
                         f"({first.stamp:.3f}): the ground truth of another log?")


def _not_scored(path, why: str) -> dict:
    _log.warning("%s: not scored: %s; the run's outputs are complete (hslam eval scores them against another "
                 "file)", path, why)
    return {"error": f"{path}: {why}"}


def run_job(log: Path, cfg: Config, out: Path, loops: bool = True, ground_truth: Path | None = None,
            relations: Path | None = None, progress=None, checkpoint_every: int = 0, overwrite: bool = False,
            keep=(), command: list[str] | None = None, stage=None) -> dict:
    """Run SLAM over ``log`` into ``out``; returns the report (also written as ``out/report.json``).

    ``out`` is checked first (:func:`hslam.runner.outputs.check_output_dir`): it must be
    a new or empty folder -- the run's inputs and the paths in ``keep`` do not
    count -- unless ``overwrite``, which removes an earlier run's outputs from it
    (and nothing else) once the log and references have been read.
    ``command`` (the command line) goes into ``run.json``. ``progress(n)`` is told of the scans done,
    ``stage(text)`` when SLAM is over and the outputs are written.

    With ``checkpoint_every > 0`` the run checkpoints into ``out/checkpoint/``
    (removed once every output is written); :func:`resume_job` continues it.
    """
    log, out = Path(log), Path(out)
    inputs = [p for p in (log, ground_truth, relations, *keep) if p is not None]
    check_unlocked(out)
    check_output_dir(out, overwrite, keep=inputs)
    job = {"log": str(log.resolve()), "config": to_dict(cfg), "loops": loops, "checkpoint_every": checkpoint_every,
           "log_fingerprint": log_fingerprint(log) if checkpoint_every > 0 and log.exists() else None,
           "config_sha256": config_hash(cfg),
           "ground_truth": str(ground_truth) if ground_truth else None,
           "relations": str(relations) if relations else None,
           "log_given": str(log), "overwrite": overwrite, "keep": [str(Path(p).resolve()) for p in inputs],
           "command": command}
    return _run(job, cfg, out, progress, resume=False, stage=stage)


_JOB_KEYS = {"log": str, "config": dict, "loops": bool, "checkpoint_every": int, "config_sha256": str}


def checkpointed_job(out: Path) -> dict:
    """The job (log, config, options) of the checkpointed run in ``out``, its fields checked."""
    path = Path(out) / CHECKPOINT_DIR / "job.json"
    try:
        job = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HslamError(f"{out}: no checkpoint here (run with --checkpoint-every N first)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise HslamError(f"{path}: unreadable ({e})") from None
    if not isinstance(job, dict):
        raise HslamError(f"{path}: not a job (a JSON object)")
    for key, kind in _JOB_KEYS.items():
        if not isinstance(job.get(key), kind):
            raise HslamError(f"{path}: '{key}' is missing or not a {kind.__name__}")
    return job


def resume_job(out: Path, progress=None, command: list[str] | None = None, stage=None) -> dict:
    """Continue the checkpointed run in ``out`` from its last checkpoint, after checking that the
    log and the config are the ones it started with (size and sha256 of the log's head, sha256 of
    the resolved config): a changed log or an edited job resumes into nothing but an error."""
    out = Path(out)
    job = checkpointed_job(out)
    path = out / CHECKPOINT_DIR / "job.json"
    try:
        cfg = from_dict(Config, job["config"])
    except HslamError as e:
        raise HslamError(f"{path}: its config is invalid ({e})") from None
    if config_hash(cfg) != job["config_sha256"]:
        raise HslamError(f"{path}: the config was changed since the run started; resume refused")
    log = Path(job["log"])
    if not log.exists():
        raise HslamError(f"{path}: the run's log {log} is gone")
    if job.get("log_fingerprint") is not None and log_fingerprint(log) != job["log_fingerprint"]:
        raise HslamError(f"{path}: {log} is not the log this run started on (its size or first MiB changed); "
                         "resume refused")
    if command is not None:
        job["resume_command"] = command
    return _run(job, cfg, out, progress, resume=True, stage=stage)


def _run(job: dict, cfg: Config, out: Path, progress, resume: bool, stage=None) -> dict:
    """Run ``job`` into ``out`` holding it (:func:`hslam.io.atomic.held_output`: a second run into
    ``out`` is refused, ``out/.incomplete`` marks partial outputs). A run that fails before writing
    anything (a bad log or reference) leaves ``out`` as it found it."""
    with held_output(out) as started:
        return _work(job, cfg, Path(out), progress, resume, started, stage)


def _work(job: dict, cfg: Config, out: Path, progress, resume: bool, started, stage=None) -> dict:
    # the log as the user typed it, for messages (a resumed run may start elsewhere: the absolute path)
    log = Path(job["log"] if resume else job.get("log_given", job["log"]))
    loops, every = job["loops"], job["checkpoint_every"]
    ground_truth, relations = job["ground_truth"], job["relations"]
    reader = open_log(log, cfg.reader)
    truth, rel = _read_references(ground_truth, relations)
    if truth is not None and not resume:
        _check_truth_span(reader, truth, ground_truth)

    def begin_writing():  # once: from here a failure leaves out/.incomplete; before it, out as it was
        started()
        if not resume and job.get("overwrite"):
            clear_outputs(out, keep=job.get("keep", ()))

    if resume or every > 0:  # checkpoints write into out while SLAM runs
        begin_writing()
        if not resume:
            atomic_write_text(out / CHECKPOINT_DIR / "job.json", json.dumps(job, indent=2))
    info = run_info(Path(job["log"]), cfg, job.get("command"))
    if job.get("resume_command") is not None:
        info["resume_command"] = job["resume_command"]
    t0 = time.perf_counter()
    result = run_slam(reader, cfg, loops=loops, progress=progress, checkpoint_dir=out / CHECKPOINT_DIR,
                      checkpoint_every=every, resume=resume)
    t_slam = time.perf_counter() - t0
    if stage is not None:
        stage("writing outputs")
    _warn_scale(log, result.calibration, cfg.odometry.scale_warning)
    _warn_skipped(log, result.counts)
    with contextlib.closing(result.grids):  # the run's own spill folder goes at the end
        if not (resume or every > 0):  # a log that fails to read leaves out (and an earlier run's outputs) alone
            begin_writing()
        try:
            write_run_info(out, info)
            files = write_all(out, result, cfg, truth=truth)
        except OSError as e:  # a full disk, a folder made read-only meanwhile: one line, and .incomplete stays
            raise HslamError(_write_failed(out, e)) from None
        wall = time.perf_counter() - t0
        report = {
            "log": job["log"], "format": reader.format, "loops_enabled": loops, "resumed": resume,
            **result.counts, **result.timings, **result.memory, **result.calibration,
            "wall_s": wall, "outputs_s": wall - t_slam,
            "peak_rss_mb": peak_rss_mb(), **files,
        }
        if truth is not None:
            report["ground_truth"] = _score_truth(result, truth, ground_truth)
        if rel is not None:
            report["relations"] = _accuracy(result, rel, relations)
        try:
            write_report(out, report)
        except OSError as e:
            raise HslamError(_write_failed(out, e)) from None
    if every:  # hslam's files only: a user's file in checkpoint/ stays, and the folder with it
        with contextlib.suppress(OSError):
            remove_checkpoint(out / CHECKPOINT_DIR)
    return report


def _warn_scale(log, calibration: dict, bound: float) -> None:
    """Warn where the run's matched metres per wheel-odometry metre (``odom_scale``) are further from 1 than
    ``bound`` (``odometry.scale_warning``; 0 = never)."""
    scale = calibration.get("odom_scale")
    if scale is not None and bound > 0 and abs(scale - 1.0) > bound:
        _log.warning("%s: over %.0f m of straight driving the laser's matched steps are %.1f %% %s than the "
                     "wheel odometry's (odometry.scale_warning %g): the wheel odometry's scale is off, or the "
                     "laser's range, or the matches are held back (something moving with the robot, a featureless "
                     "corridor); the map and the trajectory follow the laser", log, calibration["odom_scale_path_m"],
                     100 * abs(scale - 1.0), "longer" if scale > 1.0 else "shorter", bound)


def _warn_skipped(log, counts: dict) -> None:
    """Warn, after the run, where the log had more bad records than the scans SLAM used: the outputs then
    cover a fraction of the log, which the per-record warnings (the first few of each kind) do not say."""
    bad = {k[4:]: v for k, v in counts.get("reader_skipped", {}).items() if k.startswith("bad ")}
    if sum(bad.values()) >= max(counts["scans"], 1):
        kinds = ", ".join(f"{v} {k}" for k, v in sorted(bad.items(), key=lambda kv: -kv[1]))
        _log.warning("%s: only %d scans were used and %d records were bad (%s): the outputs cover that part "
                     "of the log; the first warnings of each kind above say what was wrong", log, counts["scans"],
                     sum(bad.values()), kinds)


def _write_failed(out: Path, e: OSError) -> str:
    where = f" ({e.filename})" if e.filename else ""
    return (f"-o {out}: writing the outputs failed: {e.strerror or e}{where}; the folder holds partial "
            f"outputs ({out / INCOMPLETE_NAME} marks them)")
