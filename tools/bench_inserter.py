"""Benchmark the scan inserter: synthetic 180-beam scans in a 16 m x 12 m room.

Ranges come from casting each beam against the room's walls (so up to about
10 m, as indoors); a fraction of beams are no-returns, freed up to the cap.
Prints scans/s and beams/s after JIT warm-up, on one core.

    python tools/bench_inserter.py [--scans 5000] [--resolution 0.05] [--no-return 0.05] [--dynamic]

``--dynamic`` also updates the moving-object layer (``hslam.mapping.dynamic``, its defaults).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hslam.mapping.dynamic import DynamicConfig
from hslam.mapping.grid import GridConfig, OccupancyGrid
from hslam.mapping.inserter import insert_scan

ROOM = (16.0, 12.0)


def room_ranges(pose, angles):
    """Distance from ``pose`` along each beam to the walls of the room ``[0, W] x [0, H]``."""
    a = pose[2] + angles
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (ROOM[0] - pose[0]) / c, -pose[0] / c)
        ty = np.where(s > 0, (ROOM[1] - pose[1]) / s, -pose[1] / s)
    return np.minimum(np.abs(tx), np.abs(ty))


def make_scans(n, rng, no_return_frac, cap):
    angles = np.deg2rad(np.arange(180) - 89.5)
    scans = []
    for _ in range(n):
        pose = np.array([rng.uniform(3, ROOM[0] - 3), rng.uniform(3, ROOM[1] - 3), rng.uniform(-np.pi, np.pi)])
        r = np.minimum(room_ranges(pose, angles), 10.0)
        miss = rng.random(180) < no_return_frac
        ca, sa = np.cos(angles), np.sin(angles)
        hits = np.stack([r * ca, r * sa], axis=1)[~miss]
        misses = np.stack([cap * ca, cap * sa], axis=1)[miss]
        scans.append((pose, hits, misses))
    return scans


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=5000)
    ap.add_argument("--resolution", type=float, default=0.05)
    ap.add_argument("--no-return", type=float, default=0.05, help="fraction of no-return beams")
    ap.add_argument("--cap", type=float, default=10.0, help="free-space cap of no-return beams (m)")
    ap.add_argument("--dynamic", action="store_true", help="with the moving-object layer")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    scans = make_scans(args.scans, rng, args.no_return, args.cap)
    grid = OccupancyGrid(GridConfig(resolution=args.resolution), (-12.0, -12.0), (int(40 / args.resolution),) * 2)
    dynamic = DynamicConfig() if args.dynamic else None
    insert_scan(grid, *scans[0], dynamic=dynamic)  # JIT warm-up (or load from cache)
    t0 = time.perf_counter()
    for s in scans:
        insert_scan(grid, *s, dynamic=dynamic)
    dt = time.perf_counter() - t0
    beams = sum(h.shape[0] + m.shape[0] for _, h, m in scans)
    print(f"{'with' if args.dynamic else 'without'} the moving-object layer, {len(scans)} scans, {beams} beams, {args.resolution} m cells: "
          f"{len(scans) / dt:.0f} scans/s, {beams / dt:.3g} beams/s ({dt * 1e6 / len(scans):.0f} us/scan)")


if __name__ == "__main__":
    main()
