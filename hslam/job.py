"""One run of the main job: open the log, run the pipeline, write every
output and the report. Shared by ``hslam run`` and ``hslam batch``.
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

from .config import Config
from .errors import HslamError
from .io import open_log
from .outputs import write_all, write_report
from .pipeline import Pipeline


def _read_references(ground_truth, relations):
    """Read the reference files before the run, so a bad one fails at once."""
    truth = rel = None
    if ground_truth is not None:
        from .io.trajectory import read_tum
        truth = read_tum(ground_truth)
    if relations is not None:
        from .io.relations import read_relations
        rel = read_relations(relations)
    return truth, rel


def _accuracy(result, relations) -> dict:
    from .eval.metrics import relations_error
    from .types import Trajectory

    traj = Trajectory(result.stamps, result.world_poses())
    out = {"all": relations_error(traj, relations).to_json(),
           "span10": relations_error(traj, relations, max_span=10.0).to_json()}
    return out


def run_job(log: Path, cfg: Config, out: Path, loops: bool = True, ground_truth: Path | None = None,
            relations: Path | None = None, progress=None) -> dict:
    """Run SLAM over ``log`` into ``out``; returns the report (also written as ``out/report.json``)."""
    log, out = Path(log), Path(out)
    reader = open_log(log, cfg.reader)
    truth, rel = _read_references(ground_truth, relations)
    t0 = time.perf_counter()
    result = Pipeline(cfg, loops=loops).run(reader, progress=progress)
    t_slam = time.perf_counter() - t0
    files = write_all(out, result, cfg)
    wall = time.perf_counter() - t0
    report = {
        "log": str(log), "format": reader.format, "loops_enabled": loops,
        **result.counts, **result.timings,
        "wall_s": wall, "outputs_s": wall - t_slam,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, **files,
    }
    if truth is not None:
        from .eval.consistency import ground_truth_report
        try:
            report["ground_truth"] = ground_truth_report(result, truth)
        except ValueError as e:
            raise HslamError(f"{ground_truth}: {e}") from None
    if rel is not None:
        report["relations"] = _accuracy(result, rel)
    write_report(out, report)
    return report
