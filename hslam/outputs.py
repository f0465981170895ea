"""Writing a run's results: trajectories (TUM, KITTI), submaps, the mosaic
(map_server pair + PNG), loops.csv, the g2o graph, the resolved config,
report.json and the figures. Every file is written atomically.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from .config import Config, dump_config
from .io.atomic import atomic_open, atomic_write_text
from .io.g2o import write_g2o
from .io.mapfile import write_map_server
from .io.trajectory import write_kitti, write_tum
from .mapping.dynamic import filtered_mosaic
from .mapping.mosaic import mosaic
from .mapping.render import render_png
from .pipeline import RunResult
from .types import Trajectory


def write_trajectories(out: Path, result: RunResult) -> None:
    after = Trajectory(result.stamps, result.world_poses())
    write_tum(out / "trajectory.tum", after)
    write_kitti(out / "trajectory.kitti", after)
    write_tum(out / "trajectory_open_loop.tum", Trajectory(result.stamps, result.world_poses(open_loop=True)))


def write_submaps(out: Path, result: RunResult) -> None:
    """``submaps/NNNN.npz``: cropped log-odds, observed mask, origin, resolution, world pose (+ moving layer)."""
    d = out / "submaps"
    d.mkdir(parents=True, exist_ok=True)
    for k, g in enumerate(result.grids):
        buf = io.BytesIO()
        np.savez_compressed(buf, logodds=g.logodds, observed=g.observed, origin=g.origin,
                            resolution=g.resolution, T_world_submap=result.submap_poses[k],
                            T_world_submap_open_loop=result.submap_poses_open_loop[k],
                            **({} if g.moving is None else {"moving": g.moving}))
        with atomic_open(d / f"{k:04d}.npz", "wb") as f:
            f.write(buf.getvalue())


def write_mosaic(out: Path, result: RunResult, cfg: Config, name: str = "map", open_loop: bool = False):
    poses = result.submap_poses_open_loop if open_loop else result.submap_poses
    extents = [m.extent for m in result.grids.meta]  # sizes the mosaic without loading a submap
    if cfg.dynamic.enabled:  # moving objects filtered out of the map, drawn apart (seed 001, Figure 3.25)
        grid = filtered_mosaic(result.grids, poses, cfg.grid, cfg.dynamic, cfg.output.mosaic_resolution, extents)
        render_png(grid, out / f"{name}_moving.png", legend="seed")
    else:
        grid = mosaic(result.grids, poses, cfg.grid, cfg.output.mosaic_resolution, extents=extents)
    write_map_server(grid, out, name)
    render_png(grid, out / f"{name}.png")
    return grid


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


def write_figures(out: Path, result: RunResult) -> None:
    from matplotlib.figure import Figure

    from . import plotting

    fig = Figure(figsize=(8, 8))
    plotting.plot_submap_boundaries(fig.add_subplot(1, 1, 1), result.world_poses(), result.scan_submap,
                                    [m.extent for m in result.grids.meta], result.submap_poses)
    plotting.save_figure(fig, out / "submaps.png")
    fig = Figure(figsize=(14, 7))
    plotting.plot_loop_closing(fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2), result)
    plotting.save_figure(fig, out / "loop_closing.png")


def write_report(out: Path, report: dict) -> None:
    atomic_write_text(out / "report.json", json.dumps(report, indent=2, sort_keys=True) + "\n")


def write_all(out: Path, result: RunResult, cfg: Config) -> dict:
    """Write every output of a run into ``out``; returns the file names written."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.yaml", dump_config(cfg))
    write_trajectories(out, result)
    write_loops_csv(out, result)
    write_graph(out, result)
    if cfg.output.write_submaps:
        write_submaps(out, result)
    write_mosaic(out, result, cfg)
    if cfg.output.figures:
        write_figures(out, result)
    return {"files": sorted(p.name for p in out.iterdir() if not p.name.startswith("."))}
