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
