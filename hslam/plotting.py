"""Figures. The one module that imports matplotlib.

Every ``plot_*`` function draws on a given ``Axes``; none creates a window or
picks a backend. The ``*_figure`` builders make a ``matplotlib.figure.Figure``
(no pyplot) sized for a paper: :data:`COLUMN_WIDTH_IN` wide, saved at
:data:`PAPER_DPI`, every font size set explicitly (:data:`PAPER_STYLE`), so
text stays legible printed at a column's width. Save with :func:`save_figure`.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from .io.atomic import atomic_open
from .mapping.grid import world_corners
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


COLUMN_WIDTH_IN = 3.5   # a paper's column
PAPER_DPI = 300
FIGURE_FORMATS = ("png", "pdf", "svg")
PAPER_STYLE = {  # points; at COLUMN_WIDTH_IN the figure prints at its own size
    "font.size": 7.0, "axes.titlesize": 7.0, "axes.labelsize": 7.0, "xtick.labelsize": 6.0,
    "ytick.labelsize": 6.0, "legend.fontsize": 6.0, "axes.linewidth": 0.5, "xtick.major.width": 0.5,
    "ytick.major.width": 0.5, "xtick.major.size": 2.5, "ytick.major.size": 2.5, "lines.linewidth": 0.7,
    "legend.handlelength": 1.6, "legend.borderaxespad": 0.3, "savefig.dpi": PAPER_DPI,
    "svg.fonttype": "none", "pdf.fonttype": 42,
}


@contextlib.contextmanager
def paper_style():
    """Matplotlib settings for paper figures (fonts in points, thin lines); build and save inside."""
    import matplotlib

    with matplotlib.rc_context(PAPER_STYLE):
        yield


def save_figure(fig, path, dpi: int = 150) -> None:
    """Save ``fig`` atomically (a temporary file in the same folder, then ``os.replace``).

    The format follows the suffix (``.png``, ``.pdf``, ``.svg``); none means PNG.
    """
    path = Path(path)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=dpi, format=path.suffix.lstrip(".").lower() or "png")


def _submap_box(extent, T_world_submap) -> np.ndarray:
    """The closed outline of a submap's (cropped) grid extent ``(x0, y0, x1, y1)`` in the world frame."""
    corners = world_corners(extent, T_world_submap)
    return np.vstack([corners, corners[:1]])


def _segments(xy: np.ndarray) -> np.ndarray:
    """(n - 1, 2, 2) consecutive point pairs of a path."""
    return np.stack([xy[:-1], xy[1:]], axis=1)


def bounds(*xy_arrays, margin: float = 0.04) -> tuple[float, float, float, float]:
    """``(x0, x1, y0, y1)`` around every ``(n, >=2)`` array given (None skipped), widened by
    ``margin`` of the larger side on each side."""
    pts = np.concatenate([np.asarray(a, dtype=float)[:, :2] for a in xy_arrays if a is not None and len(a)])
    x0, y0 = pts.min(axis=0)
    x1, y1 = pts.max(axis=0)
    pad = margin * max(x1 - x0, y1 - y0, 1.0)
    return float(x0 - pad), float(x1 + pad), float(y0 - pad), float(y1 + pad)


