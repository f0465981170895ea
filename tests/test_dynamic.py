"""Moving-object layer (Wang 2004, Figure 3.25): kernel == NumPy reference, the log-odds left alone, the
in/out rule on a planted wall and object, registration noise, the seed legend, and a simulated office with
moving people scored against the simulator's truth (precision, recall, the trajectory unchanged)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hslam.cli import main
from hslam.eval.moving import score, score_run, truth_masks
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


def test_the_layer_leaves_the_log_odds_alone():
    """With or without the layer, the same scans give the same stationary log-odds, bit for bit."""
    a = OccupancyGrid(CFG, (-5.0, -5.0), (90, 100))
    b = OccupancyGrid(CFG, (-5.0, -5.0), (90, 100))
    for pose, hits, misses in _scans(5, 200):
        insert_scan(a, pose, hits, misses, DYN)
        insert_scan(b, pose, hits, misses)
    assert (a.moving > 0).sum() > 50
    assert np.array_equal(a.logodds, b.logodds) and np.array_equal(a.last_scan, b.last_scan)


def _wall_grid(hit_margin=0.1):
    """A wall at x = 5.02 m seen 20 times head-on from the origin (0.05 m cells): a free corridor before it."""
    g = OccupancyGrid(GridConfig(resolution=0.05, hit_margin=hit_margin), (-1.0, -2.0), (80, 160))
    wall, = _beam_scan([5.02])
    for _ in range(20):
        insert_scan(g, np.zeros(3), wall, np.zeros((0, 2)), DYN)
    return g, wall


def test_a_return_just_off_a_wall_is_registration_noise():
    """Returns landing a cell in front of the wall, in free cells: not moved in (the wall lies within
    noise_radius + r tan(noise_angle_deg), 0.09 m at 5 m, of them); the same returns 1.5 m in front are."""
    g, wall = _wall_grid(hit_margin=0.0)  # the cells right in front of the wall are freed
    iy = int(np.floor(-g.origin[1] / 0.05))
    ix = int(np.floor((4.98 - g.origin[0]) / 0.05))
    assert g.logodds[iy, ix] < DYN.free_below and g.logodds[iy, ix + 1] > DYN.occupied_above
    insert_scan(g, np.zeros(3), wall * (4.98 / 5.02), np.zeros((0, 2)), DYN)
    assert not moving_mask(g.logodds, g.moving, DYN).any()
    insert_scan(g, np.zeros(3), wall * (3.5 / 5.02), np.zeros((0, 2)), DYN)
    assert moving_mask(g.logodds, g.moving, DYN)[iy, int(np.floor((3.5 - g.origin[0]) / 0.05))]


def test_a_beam_ending_just_behind_an_occupied_cell_does_not_move_it_out():
    """A return 0.14 m behind the wall frees the wall cells (hit_margin 0.1 m) but they lie within
    noise_radius of its end: no moved-out evidence; a return 1 m behind does move them out."""
    g, wall = _wall_grid()
    for behind, moved in ((0.14, False), (1.0, True)):
        insert_scan(g, np.zeros(3), wall * ((5.02 + behind) / 5.02), np.zeros((0, 2)), DYN)
        assert (g.moving > 0).any() == moved, behind


def test_a_person_walking_through_does_not_become_a_wall():
    g = OccupancyGrid(CFG, (-1.0, -2.0), (40, 80))
    wall, person = _beam_scan([5.0, 2.5])
    for k in range(40):
        insert_scan(g, np.zeros(3), person if k % 4 == 3 else wall, np.zeros((0, 2)), DYN)  # back every 4th scan
    c = (20, int(np.floor(3.5 / 0.1)))
    assert g.logodds[c] < 0 < g.moving[c]


def test_the_truth_lies_where_the_estimate_put_each_scan():
    """A person (a 0.2 m box) 3 m ahead of a robot driving 20 m along a wall; the estimate bows 0.5 m sideways,
    which no one SE(2) aligns away. A perfect layer marks exactly where the estimate put the person's returns:
    judged per scan it scores 1 / 1 and the band covers the map's wall; judged by one alignment for the run
    (the old scorer) most marks fall outside the person's inflated footprint. A wall's returns marked 1 m off
    the map's wall still count against the layer."""
    g = OccupancyGrid(CFG, (-2.0, -4.0), (80, 260))
    n = 21
    gt = np.stack([np.linspace(0.0, 20.0, n), np.zeros(n), np.zeros(n)], axis=1)
    est = gt + np.stack([np.zeros(n), 0.5 * np.sin(np.linspace(0.0, np.pi, n)), np.zeros(n)], axis=1)
    person = np.stack([np.full(5, 2.9), np.linspace(-0.1, 0.1, 5)], axis=1)            # its near side
    wall = np.stack([np.linspace(-1.0, 3.0, 41), np.full(41, 3.0)], axis=1)             # y = 3, laser frame
    scans = [np.concatenate([person, wall])] * n
    objects = [np.array([[1.0, x + 3.0, 0.0, 0.0, 0.0, 0.2, 0.2]]) for x in gt[:, 0]]
    marked = np.zeros(g.shape, bool)
    on_wall = np.zeros(g.shape, bool)
    for T in est:
        for pts, mask in ((person, marked), (wall, on_wall)):
            c = g.world_to_cell(transform_points(T, pts))
            mask[c[:, 1], c[:, 0]] = True
    g.logodds[on_wall] = 2.0  # the map's wall
    segments = np.array([[-3.0, 3.0, 25.0, 3.0]])
    region, seen, band = truth_masks(g, scans, est, gt, objects, segments, align="scan")
    assert band[on_wall].all() and not band[marked].any()
    per_scan = score(marked, region, seen, band)
    assert per_scan.precision == 1.0 and per_scan.recall == 1.0
    one = score(marked, *truth_masks(g, scans, est, gt, objects, segments, align="global"))
    assert one.precision < 0.8  # measured 0.68
    stray = marked.copy()
    c = g.world_to_cell(transform_points(est[10], wall - [0.0, 1.0]))
    stray[c[:, 1], c[:, 0]] = True
    wrong = score(stray, region, seen, band)
    assert wrong.true_marked == per_scan.true_marked and wrong.marked - wrong.true_marked > 30  # of 41 returns


