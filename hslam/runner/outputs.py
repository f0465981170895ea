"""Writing a run's results: trajectories (TUM, KITTI), submaps, the mosaic
(map_server pair + PNG), loops.csv, the g2o graph, the resolved config,
report.json and the figures. Every file is written atomically.
"""

from __future__ import annotations

import collections
import hashlib
import os
import shutil
from pathlib import Path

import numpy as np

from ..config import Config, dump_config
from ..errors import HslamError
from ..io.atomic import INCOMPLETE_NAME, LOCK_NAME, atomic_write_json, atomic_write_text, remove_files
from ..io.g2o import write_g2o
from ..io.mapfile import write_map_server
from ..io.submaps import SUBMAPS_DIR, SubmapFile, submap_path, write_submap
from ..io.trajectory import write_kitti, write_tum
from ..mapping.dynamic import filtered, filtered_layers
from ..mapping.mosaic import mosaics
from ..mapping.render import render_png
from ..pipeline import RunResult
from ..types import Trajectory

# Every file a run writes into its output folder (besides submaps/NNNN.npz and checkpoint/):
# what ``--overwrite`` removes, and nothing else.
FIGURES = ("submaps", "loop_closing")  # written as NAME.<output.figure_format>
OUTPUT_FILES = ("trajectory.tum", "trajectory_open_loop.tum", "trajectory.kitti", "loops.csv", "graph.g2o",
                "map.pgm", "map.yaml", "map.png", "map_moving.png", "map_open_loop.png",
                *(f"{name}.{ext}" for name in FIGURES for ext in ("png", "pdf", "svg")),
                "config.yaml", "report.json", "run.json")
CHECKPOINT_DIR = "checkpoint"  # hslam's while a run checkpoints (it holds job.json)
HEAD_BYTES = 1 << 20           # run.json hashes the first MiB of the log