def _equal_axes(ax, lim) -> None:
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_submap_boundaries(ax, world_poses, scan_submap, extents, submap_poses, cmap: str = "viridis"):
    """The trajectory coloured by submap index on a continuous colormap, with each submap's grid
    outline (thin, solid, same colour) and origin (Wang 2004, Figure 3.24); ``extents`` are the grids'
    ``(x0, y0, x1, y1)`` in their own frames. Returns the mappable for a colorbar (submap index)."""
    import matplotlib
    from matplotlib.collections import LineCollection

    k = len(extents)
    norm = matplotlib.colors.Normalize(vmin=0, vmax=max(k - 1, 1))
    cm = matplotlib.colormaps[cmap]
    boxes = [_submap_box(g, T) for g, T in zip(extents, submap_poses)]
    ax.add_collection(LineCollection(boxes, colors=cm(norm(np.arange(k))), linewidths=0.3, alpha=0.6))
    xy = np.asarray(world_poses)[:, :2]
    if len(xy) > 1:
        ids = np.asarray(scan_submap)[1:]
        ax.add_collection(LineCollection(_segments(xy), colors=cm(norm(ids)), linewidths=0.6))
    m = np.asarray(submap_poses)
    ax.scatter(m[:, 0], m[:, 1], c=np.arange(k), cmap=cm, norm=norm, s=1.5, linewidths=0, zorder=3)
    _equal_axes(ax, bounds(xy, *boxes))
    ax.set_title(f"{k} submaps along the trajectory")
    return matplotlib.cm.ScalarMappable(norm=norm, cmap=cm)


def covariance_ellipse(mean_xy, cov_xy, n_sigma: float = 3.0, n: int = 40) -> np.ndarray:
    """Points of the ``n_sigma`` ellipse of a 2x2 covariance around ``mean_xy``."""
    w, v = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    return mean_xy + (circle * (n_sigma * np.sqrt(np.maximum(w, 0.0)))) @ v.T


COLORS = {"truth": "black", "path": "tab:blue", "submaps": "tab:orange", "loops": "tab:red",
          "ellipses": "tab:green"}


def plot_loop_closing(ax_before, ax_after, result, truth_xy: np.ndarray | None = None,
                      n_sigma: float = 3.0, max_ellipse: float = 0.25) -> tuple[float, float, float, float]:
    """Before (open-loop chain) and after (EKF posterior) loop closing on the same limits and
    scale: trajectory, submap poses, accepted loop edges, the covariance ellipses (after; those
    wider than ``max_ellipse`` of the view are left out and counted in the legend) and the
    ground truth ``truth_xy`` (in the estimate's world frame) when given; a legend on each panel.
    Returns the shared limits ``(x0, x1, y0, y1)``."""
    from matplotlib.collections import LineCollection

    before, after = result.world_poses(open_loop=True), result.world_poses()
    loops = [a for a in result.loops if a.accepted]
    P = result.covariance
    ellipses = [covariance_ellipse(m[:2], P[3 * k:3 * k + 2, 3 * k:3 * k + 2], n_sigma)
                for k, m in enumerate(result.submap_poses)]
    lim = bounds(before, after, truth_xy, result.submap_poses_open_loop, result.submap_poses)
    panels = ((ax_before, before, result.submap_poses_open_loop, "before loop closing", "open loop"),
              (ax_after, after, result.submap_poses, f"after loop closing ({len(loops)} loop{'' if len(loops) == 1 else 's'})", "loops closed"))
    for ax, poses, m, title, name in panels:
        if truth_xy is not None:
            ax.plot(truth_xy[:, 0], truth_xy[:, 1], lw=0.5, color=COLORS["truth"], alpha=0.8, label="truth")
        ax.plot(poses[:, 0], poses[:, 1], lw=0.6, color=COLORS["path"], label=name)
        ax.plot(m[:, 0], m[:, 1], "o", ms=1.5, mew=0, color=COLORS["submaps"], label="submaps")
        if loops:
            ax.add_collection(LineCollection([[m[a.i, :2], m[a.j, :2]] for a in loops], colors=COLORS["loops"],
                                             linewidths=0.4, alpha=0.6 if len(loops) > 30 else 1.0))
        ax.plot([], [], lw=0.5, color=COLORS["loops"], label="loop edges")
        if ax is ax_after:
            # an ellipse wider than a quarter of the view hides the map under it: left out, and counted
            span = max_ellipse * max(lim[1] - lim[0], lim[3] - lim[2])
            shown = [e for e in ellipses if np.ptp(e, axis=0).max() <= span]
            ax.add_collection(LineCollection(shown, colors=COLORS["ellipses"], linewidths=0.4))
            left_out = len(ellipses) - len(shown)
            ax.plot([], [], lw=0.4, color=COLORS["ellipses"], label=f"{n_sigma:g}$\\sigma$ ellipses" +
                    (f" ({left_out} too wide to draw)" if left_out else ""))
        ax.set_title(title)
        _equal_axes(ax, lim)
        _legend_below(ax, ncol=3 if ax.get_position().width * ax.figure.get_figwidth() > 2.5 else 2)
    return lim


