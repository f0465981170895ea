"""Figures for papers (issue 12 item 7): before/after panels on shared limits with a legend each,
ground truth overlaid, submaps readable at 600 submaps, a scale bar on map.png, paper sizes and
fonts, every figure format, ``hslam run --figure-format`` and ``output.figure_format``."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from hslam import plotting, se2
from hslam.cli import main
from hslam.config import Config, OutputConfig, load_config
from hslam.errors import ConfigError
from hslam.mapping.grid import GridConfig, OccupancyGrid
from hslam.mapping.render import nice_length, render_png
from hslam.runner.outputs import OUTPUT_FILES, write_figures


@dataclass
class _Loop:
    i: int
    j: int
    accepted: bool = True


@dataclass
class _Meta:
    extent: tuple


@dataclass
class _Grids:
    meta: list = field(default_factory=list)


class _Result:
    """What the figures read of a ``RunResult``: a square lap drifting open loop, ``k`` submaps."""

    def __init__(self, k: int = 12, scans_per_submap: int = 10):
        n = k * scans_per_submap
        t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        self._after = np.stack([10 * np.cos(t), 6 * np.sin(t), t + np.pi / 2], axis=1)
        drift = np.linspace(0.0, 1.0, n)[:, None] * np.array([3.0, -2.0, 0.2])
        self._before = self._after + drift
        self.scan_submap = np.repeat(np.arange(k), scans_per_submap)
        self.submap_poses = self._after[::scans_per_submap].copy()
        self.submap_poses_open_loop = self._before[::scans_per_submap].copy()
        self.covariance = np.eye(3 * k) * 0.01
        self.loops = [_Loop(0, k - 1), _Loop(1, k - 2, accepted=False)]
        self.grids = _Grids([_Meta((-2.0, -2.0, 3.0, 2.5)) for _ in range(k)])
        self.stamps = np.arange(n, dtype=float)

    def world_poses(self, open_loop: bool = False) -> np.ndarray:
        return self._before if open_loop else self._after


def _two_axes():
    fig = Figure()
    return fig, fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)


def test_before_and_after_share_limits_and_scale_each_with_a_legend():
    result = _Result()
    _, before, after = _two_axes()
    lim = plotting.plot_loop_closing(before, after, result)
    assert before.get_xlim() == after.get_xlim() == pytest.approx(lim[:2])
    assert before.get_ylim() == after.get_ylim() == pytest.approx(lim[2:])
    # both paths inside the shared limits (the drifted open loop is not cut off)
    for ax, poses in ((before, result.world_poses(open_loop=True)), (after, result.world_poses())):
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        assert poses[:, 0].min() > x0 and poses[:, 0].max() < x1
        assert poses[:, 1].min() > y0 and poses[:, 1].max() < y1
        assert ax.get_aspect() == 1.0  # equal scale in x and y
    for ax in (before, after):
        legend = ax.get_legend()
        assert legend is not None
        labels = [t.get_text() for t in legend.get_texts()]
        assert "submaps" in labels and "loop edges" in labels
    assert "open loop" in [t.get_text() for t in before.get_legend().get_texts()]
    assert "loops closed" in [t.get_text() for t in after.get_legend().get_texts()]


def test_ground_truth_overlaid_on_both_panels_and_within_the_limits():
    result = _Result()
    truth = result.world_poses() + np.array([0.0, 9.0, 0.0])  # reaches beyond both paths
    _, before, after = _two_axes()
    plotting.plot_loop_closing(before, after, result, truth_xy=truth)
    for ax in (before, after):
        assert "truth" in [t.get_text() for t in ax.get_legend().get_texts()]
        (line,) = [ln for ln in ax.get_lines() if ln.get_label() == "truth"]
        np.testing.assert_allclose(line.get_xydata(), truth[:, :2])
        assert truth[:, 1].max() < ax.get_ylim()[1]


def test_truth_in_world_anchors_at_the_first_scan():
    from hslam.runner.outputs import truth_in_world
    from hslam.types import Trajectory

    result = _Result()
    result._after = se2.between(result._after[0], result._after)  # the world frame is the first pose's
    result.T_submap_laser = np.zeros((len(result.stamps), 3))
    T = np.array([5.0, -3.0, 0.7])  # the ground truth's own world frame
    truth = Trajectory(result.stamps, se2.compose(T, result.world_poses()))
    np.testing.assert_allclose(truth_in_world(result, truth) - result.world_poses(), 0.0, atol=1e-9)
    assert truth_in_world(result, None) is None


def test_submaps_readable_with_600():
    """A continuous colormap by submap index (not a 10-colour cycle), thin solid outlines, a colorbar."""
    result = _Result(k=600, scans_per_submap=3)
    fig = Figure()
    ax = fig.add_subplot(1, 1, 1)
    mappable = plotting.plot_submap_boundaries(ax, result.world_poses(), result.scan_submap,
                                               [m.extent for m in result.grids.meta], result.submap_poses)
    assert mappable.norm.vmin == 0 and mappable.norm.vmax == 599
    outlines = ax.collections[0]
    assert len(outlines.get_paths()) == 600
    assert all(ls[1] is None for ls in outlines.get_linestyles())  # solid
    assert max(outlines.get_linewidths()) <= 0.5
    colours = {tuple(np.round(c, 4)) for c in outlines.get_edgecolors()}
    assert len(colours) > 100  # one colour per index, not a cycle of 10
    fig = plotting.submaps_figure(result.world_poses(), result.scan_submap,
                                  [m.extent for m in result.grids.meta], result.submap_poses)
    assert any(a.get_ylabel() == "submap index" for a in fig.axes)  # the colorbar


def test_paper_size_and_explicit_fonts():
    result = _Result()
    with plotting.paper_style():
        fig = plotting.loop_closing_figure(result)
        assert fig.get_figwidth() == pytest.approx(plotting.COLUMN_WIDTH_IN)
        before, after = fig.axes[:2]
        for text in [before.title, before.xaxis.label, *before.get_xticklabels(),
                     *before.get_legend().get_texts()]:
            assert 5.5 <= text.get_fontsize() <= 9.0, text
    # a wide map stacks the panels, still one column wide
    wide = _Result()
    wide._after[:, 1] *= 0.1
    wide._before[:, 1] *= 0.1
    with plotting.paper_style():
        fig = plotting.loop_closing_figure(wide)
    a, b = fig.axes[:2]
    assert a.get_position().y0 > b.get_position().y1 and fig.get_figwidth() == pytest.approx(3.5)
    assert a.get_xlim() == b.get_xlim()


@pytest.mark.parametrize("fmt", ["png", "pdf", "svg"])
def test_figure_files_in_each_format(tmp_path, fmt):
    names = write_figures(tmp_path, _Result(), fmt)
    assert names == [f"submaps.{fmt}", f"loop_closing.{fmt}"]
    for name in names:
        path = tmp_path / name
        assert name in OUTPUT_FILES  # --overwrite removes it
        if fmt == "png":
            with Image.open(path) as img:
                img.verify()
            with Image.open(path) as img:
                assert img.size[0] == pytest.approx(3.5 * 300, abs=2)  # 3.5 in at 300 dpi
        elif fmt == "pdf":
            data = path.read_bytes()
            assert data.startswith(b"%PDF-") and b"%%EOF" in data[-64:]
        else:
            assert ET.parse(path).getroot().tag.endswith("svg")


def _grid() -> OccupancyGrid:
    g = OccupancyGrid(GridConfig(resolution=0.05), origin=np.zeros(2), shape=(400, 600))
    g.logodds[:, :] = -2.0
    g.logodds[100:102, 50:550] = 3.5
    g.last_scan[:, :] = 1
    return g


def test_nice_length():
    assert [nice_length(v) for v in (0.7, 1.0, 3.0, 7.4, 19.0, 260.0)] == [0.5, 1.0, 2.0, 5.0, 10.0, 200.0]


def test_map_png_scale_bar(tmp_path):
    g = _grid()
    render_png(g, tmp_path / "plain.png")
    render_png(g, tmp_path / "bar.png", scale_bar=True)
    plain = np.asarray(Image.open(tmp_path / "plain.png"))
    bar = np.asarray(Image.open(tmp_path / "bar.png"))
    assert plain.shape == bar.shape
    diff = plain != bar
    rows, cols = np.nonzero(diff)
    assert rows.min() > bar.shape[0] * 0.6 and cols.max() < bar.shape[1] * 0.5  # lower left corner
    # the bar: 5 m (a fifth of the 31 m wide picture, rounded down) = 100 cells of 5 cm, black
    def longest_black(row):
        best = run = 0
        for v in row:
            run = run + 1 if v == 0 else 0
            best = max(best, run)
        return best

    inside = bar[rows.min() + 1:rows.max(), :cols.max() + 1]  # within the box's outline
    assert max(longest_black(r) for r in inside) == pytest.approx(5.0 / 0.05, abs=1)


def test_output_config_figure_format(tmp_path):
    assert OutputConfig().figure_format == "png" and Config().output.figure_format == "png"
    path = tmp_path / "c.yaml"
    path.write_text("output:\n  figure_format: svg\n")
    assert load_config(path).output.figure_format == "svg"
    path.write_text("output:\n  figure_format: gif\n")
    with pytest.raises(ConfigError, match="output.figure_format"):
        load_config(path)


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("office")
    assert main(["sim", "office", "-o", str(d), "--seed", "0", "--scans", "150", "--format", "carmen",
                 "--no-progress"]) == 0
    return d


def test_cli_figure_format(short_log, tmp_path, capsys):
    out = tmp_path / "svg"
    assert main(["run", str(short_log / "log.clf.gz"), "-o", str(out), "--quiet", "--figure-format", "svg",
                 "--ground-truth", str(short_log / "ground_truth.tum")]) == 0
    for name in ("submaps.svg", "loop_closing.svg"):
        assert ET.parse(out / name).getroot().tag.endswith("svg")
    assert not (out / "submaps.png").exists() and not (out / "loop_closing.png").exists()
    assert load_config(out / "config.yaml").output.figure_format == "svg"
    for name in ("map.png", "map_open_loop.png"):  # maps stay PNG, the open-loop one too
        with Image.open(out / name) as img:
            img.verify()
    # the config key, and a bad value as one error line
    cfg = tmp_path / "pdf.yaml"
    cfg.write_text("output:\n  figure_format: pdf\n")
    out = tmp_path / "pdf"
    assert main(["run", str(short_log / "log.clf.gz"), "-o", str(out), "--quiet", "-c", str(cfg)]) == 0
    assert (out / "loop_closing.pdf").read_bytes().startswith(b"%PDF-")
    capsys.readouterr()
    cfg.write_text("output:\n  figure_format: gif\n")
    assert main(["run", str(short_log / "log.clf.gz"), "-o", str(tmp_path / "gif"), "--quiet", "-c", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hslam: error: ") and "figure_format" in err[0]
    with pytest.raises(SystemExit) as e:
        main(["run", str(short_log / "log.clf.gz"), "--figure-format", "gif"])
    assert e.value.code == 2


def test_ellipses_wider_than_the_view_are_left_out_and_counted():
    result = _Result()
    result.covariance[3:5, 3:5] = np.eye(2) * 1e4  # submap 1: a 3-sigma ellipse 600 m wide
    _, before, after = _two_axes()
    plotting.plot_loop_closing(before, after, result)
    (ellipses,) = [c for c in after.collections if len(c.get_paths()) == len(result.submap_poses) - 1]
    labels = [t.get_text() for t in after.get_legend().get_texts()]
    assert any("(1 too wide to draw)" in t for t in labels)
