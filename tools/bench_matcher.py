"""Milliseconds per match of the real-time correlative matcher and of the
branch-and-bound matcher at a narrow and a wide window, on a synthetic
20 m x 20 m room with random boxes (fixed seed), after JIT warm-up.

    python tools/bench_matcher.py [--beams 360] [--repeats 20] [--resolution 0.05]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from hslam.matching import BranchBoundMatcher, LikelihoodGrid, MatcherConfig, _kernels, match
from hslam.matching.search import SearchWindow, scan_cells, search_window


def synthetic_room(res: float, rng) -> np.ndarray:
    """Log-odds grid: outer walls, a partition and 25 random boxes."""
    n = int(round(20.0 / res))
    lo = np.full((n, n), -1.0)
    lo[[0, -1], :] = lo[:, [0, -1]] = 2.0
    lo[: n // 2, n // 3] = 2.0
    for _ in range(25):
        x, y = rng.integers(10, n - 40, 2)
        w, h = rng.integers(4, 30, 2)
        lo[y, x:x + w] = lo[y + h, x:x + w] = 2.0
        lo[y:y + h + 1, x] = lo[y:y + h + 1, x + w] = 2.0
    return lo


def ray_cast(lo: np.ndarray, res: float, pose, beams: int, max_range: float = 15.0) -> np.ndarray:
    """Scan-frame endpoints: first occupied cell along each beam, sampled every res / 4."""
    ang = np.linspace(-np.pi, np.pi, beams, endpoint=False)
    r = np.arange(res, max_range, res / 4.0)
    x = pose[0] + np.cos(pose[2] + ang)[:, None] * r
    y = pose[1] + np.sin(pose[2] + ang)[:, None] * r
    ix = np.clip((x / res).astype(int), 0, lo.shape[1] - 1)
    iy = np.clip((y / res).astype(int), 0, lo.shape[0] - 1)
    hit = lo[iy, ix] > 0
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
    keep = first >= 0
    rng_ = r[first[keep]]
    return np.stack([rng_ * np.cos(ang[keep]), rng_ * np.sin(ang[keep])], axis=1)


def time_ms(fn, repeats: int) -> tuple[float, float]:
    """Median and minimum wall time of ``fn`` in ms, after one JIT warm-up call
    (the minimum is the robust figure on a shared machine)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times)), float(np.min(times))


def exhaustive_ms(grid, pts, prior, cfg, window, angles: int = 3) -> float:
    """Exhaustive search of ``window``, extrapolated from ``angles`` of its headings."""
    win = search_window(pts, grid.resolution, cfg, window)
    mid = win.angle_offsets.shape[0] // 2
    sub = SearchWindow(win.angle_offsets[mid:mid + angles], win.angular_step, win.nx, win.ny, win.resolution)
    cells = scan_cells(pts, prior, sub, grid.origin, grid.resolution)
    _, best = time_ms(lambda: _kernels._score_volume(grid.values, cells, win.nx, win.ny), 2)
    return best * win.angle_offsets.shape[0] / angles


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beams", type=int, default=360)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--resolution", type=float, default=0.05)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    res = args.resolution
    lo = synthetic_room(res, rng)
    cfg = MatcherConfig()
    grid = LikelihoodGrid.from_log_odds(lo, (0.0, 0.0), res, cfg.smoothing_sigma)
    truth = np.array([7.3, 6.1, 0.4])
    pts = ray_cast(lo, res, truth, args.beams)
    prior = truth + np.array([0.08, -0.06, math.radians(3.0)])
    t0 = time.perf_counter()
    bnb = BranchBoundMatcher(grid, cfg)
    precompute = (time.perf_counter() - t0) * 1e3
    wide = (5.0, 5.0, math.radians(30.0))
    far_prior = truth + np.array([3.0, -2.5, math.radians(20.0)])
    print(f"grid {lo.shape[1]}x{lo.shape[0]} at {res} m, {len(pts)} points, "
          f"branch-and-bound precompute {precompute:.1f} ms")
    rows = [("real-time  +-0.15 m +-5 deg", lambda: match(grid, pts, prior, cfg)),
            ("bnb narrow +-0.15 m +-5 deg", lambda: bnb.match(pts, prior)),
            ("bnb wide   +-5 m +-30 deg", lambda: bnb.match(pts, far_prior, wide))]
    for name, fn in rows:
        median, best = time_ms(fn, args.repeats)
        print(f"{name}: {median:7.2f} ms/match median, {best:6.2f} min  (score {fn().score:.3f})")
    print(f"exhaustive +-5 m +-30 deg: {exhaustive_ms(grid, pts, far_prior, cfg, wide):9.0f} ms/match "
          f"(extrapolated from 3 headings)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