LEGEND_GAP_IN = 0.3  # between an axes' bottom and its legend: room for tick labels and the x label


def _legend_below(ax, ncol: int = 2):
    """A legend under the axes' x label (``LEGEND_GAP_IN`` below the axes, whatever their size)."""
    from matplotlib.transforms import ScaledTranslation

    shift = ScaledTranslation(0.0, -LEGEND_GAP_IN, ax.figure.dpi_scale_trans)
    return ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), bbox_transform=ax.transAxes + shift,
                     ncol=ncol, frameon=False, columnspacing=0.8, handletextpad=0.4, borderaxespad=0.0)


def _aspect(lim) -> float:
    return (lim[3] - lim[2]) / max(lim[1] - lim[0], 1e-9)


# Margins (inches) of the fixed panel layout: the figures keep their size whatever the data.
_LEFT, _RIGHT, _TOP, _GAP = 0.5, 0.08, 0.2, 0.12
_ROW_IN = 0.105  # one legend row at PAPER_STYLE's legend.fontsize


def panel_figure(aspect: float, n: int = 2, stacked: bool = False, width_in: float = COLUMN_WIDTH_IN,
                 legend_rows: int = 3, max_panel_h: float = 3.2, right_in: float = _RIGHT):
    """A Figure ``width_in`` wide with ``n`` equal axes side by side (or ``stacked``), each of
    data aspect ``aspect`` (height / width), with room under each for its legend; returns
    ``(fig, axes)``. Inches, not fractions: fonts keep their printed size."""
    from matplotlib.figure import Figure

    usable = width_in - _LEFT - right_in
    w = usable if stacked else (usable - (n - 1) * _GAP) / n
    h = w * aspect
    if h > max_panel_h:  # tall maps: narrower panels, centred
        w, h = max_panel_h / aspect, max_panel_h
    below = LEGEND_GAP_IN + legend_rows * _ROW_IN + 0.08
    cell_h = _TOP + h + below
    height = cell_h * (n if stacked else 1)
    fig = Figure(figsize=(width_in, height))
    axes = []
    x_free = usable - (w if stacked else n * w + (n - 1) * _GAP)
    for k in range(n):
        if stacked:
            x, y = _LEFT + x_free / 2, height - (k + 1) * cell_h + below
        else:
            x, y = _LEFT + x_free / 2 + k * (w + _GAP), below
        axes.append(fig.add_axes((x / width_in, y / height, w / width_in, h / height)))
    return fig, axes


