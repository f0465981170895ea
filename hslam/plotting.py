"""Figures. The one module that imports matplotlib.

Every function draws on a given ``Axes``; none creates a window or picks a
backend. Build figures with ``matplotlib.figure.Figure`` (no pyplot) and
save them with :func:`save_figure`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .io.atomic import atomic_open
from .types import Trajectory


def plot_trajectories(ax, trajectories: dict[str, Trajectory], ground_truth: Trajectory | None = None) -> None:
    """Draw each trajectory's x-y path (equal axes), ground truth first in black."""
    if ground_truth is not None:
        ax.plot(ground_truth.poses[:, 0], ground_truth.poses[:, 1], color="black", lw=1.0, label="ground truth")
    for label, traj in trajectories.items():
        ax.plot(traj.poses[:, 0], traj.poses[:, 1], lw=0.8, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize="small")


def plot_error_over_time(ax, stamps, errors, label: str, unit: str = "m", connect: bool = True) -> None:
    """Draw ``errors`` against time since the first stamp; ``connect=False`` draws dots only
    (for overlapping samples such as relations)."""
    stamps = np.asarray(stamps, dtype=float)
    t = stamps - stamps.min() if stamps.size else stamps
    order = np.argsort(t, kind="stable")
    ax.plot(t[order], np.asarray(errors)[order], ls="-" if connect else "none", lw=0.8, marker=".", ms=2,
            label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"error [{unit}]")
    ax.legend(loc="best", fontsize="small")


def plot_error_histogram(ax, errors, label: str, unit: str = "m", bins: int = 50) -> None:
    """Draw a histogram of ``errors`` with its mean marked."""
    errors = np.asarray(errors, dtype=float)
    ax.hist(errors, bins=bins, alpha=0.7, label=label)
    if errors.size:
        ax.axvline(errors.mean(), color="black", ls="--", lw=0.8, label=f"mean {errors.mean():.3g} {unit}")
    ax.set_xlabel(f"error [{unit}]")
    ax.set_ylabel("count")
    ax.legend(loc="best", fontsize="small")


def save_figure(fig, path, dpi: int = 150) -> None:
    """Save ``fig`` atomically (a temporary file in the same folder, then ``os.replace``).

    The format follows the suffix (``.png``, ``.pdf``, ``.svg``); none means PNG.
    """
    path = Path(path)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=dpi, format=path.suffix.lstrip(".").lower() or "png")


def _submap_box(extent, T_world_submap) -> np.ndarray:
    """The closed outline of a submap's (cropped) grid extent ``(x0, y0, x1, y1)`` in the world frame."""
    x0, y0, x1, y1 = extent
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
    c, s = np.cos(T_world_submap[2]), np.sin(T_world_submap[2])
    R = np.array([[c, -s], [s, c]])
    return corners @ R.T + T_world_submap[:2]


def plot_submap_boundaries(ax, world_poses, scan_submap, extents, submap_poses) -> None:
    """The trajectory coloured by submap with each submap's grid outline (seed 001, Figure 3.24);
    ``extents`` are the grids' ``(x0, y0, x1, y1)`` in their own frames."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    for k, (g, T) in enumerate(zip(extents, submap_poses)):
        sel = scan_submap == k
        color = cmap(k % 10)
        ax.plot(world_poses[sel, 0], world_poses[sel, 1], lw=0.7, color=color)
        box = _submap_box(g, T)
        ax.plot(box[:, 0], box[:, 1], lw=0.6, ls="--", color=color)
        ax.plot(T[0], T[1], marker="o", ms=3, color=color)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{len(extents)} submaps along the trajectory")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def covariance_ellipse(mean_xy, cov_xy, n_sigma: float = 3.0, n: int = 40) -> np.ndarray:
    """Points of the ``n_sigma`` ellipse of a 2x2 covariance around ``mean_xy``."""
    w, v = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    return mean_xy + (circle * (n_sigma * np.sqrt(np.maximum(w, 0.0)))) @ v.T


def plot_loop_closing(ax_before, ax_after, result, n_sigma: float = 3.0) -> None:
    """Before (open-loop chain) and after (EKF posterior) loop closing: trajectory,
    submap poses with their covariance ellipses (after), and the accepted loop edges."""
    before, after = result.world_poses(open_loop=True), result.world_poses()
    loops = [a for a in result.loops if a.accepted]
    for ax, poses, m, title in ((ax_before, before, result.submap_poses_open_loop, "before loop closing"),
                                (ax_after, after, result.submap_poses, "after loop closing")):
        ax.plot(poses[:, 0], poses[:, 1], lw=0.6, color="0.4")
        ax.plot(m[:, 0], m[:, 1], "o", ms=3, color="tab:blue", label="submap poses")
        for a in loops:
            ax.plot([m[a.i, 0], m[a.j, 0]], [m[a.i, 1], m[a.j, 1]], lw=0.8, color="tab:red")
        ax.set_title(f"{title} ({len(loops)} loop constraints)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    P = result.covariance
    for k, m in enumerate(result.submap_poses):
        e = covariance_ellipse(m[:2], P[3 * k:3 * k + 2, 3 * k:3 * k + 2], n_sigma)
        ax_after.plot(e[:, 0], e[:, 1], lw=0.5, color="tab:green")
    ax_after.plot([], [], color="tab:green", lw=0.5, label=f"{n_sigma:g}-sigma ellipses")
    ax_after.plot([], [], color="tab:red", lw=0.8, label="loop edges")
    ax_after.legend(loc="best", fontsize="small")
