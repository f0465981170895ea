"""Mapping with known poses: a planted room is recovered; real corrected logs give crisp maps; hslam map."""

import argparse
import itertools

import numpy as np
import pytest
from PIL import Image

from hslam.errors import HslamError
from hslam.io import ReaderConfig, open_log
from hslam.io.mapfile import read_map_server
from hslam.mapping.grid import GridConfig
from hslam.mapping.known_poses import build_map
from hslam.mapping.render import render_png
from hslam.preprocess import PreprocessConfig, scan_points, to_frame
from hslam.types import Scan

W, H = 8.0, 5.0  # room [O, O + W] x [O, O + H], walls mid-cell (not on a cell boundary) at 0.05 m
O = 0.026
ANGLES = np.deg2rad(np.arange(-90.0, 90.0, 1.0))


def _room_scans(n, seed, no_return_every=7):
    rng = np.random.default_rng(seed)
    for i in range(n):
        pose = np.array([rng.uniform(1, W - 1), rng.uniform(1, H - 1), rng.uniform(-np.pi, np.pi)])
        a = pose[2] + ANGLES
        c, s = np.cos(a), np.sin(a)
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (W - pose[0]) / c, -pose[0] / c)
            ty = np.where(s > 0, (H - pose[1]) / s, -pose[1] / s)
        r = np.minimum(np.abs(tx), np.abs(ty))
        lost = (np.arange(r.size) % no_return_every == 0) & (r > 3.0)
        r[lost] = 81.9  # no return (from walls beyond a 3 m free cap): freed to the cap, no hit
        yield Scan(index=i, stamp=float(i), ranges=r, angles=ANGLES.copy(), range_max=80.0, pose=pose + [O, O, 0.0])


def test_planted_room_walls_occupied_inside_free():
    grid = build_map(_room_scans(200, 0), GridConfig(resolution=0.05), PreprocessConfig(free_cap=3.0))
    p = grid.probability()
    xs = np.linspace(0.3, W - 0.3, 60)
    walls = np.concatenate([np.stack([xs, np.full(60, y)], 1) for y in (O, O + H)]) + [O, 0.0]
    c = grid.world_to_cell(walls)
    assert (p[c[:, 1], c[:, 0]] > 0.65).mean() > 0.95
    inside = np.stack(np.meshgrid(np.linspace(0.3, W - 0.3, 30), np.linspace(0.3, H - 0.3, 20)), -1).reshape(-1, 2) + O
    c = grid.world_to_cell(inside)
    assert (p[c[:, 1], c[:, 0]] < 0.196).mean() > 0.98
    x0, y0, x1, y1 = grid.extent  # cropped to what was observed: the room (misses stop at the walls' cells)
    assert O - 0.05 < x0 <= O and O + W <= x1 < O + W + 0.05 and O - 0.05 < y0 <= O and O + H <= y1 < O + H + 0.05


def test_scan_without_pose_and_empty_log_are_clear_errors():
    scans = list(_room_scans(3, 1))
    bad = Scan(index=3, stamp=3.0, ranges=scans[0].ranges, angles=ANGLES, range_max=80.0)
    with pytest.raises(HslamError, match="scan 3 .* no given pose"):
        build_map(scans + [bad], GridConfig(), PreprocessConfig())
    with pytest.raises(HslamError, match="no scans"):
        build_map([], GridConfig(), PreprocessConfig())


def test_render_png_crops_and_shades(tmp_path):
    grid = build_map(_room_scans(100, 2), GridConfig(resolution=0.1), PreprocessConfig(free_cap=3.0))
    w, h = render_png(grid, tmp_path / "room.png", margin_m=0.5)
    img = np.asarray(Image.open(tmp_path / "room.png"))
    assert img.shape == (h, w) == (grid.shape[0] + 10, grid.shape[1] + 10)  # observed box + 5 cells a side
    assert img[h // 2, w // 2] > 240 and img[5, w // 2] < 30  # free inside, wall at the top row
    assert (img[:5] == img[0, 0]).all() and 100 < img[0, 0] < 200  # mid-gray unknown margin


def _endpoint_fraction(path, every=10):
    """Fraction of (every ``every``-th scan's) endpoints on occupied cells, exactly and within one cell."""
    from scipy.ndimage import maximum_filter

    grid = build_map(open_log(path, ReaderConfig()).scans(), GridConfig(), PreprocessConfig())
    occ = grid.probability() > 0.65
    near = maximum_filter(occ, size=3)
    on = close = total = 0
    for s in itertools.islice(open_log(path, ReaderConfig()).scans(), 0, None, every):
        c = grid.world_to_cell(to_frame(s.pose, scan_points(s, PreprocessConfig()).hits))
        assert grid.contains(c).all()
        on += occ[c[:, 1], c[:, 0]].sum()
        close += near[c[:, 1], c[:, 0]].sum()
        total += len(c)
    return on / total, close / total


# Measured at 0.05 m cells, p_hit 0.7, p_miss 0.4: intel 0.778 / 0.949, fr079 0.613 / 0.841
# (fr079 has people walking and furniture; with beam_angles=spread intel drops to 0.740).
@pytest.mark.realdata
@pytest.mark.parametrize("name, exact, within_one", [
    ("intel-corrected.log.gz", 0.75, 0.93),
    ("freiburg-079-corrected.log.gz", 0.58, 0.82),
])
def test_real_log_endpoints_fall_on_walls(datasets, name, exact, within_one):
    on, close = _endpoint_fraction(datasets / "corrected" / name)
    assert on >= exact and close >= within_one, (on, close)


@pytest.mark.realdata
def test_cli_writes_map_server_pair_and_png(datasets, tmp_path, capsys):
    from hslam.cli import map as map_cli

    parser = argparse.ArgumentParser()
    map_cli.register(parser.add_subparsers())
    args = parser.parse_args(["map", str(datasets / "corrected" / "intel-corrected.log.gz"),
                              "-o", str(tmp_path / "out"), "--resolution", "0.1"])
    assert args.func(args) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("map: 910 scans") and "\n" not in line
    m = read_map_server(tmp_path / "out" / "map.yaml")
    assert m.resolution == 0.1 and 300 < m.image.shape[0] < 600 and 300 < m.image.shape[1] < 600
    assert (m.occupancy() == 100).mean() > 0.02 and (m.occupancy() == 0).mean() > 0.2
    assert Image.open(tmp_path / "out" / "map.png").size[0] > 300