def loop_closing_figure(result, truth_xy: np.ndarray | None = None, width_in: float = COLUMN_WIDTH_IN):
    """The before/after figure at ``width_in``: panels side by side on the same limits, or stacked
    when the map is much wider than tall. Build and save it inside :func:`paper_style`."""
    aspect = _aspect(bounds(result.world_poses(open_loop=True), result.world_poses(), truth_xy))
    stacked = aspect < 0.55
    entries = 4 + (truth_xy is not None)  # the after panel's: path, submaps, loop edges, ellipses (+ truth)
    rows = -(-entries // (3 if stacked else 2))
    fig, (ax0, ax1) = panel_figure(aspect, 2, stacked, width_in, legend_rows=rows)
    plot_loop_closing(ax0, ax1, result, truth_xy)
    if not stacked:  # the same y scale: the right panel needs no tick labels of its own
        ax1.set_ylabel("")
        ax1.tick_params(labelleft=False)
    return fig


def submaps_figure(world_poses, scan_submap, extents, submap_poses, width_in: float = COLUMN_WIDTH_IN):
    """:func:`plot_submap_boundaries` with a colorbar (submap index) at ``width_in``."""
    boxes = [_submap_box(g, T) for g, T in zip(extents, submap_poses)]
    aspect = _aspect(bounds(np.asarray(world_poses), *boxes))
    fig, (ax,) = panel_figure(aspect, 1, width_in=width_in, legend_rows=0, max_panel_h=4.0, right_in=0.75)
    mappable = plot_submap_boundaries(ax, world_poses, scan_submap, extents, submap_poses)
    pos = ax.get_position()
    cax = fig.add_axes((pos.x1 + 0.08 / width_in, pos.y0, 0.08 / width_in, pos.height))
    fig.colorbar(mappable, cax=cax, label="submap index")
    return fig


# --- the batch summary ----------------------------------------------------------------------

# (row key, axis label) in order of preference: the first that some row has is drawn.
_METRICS = (("rel_all_trans_mean_m", "relations error, mean translation [m]"),
            ("ate_closed_m", "ATE closed loop, aligned RMSE [m]"))


def _metric(rows: list[dict]):
    for key, label in _METRICS:
        if any(r.get(key) is not None for r in rows):
            return key, label
    return None, "no accuracy reference"


def plot_batch_summary(ax, rows: list[dict]) -> None:
    """Bars of each job's accuracy (relations metric, else ATE), grouped by log and coloured by
    config and sweep point; wall time as black diamonds on a twin axis; failed jobs marked x."""
    import matplotlib

    key, label = _metric(rows)
    variants = list(dict.fromkeys(_variant(r) for r in rows))
    cmap = matplotlib.colormaps["tab10"]
    x, ticks, groups = 0.0, [], {}
    for r in rows:
        if groups and r["log"] not in groups:
            x += 0.6  # a gap between logs
        groups.setdefault(r["log"], []).append(x)
        ticks.append(x)
        value = r.get(key) if key else None
        color = cmap(variants.index(_variant(r)) % 10)
        ax.bar(x, value if value is not None else 0.0, width=0.8, color=color,
               label=_variant(r) if _variant(r) not in ax.get_legend_handles_labels()[1] else None)
        if r["status"] == "failed":
            ax.plot(x, 0.0, marker="x", color="red", ms=10, mew=2)
        x += 1.0
    ax.set_xticks([float(np.mean(xs)) for xs in groups.values()], list(groups), fontsize="small")
    ax.set_ylabel(label)
    ax.set_title("hslam batch: accuracy per job (bars), wall time (diamonds)")
    ax.legend(loc="upper left", fontsize="small", title="config")
    twin = ax.twinx()
    wall = np.array([np.nan if r.get("wall_s") is None else r["wall_s"] for r in rows], dtype=float)
    twin.plot(ticks, wall, ls="none", marker="D", color="black")
    twin.set_ylabel("wall time [s]")
    twin.set_ylim(bottom=0.0)


def _variant(row: dict) -> str:
    """The config name with its sweep values."""
    sweep = ", ".join(f"{k}={v}" for k, v in row["sweep"].items())
    return f"{row['config']} ({sweep})" if sweep else row["config"]


def batch_summary_figure(rows: list[dict]):
    """The figure of :func:`plot_batch_summary`, sized to the number of jobs."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(max(6.0, 0.6 * len(rows) + 2.0), 4.5), layout="constrained")
    plot_batch_summary(fig.add_subplot(), rows)
    return fig


def error_figure(label: str, traj: Trajectory, ground_truth: Trajectory | None, stamps, errors, what: str,
                 connect: bool = True):
    """Three panels: the trajectory (and its reference), an error over time and its histogram."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4.5), layout="constrained")
    ax_path, ax_time, ax_hist = fig.subplots(1, 3)
    plot_trajectories(ax_path, {label: traj}, ground_truth=ground_truth)
    plot_error_over_time(ax_time, stamps, errors, what, connect=connect)
    plot_error_histogram(ax_hist, errors, what)
    return fig