# --- scenario: the office with its four moving objects ------------------------------------------
SCANS = 500
# Measured (office --moving-objects --seed 0 --scans 500, --no-loops): precision 0.992, recall 0.960.


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    d = tmp_path_factory.mktemp("moving")
    sim, on, off = d / "sim", d / "on", d / "off"
    assert main(["sim", "office", "--moving-objects", "-o", str(sim), "--seed", "0", "--scans", str(SCANS),
                 "--format", "carmen", "--no-progress"]) == 0
    for out in (on, off):
        (d / f"{out.name}.yaml").write_text(f"dynamic:\n  enabled: {'true' if out is on else 'false'}\n")
        assert main(["run", str(sim / "log.clf.gz"), "-o", str(out), "--quiet", "--no-loops",
                     "--ground-truth", str(sim / "ground_truth.tum"), "-c", str(d / f"{out.name}.yaml")]) == 0
    return score_run(sim, on), on, off


def test_moving_cells_precision_and_recall(scored):
    r, on, off = scored
    print(json.dumps(r))
    assert r["marked"] > 200 and r["seen"] > 200
    assert r["precision"] >= 0.9 and r["recall"] >= 0.9


def test_the_layer_only_watches(scored):
    """The matcher scores against the plain log-odds, which the layer leaves alone: the trajectory with the
    layer is the one without it, bit for bit."""
    _, on, off = scored
    assert (on / "trajectory.tum").read_bytes() == (off / "trajectory.tum").read_bytes()


def test_run_writes_filtered_and_seed_maps(scored):
    _, on, off = scored
    assert (on / "map_moving.png").is_file() and (on / "map.png").is_file()
    assert not (off / "map_moving.png").exists()
