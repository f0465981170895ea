"""The batch summary figure: accuracy per job as bars grouped by log, wall time on a twin axis.

Like :mod:`hslam.plotting`, it draws on a given ``Axes`` and never creates a
window; :func:`hslam.batch.write_results` builds the figure and saves it.
"""

from __future__ import annotations

import numpy as np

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
