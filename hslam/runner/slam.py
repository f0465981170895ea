"""SLAM over an open log with the pre-passes the pipeline runs after: the odometry
time offset (:mod:`hslam.runner.calibration`) and, on resume, the checkpoint's state."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..config import Config
from ..io import open_log
from ..pipeline import Pipeline, RunResult
from .calibration import estimate_time_offset
from .checkpoint import Checkpoints


def run_slam(reader, cfg: Config, loops: bool = True, progress=None, checkpoint_dir: Path | None = None,
             checkpoint_every: int = 0, resume: bool = False) -> RunResult:
    """Run the pipeline over ``reader``: a fresh run first estimates the odometry time offset
    (wheel odometry, ``odometry.estimate_time_offset``) and reopens the log with it; with
    ``checkpoint_dir`` and ``checkpoint_every > 0`` it checkpoints there, and ``resume``
    continues from the last checkpoint, reopening the log with the offset that run used."""
    checkpoints = Checkpoints(checkpoint_dir, checkpoint_every) if checkpoint_dir is not None \
        and checkpoint_every > 0 else None
    pipeline = Pipeline(cfg, loops=loops, checkpoints=checkpoints)
    if resume:
        if checkpoints is None:
            raise ValueError("resume needs a checkpoint folder and checkpoint_every > 0")
        scans, fields = checkpoints.read()
        reader = with_offset(reader, fields.number("odom_time_offset", optional=True))
        return pipeline.run(reader, progress=progress, resume=(scans, fields))
    return pipeline.run(calibrated(reader, cfg), progress=progress)


def calibrated(reader, cfg: Config):
    """The reader with the estimated odometry time offset (wheel odometry only)."""
    odo = cfg.odometry
    if not odo.estimate_time_offset or odo.source not in ("auto", "wheel"):
        return reader
    found = estimate_time_offset(reader, cfg, odo.calibration_s, odo.max_time_offset)
    return reader if found is None else with_offset(reader, found[0])


def with_offset(reader, offset):
    """``reader``, or its log reopened with the odometry time offset ``offset`` (None: as it is)."""
    if offset is None or offset == reader.config.odom_time_offset:
        return reader
    return open_log(reader.path, dataclasses.replace(reader.config, odom_time_offset=offset))
