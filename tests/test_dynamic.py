"""Moving-object layer (Wang 2004, Figure 3.25): kernel == NumPy reference, the in/out rule on a
planted wall and object, the seed legend, and a simulated office with moving people scored
against the simulator's truth (precision, recall, ATE with vs without the layer)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hslam.cli import main
from hslam.eval.moving import score_run
from hslam.mapping.dynamic import DynamicConfig, moving_mask, stationary_view
from hslam.mapping.grid import GridConfig, OccupancyGrid
from hslam.mapping.inserter import insert_scan, insert_scan_reference
from hslam.mapping.render import UNKNOWN_GRAY, seed_legend
from hslam.se2 import inverse, transform_points

CFG = GridConfig(resolution=0.1)
DYN = DynamicConfig()


def _scans(seed, n):
    """A wall seen again and again, plus random blobs that come and go (moving evidence both ways)."""
    rng = np.random.default_rng(seed)
    wall = np.stack([np.linspace(0.0, 3.0, 31), np.full(31, 2.0)], axis=1)
    blob = rng.uniform(-2, 4, (6, 2))
    for k in range(n):
        pose = np.array([rng.uniform(-1, 4), rng.uniform(-3, 1), rng.uniform(-np.pi, np.pi)])
        here = blob[(k // 10) % 6] + rng.normal(0, 0.1, (12, 2))  # a blob stays ~10 scans, then moves
        pts = np.concatenate([wall + rng.normal(0, 0.02, wall.shape), here])
        yield pose, transform_points(inverse(pose), pts), rng.normal(0, 5, (rng.integers(0, 6), 2))


def test_kernel_matches_reference_with_moving_layer():
    a = OccupancyGrid(CFG, (-5.0, -5.0), (90, 100))
    b = OccupancyGrid(CFG, (-5.0, -5.0), (90, 100))
    for pose, hits, misses in _scans(3, 200):
        insert_scan(a, pose, hits, misses, DYN)
        insert_scan_reference(b, pose, hits, misses, DYN)
    assert np.array_equal(a.logodds, b.logodds) and np.array_equal(a.last_scan, b.last_scan)
    assert np.array_equal(a.moving, b.moving)
    assert (a.moving > 0).sum() > 50 and (a.moving == DYN.moving_max).any()  # both rules and the clamp ran


def test_layer_off_is_the_plain_inserter():
    a = OccupancyGrid(CFG, (-5.0, -5.0), (90, 100))
    b = OccupancyGrid(CFG, (-5.0, -5.0), (90, 100))
    for pose, hits, misses in _scans(4, 60):
        insert_scan(a, pose, hits, misses)
        insert_scan_reference(b, pose, hits, misses)
    assert a.moving is None and np.array_equal(a.logodds, b.logodds)


def _beam_scan(targets):
    """Beams from the origin along +x at small angles, ending at range ``targets[k]``."""
    ang = np.radians(np.linspace(-3, 3, 7))
    return [np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1) for r in targets]


def test_wall_and_an_object_that_comes_and_goes():
    """Wall at 5 m; a person at 2.5 m for 3 scans (moved in); a box at 3.5 m from the start that leaves
    (moved out). Both end moving, the wall stationary; the matcher's view holds no obstacle at either."""
    g = OccupancyGrid(CFG, (-1.0, -2.0), (40, 80))
    origin = np.zeros(3)
    wall, person, box = _beam_scan([5.0, 2.5, 3.5])
    for k in range(25):
        hits = box if k < 10 else (person if 15 <= k < 18 else wall)
        insert_scan(g, origin, hits, np.zeros((0, 2)), DYN)
    cell = lambda x: (int(np.floor((0 - g.origin[1]) / 0.1)), int(np.floor((x - g.origin[0]) / 0.1)))  # noqa: E731
    mask = moving_mask(g.logodds, g.moving, DYN)
    view = stationary_view(g.logodds, g.moving, DYN, CFG.l0)
    assert mask[cell(2.55)] and mask[cell(3.55)], "the person and the box are moving"
    assert not mask[cell(5.05)] and g.logodds[cell(5.05)] > DYN.occupied_above, "the wall is stationary"
    assert view[cell(2.55)] <= CFG.l0 and view[cell(3.55)] <= CFG.l0 and view[cell(5.05)] > 0
    assert not mask[cell(1.05)] and not mask[cell(4.55)], "free corridor cells are not moving"
    img = seed_legend(g)
    assert img[cell(2.55)] > UNKNOWN_GRAY > img[cell(5.05)] and img[cell(1.05)] == UNKNOWN_GRAY


def test_a_person_walking_through_does_not_become_a_wall():
    g = OccupancyGrid(CFG, (-1.0, -2.0), (40, 80))
    wall, person = _beam_scan([5.0, 2.5])
    for k in range(40):
        insert_scan(g, np.zeros(3), person if k % 4 == 3 else wall, np.zeros((0, 2)), DYN)  # back every 4th scan
    c = (20, int(np.floor(3.5 / 0.1)))
    assert g.logodds[c] < 0 < g.moving[c]


# --- scenario: the office with its four moving objects ------------------------------------------
SCANS = 500
# Measured (office --moving-objects --seed 0 --scans 500, --no-loops): precision 0.999, recall 0.940,
# ATE 0.035 m with the layer vs 0.069 m without (800 scans with loops: 0.998 / 0.936, 0.036 vs 0.050 m).


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    d = tmp_path_factory.mktemp("moving")
    sim, on, off = d / "sim", d / "on", d / "off"
    assert main(["sim", "office", "--moving-objects", "-o", str(sim), "--seed", "0", "--scans", str(SCANS),
                 "--format", "carmen", "--no-progress"]) == 0
    (d / "on.yaml").write_text("dynamic:\n  enabled: true\n")
    for out, extra in ((on, ["-c", str(d / "on.yaml")]), (off, [])):
        assert main(["run", str(sim / "log.clf.gz"), "-o", str(out), "--quiet", "--no-loops",
                     "--ground-truth", str(sim / "ground_truth.tum"), *extra]) == 0
    return score_run(sim, on), on, off


def test_moving_cells_precision_and_recall(scored):
    r, on, off = scored
    print(json.dumps(r))
    assert r["marked"] > 200 and r["seen"] > 200
    assert r["precision"] >= 0.9 and r["recall"] >= 0.9


def test_layer_does_not_hurt_the_trajectory(scored):
    _, on, off = scored
    ate = [json.loads((p / "report.json").read_text())["ground_truth"]["ate_closed"]["rmse_aligned"]
           for p in (on, off)]
    print("ATE with / without the layer", ate)
    assert ate[0] <= ate[1] * 1.05 + 0.002


def test_run_writes_filtered_and_seed_maps(scored):
    _, on, off = scored
    assert (on / "map_moving.png").is_file() and (on / "map.png").is_file()
    assert not (off / "map_moving.png").exists()