def check_output_dir(out: Path, overwrite: bool = False, keep=(), names=OUTPUT_FILES) -> None:
    """Fail at once (``HslamError``) when ``out`` cannot take a run's outputs (the files ``names``).

    ``out`` must be a folder or not exist yet (its nearest existing parent a
    writable folder). An existing folder must be empty -- the paths in
    ``keep`` (the run's own inputs inside it, e.g. a batch job's config) do
    not count -- unless ``overwrite``: :func:`clear_outputs` then removes the
    earlier run's outputs and leaves every other file alone.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise HslamError(f"-o {out}: is a file, not a folder (give a folder for the outputs)")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise HslamError(f"-o {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise HslamError(f"-o {out}: {parent} is not writable")
    if parent != out:
        return
    for name in names:
        if (out / name).is_dir():
            raise HslamError(f"-o {out}: {out / name} is a folder; hslam writes a file there")
    if overwrite:
        return
    kept = {Path(p).resolve() for p in keep}
    # hslam's own lock and marker are no outputs: this process's (hslam demo around its run), or those a
    # run killed before it wrote anything left behind (a live holder is refused by check_unlocked)
    kept |= {(out / LOCK_NAME).resolve(), (out / INCOMPLETE_NAME).resolve()}
    entries = sorted(p.name for p in out.iterdir() if p.resolve() not in kept)
    if entries:
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        n = f"{len(entries)} {'entry' if len(entries) == 1 else 'entries'}"
        if (out / INCOMPLETE_NAME).exists():
            shown += f"; {INCOMPLETE_NAME} marks them as an unfinished run's"
        raise HslamError(f"-o {out}: the folder is not empty ({n}: {shown}); "
                         "--overwrite replaces an earlier run's outputs (and keeps other files), "
                         "or choose an empty or new folder")


def clear_outputs(out: Path, keep=()) -> list[str]:
    """Remove an earlier run's outputs from ``out`` (the files of ``OUTPUT_FILES``,
    ``submaps/*.npz``, the files an interrupted run wrote into ``checkpoint/``, temporary files of
    interrupted atomic writes); other files stay, as do the paths in ``keep``.
    Returns the names removed."""
    out = Path(out)
    kept = {Path(p).resolve() for p in keep}
    removed = remove_files(out, OUTPUT_FILES, keep)  # and atomic_open's .NAME.XXXX.tmp a killed run left

    def rm(path: Path) -> None:
        if path.resolve() in kept:
            return
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
        removed.append(str(path.relative_to(out)))

    submaps = out / SUBMAPS_DIR
    if submaps.is_dir():
        for path in sorted(submaps.glob("*.npz")) + sorted(submaps.glob(".*.npz.*.tmp")):
            rm(path)
        if not any(submaps.iterdir()):
            submaps.rmdir()
    if (out / CHECKPOINT_DIR / "job.json").is_file():  # an interrupted run's: its files, not a user's
        from .checkpoint import written_files

        for path in written_files(out / CHECKPOINT_DIR):
            rm(path)
        for d in (out / CHECKPOINT_DIR / "submaps", out / CHECKPOINT_DIR):
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
    return removed


def _log_files(log: Path) -> list[Path]:
    return sorted(p for p in log.rglob("*") if p.is_file()) if log.is_dir() else [log]


def log_fingerprint(log: Path) -> dict:
    """Path, size and the sha256 of the first MiB of a log (of its files in name order for a ROS2 bag folder)."""
    log = Path(log)
    files = _log_files(log)
    h, left = hashlib.sha256(), HEAD_BYTES
    for path in files:
        with open(path, "rb") as f:
            data = f.read(left)
        h.update(data)
        left -= len(data)
        if left <= 0:
            break
    return {"path": str(log.resolve()), "size_bytes": sum(p.stat().st_size for p in files),
            "head_sha256": h.hexdigest(), "head_bytes": HEAD_BYTES - max(left, 0)}


def config_hash(cfg: Config) -> str:
    """sha256 of the resolved config as ``config.yaml`` holds it."""
    return hashlib.sha256(dump_config(cfg).encode("utf-8")).hexdigest()


def run_info(log: Path, cfg: Config, command: list[str] | None) -> dict:
    """``run.json``: what the outputs were made from (log fingerprint, config hash, version, command line)."""
    from .. import __version__

    return {"log": log_fingerprint(log), "config_sha256": config_hash(cfg), "hslam_version": __version__,
            "command": command}


def write_run_info(out: Path, info: dict) -> None:
    atomic_write_json(out / "run.json", info, indent=2)


def write_trajectories(out: Path, result: RunResult) -> None:
    after = Trajectory(result.stamps, result.world_poses())
    write_tum(out / "trajectory.tum", after)
    write_kitti(out / "trajectory.kitti", after)
    write_tum(out / "trajectory_open_loop.tum", Trajectory(result.stamps, result.world_poses(open_loop=True)))


def _write_submap(out: Path, k: int, g, result: RunResult) -> None:
    write_submap(submap_path(out, k), SubmapFile(g.logodds, g.observed, g.origin, g.resolution,
                                                  result.submap_poses[k], result.submap_poses_open_loop[k], g.moving))


def write_maps(out: Path, result: RunResult, cfg: Config) -> None:
    """The mosaic (``map.pgm``/``map.yaml`` for map_server, ``map.png`` with a scale bar), with figures
    the open-loop one (``map_open_loop.png``), and with ``output.write_submaps`` the submap files
    (``submaps/NNNN.npz``, ``hslam.io.submaps``: cropped log-odds, observed mask, origin, resolution,
    world poses, moving layer), in one pass over the submaps: each is loaded once (a spilled one from
    disk), blended into every mosaic, and handed to a worker thread that compresses and writes its file
    while the next ones are blended. With the moving-object layer the
    corrected mosaic is the filtered one (its stationary and moving views blended in the same pass) and
    ``map_moving.png`` draws it; the open-loop figure is the stationary view."""
    closed, open_loop = result.submap_poses, result.submap_poses_open_loop
    figures = cfg.output.figures
    if cfg.dynamic.enabled:
        (sv, sc), (mv, mc) = filtered_layers(cfg.grid, cfg.dynamic, len(result.grids.meta))
        layers = [(closed, sv, sc), (closed, mv, mc)] + ([(open_loop, sv, sc)] if figures else [])
    else:
        layers = [(closed, None, cfg.grid)] + ([(open_loop, None, cfg.grid)] if figures else [])
    extents = [m.extent for m in result.grids.meta]  # sizes the mosaics without loading a submap
    if cfg.output.write_submaps:
        (out / SUBMAPS_DIR).mkdir(parents=True, exist_ok=True)
    with _Writer() as writer:
        visit = (lambda k, g: writer.submit(_write_submap, out, k, g, result)) if cfg.output.write_submaps else None
        grids = mosaics(result.grids, [p for p, _, _ in layers], [c for _, _, c in layers],
                        cfg.output.mosaic_resolution, [v for _, v, _ in layers], extents=extents, visit=visit)
    if cfg.dynamic.enabled:  # moving objects filtered out of the map, drawn apart (Wang 2004, Figure 3.25)
        grids = [filtered(grids[0], grids[1], cfg.dynamic)] + grids[2:]
        render_png(grids[0], out / "map_moving.png", legend="seed", scale_bar=True)
    _save_mosaic(out, grids.pop(0), "map")  # each mosaic freed once written: a city's are large
    if figures:
        _save_mosaic(out, grids.pop(0), "map_open_loop", png_only=True)


class _Writer:
    """File writes on one worker thread (zlib and fsync release the GIL), at most ``depth`` waiting;
    leaving the ``with`` waits for them all and raises the first error."""

    def __init__(self, depth: int = 4):
        from concurrent.futures import ThreadPoolExecutor

        self.depth = depth
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hslam-write")
        self._pending: collections.deque = collections.deque()

    def submit(self, fn, *args) -> None:
        self._pending.append(self._pool.submit(fn, *args))
        while len(self._pending) > self.depth:
            self._pending.popleft().result()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            for f in self._pending:
                if exc_type is not None:
                    f.cancel()  # the with-block failed: its error is the one raised, the writes left undone
                else:
                    f.result()  # a failed write raises here
        finally:
            self._pool.shutdown(wait=True)
        return False


def _save_mosaic(out: Path, grid, name: str, png_only: bool = False) -> None:
    if not png_only:
        write_map_server(grid, out, name)
    render_png(grid, out / f"{name}.png", scale_bar=True)


def write_loops_csv(out: Path, result: RunResult) -> None:
    cols = ["scan", "i", "j", "x", "y", "theta", "cxx", "cxy", "cxt", "cyy", "cyt", "ctt",
            "score", "saliency", "mahalanobis2", "accepted", "reason"]
    lines = [",".join(cols)]
    for a in result.loops:
        c = a.covariance[np.triu_indices(3)]
        vals = [a.scan, a.i, a.j, *(f"{v:.6g}" for v in a.z), *(f"{v:.6g}" for v in c),
                f"{a.score:.4f}", f"{a.saliency:.4f}", f"{a.mahalanobis2:.3f}", int(a.accepted), a.reason]
        lines.append(",".join(str(v) for v in vals))
    atomic_write_text(out / "loops.csv", "\n".join(lines) + "\n")


def write_graph(out: Path, result: RunResult) -> None:
    edges = [(i, j, z, np.linalg.inv(R)) for i, j, z, R in result.edges]
    write_g2o(out / "graph.g2o", result.submap_poses, edges)


def truth_in_world(result: RunResult, truth: Trajectory | None) -> np.ndarray | None:
    """The ground-truth path in the estimate's world frame (anchored at the first scan, as the
    open-loop ATE is: drift shows), for overlaying on the figures; None without a truth that
    covers the first scan."""
    if truth is None:
        return None
    from .. import se2
    from ..eval.consistency import anchor

    try:
        T = anchor(result, truth)
    except ValueError:
        return None
    return np.asarray(se2.between(T, truth.poses)).reshape(-1, 3)


def write_figures(out: Path, result: RunResult, figure_format: str = "png",
                  truth: Trajectory | None = None) -> list[str]:
    """``submaps.FMT`` and ``loop_closing.FMT`` (ground truth overlaid when given), sized for a
    paper's column; returns the file names."""
    from .. import plotting

    names = [f"{name}.{figure_format}" for name in FIGURES]
    with plotting.paper_style():
        fig = plotting.submaps_figure(result.world_poses(), result.scan_submap,
                                      [m.extent for m in result.grids.meta], result.submap_poses)
        plotting.save_figure(fig, out / names[0], dpi=plotting.PAPER_DPI)
        fig = plotting.loop_closing_figure(result, truth_in_world(result, truth))
        plotting.save_figure(fig, out / names[1], dpi=plotting.PAPER_DPI)
    return names


def write_report(out: Path, report: dict) -> None:
    atomic_write_json(out / "report.json", report, indent=2, sort_keys=True)


def write_all(out: Path, result: RunResult, cfg: Config, truth: Trajectory | None = None) -> dict:
    """Write every output of a run into ``out`` (``truth``: ground truth for the figures);
    returns the file names written."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.yaml", dump_config(cfg))
    write_trajectories(out, result)
    write_loops_csv(out, result)
    write_graph(out, result)
    write_maps(out, result, cfg)
    if cfg.output.figures:
        write_figures(out, result, cfg.output.figure_format, truth)
    return {"files": sorted(p.name for p in out.iterdir() if not p.name.startswith("."))}
