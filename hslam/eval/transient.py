"""What walked through a real log, found without the moving-object layer: a check of the layer where no
truth of the people exists (issue 15: fr079's and fr-clinic's ``map_moving.png``).

A return of scan ``k`` is *transient* when the scans ``dt_s`` before and after both see through its place:
their beam at its bearing reaches ``margin`` beyond it (or returns nothing). Something stood there at ``k``
and neither before nor after; a wall, a chair or a door frame that is there the whole time is not. Each
scan's transient returns are clustered (``cluster_gap``; person-sized: at least ``min_points`` returns
within ``max_extent``), the clusters linked scan to scan into tracks (the nearest cluster of the last
``link_s`` within ``link_base + max_speed * dt``), and a track that travels ``min_travel`` over
``min_clusters`` clusters is something that walked through.

The check uses the run's own poses (a scan placed wrongly by more than ``margin`` makes walls transient), and
it misses whatever moves along the beams (someone walking ahead of the robot stands in the earlier scan's
beam). Validated on the simulated office with its moving objects (``tests/test_transient.py``). Core code:
no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .. import se2


@dataclass(frozen=True)
class TransientConfig:
    dt_s: float = 1.0          # the scans compared are this long before and after (s)
    max_gap_s: float = 0.5     # ... found within this of those times, else the scan is not judged (s)
    margin: float = 0.3        # a beam sees through a place when it reaches this far beyond it (m)
    max_range: float = 40.0    # returns beyond this are not judged (m)
    cluster_gap: float = 0.25  # returns closer than this belong to one cluster (m)
    min_points: int = 2        # a cluster has at least this many returns ...
    max_extent: float = 1.0    # ... and spans at most this (m): a person, not a wall
    link_s: float = 2.0        # a track continues through gaps up to this (s) ...
    link_base: float = 0.3     # ... to the nearest cluster within link_base + max_speed * gap (m)
    max_speed: float = 1.8     # (m/s): a brisk walk
    min_travel: float = 1.0    # a track that walks: its ends at least this far apart (m) ...
    min_clusters: int = 4      # ... over at least this many clusters


@dataclass(frozen=True)
class Cluster:
    scan: int             # the scan's position in the sequence given
    stamp: float
    center: np.ndarray    # (2,) world
    points: np.ndarray    # (n, 2) world


def _hits(ranges, angles, range_min, range_max, max_range):
    ok = np.isfinite(ranges) & (ranges > range_min) & (ranges < min(range_max, max_range))
    return ranges[ok], angles[ok]


def sees_through(ranges, angles, range_min: float, range_max: float, T_world_laser, world, margin: float):
    """Which ``world`` points (n, 2) a scan (its beams, taken at ``T_world_laser``) sees beyond by ``margin``:
    the beam nearest each point's bearing returns nothing or ends at least ``margin`` farther away."""
    local = se2.transform_points(se2.inverse(T_world_laser), world)
    r, bearing = np.hypot(local[:, 0], local[:, 1]), np.arctan2(local[:, 1], local[:, 0])
    order = np.argsort(angles)
    a = angles[order]
    k = np.clip(np.searchsorted(a, bearing), 1, len(a) - 1)
    k = np.where(np.abs(bearing - a[k - 1]) < np.abs(bearing - a[k]), k - 1, k)
    step = np.median(np.diff(a)) if len(a) > 1 else np.inf
    inside = (bearing >= a[0] - step / 2) & (bearing <= a[-1] + step / 2)
    rr = ranges[order][k]
    valid = np.isfinite(rr) & (rr > range_min)
    miss = ~np.isfinite(rr) | (rr >= range_max)
    return inside & (miss | (valid & (rr > r + margin)))


def transient_clusters(scans, laser_poses, cfg: TransientConfig = TransientConfig()) -> list[Cluster]:
    """Person-sized clusters of transient returns, scan by scan (module docstring). ``scans``: a sequence of
    ``hslam.types.Scan``; ``laser_poses`` (n, 3): where the run put each one's laser (world)."""
    poses = np.asarray(laser_poses, dtype=float).reshape(-1, 3)
    stamps = np.array([s.stamp for s in scans], dtype=float)
    if len(scans) != len(poses):
        raise ValueError(f"{len(scans)} scans but {len(poses)} poses")
    out: list[Cluster] = []
    for k, s in enumerate(scans):
        before = int(np.searchsorted(stamps, stamps[k] - cfg.dt_s, side="right")) - 1
        after = int(np.searchsorted(stamps, stamps[k] + cfg.dt_s))
        if (before < 0 or after >= len(scans) or stamps[k] - cfg.dt_s - stamps[before] > cfg.max_gap_s
                or stamps[after] - stamps[k] - cfg.dt_s > cfg.max_gap_s):
            continue
        r, a = _hits(s.ranges, s.angles, s.range_min, s.range_max, cfg.max_range)
        if len(r) < cfg.min_points:
            continue
        world = se2.transform_points(poses[k], np.c_[r * np.cos(a), r * np.sin(a)])
        gone = np.ones(len(world), dtype=bool)
        for j in (before, after):
            o = scans[j]
            gone &= sees_through(o.ranges, o.angles, o.range_min, o.range_max, poses[j], world, cfg.margin)
        pts = world[gone]
        if len(pts) < cfg.min_points:
            continue
        tree = cKDTree(pts)
        n, label = connected_components(tree.sparse_distance_matrix(tree, cfg.cluster_gap), directed=False)
        for c in range(n):
            q = pts[label == c]
            if len(q) >= cfg.min_points and np.ptp(q, axis=0).max() <= cfg.max_extent:
                out.append(Cluster(k, float(stamps[k]), q.mean(axis=0), q))
    return out


def link_tracks(clusters: list[Cluster], cfg: TransientConfig = TransientConfig()) -> list[list[Cluster]]:
    """Clusters (in scan order) linked into tracks: each continues the open track whose last cluster is
    nearest within ``link_base + max_speed * gap``, gap at most ``link_s``; one cluster per track and scan."""
    tracks: list[list[Cluster]] = []
    live: list[list[Cluster]] = []
    for c in clusters:
        live = [t for t in live if c.stamp - t[-1].stamp <= cfg.link_s]
        best, best_d = None, np.inf
        for t in live:
            last = t[-1]
            if last.scan == c.scan:
                continue
            d = float(np.hypot(*(c.center - last.center)))
            if d <= cfg.link_base + cfg.max_speed * (c.stamp - last.stamp) and d < best_d:
                best, best_d = t, d
        if best is None:
            best = []
            tracks.append(best)
            live.append(best)
        best.append(c)
    return tracks


def walked(track: list[Cluster], cfg: TransientConfig = TransientConfig()) -> bool:
    """Whether a track is something that walked through (``min_travel`` over ``min_clusters``)."""
    return len(track) >= cfg.min_clusters and float(np.hypot(*(track[-1].center - track[0].center))) >= cfg.min_travel


def walking_tracks(scans, laser_poses, cfg: TransientConfig = TransientConfig()) -> list[list[Cluster]]:
    """The tracks of transient returns that walked through (module docstring), longest first."""
    tracks = [t for t in link_tracks(transient_clusters(scans, laser_poses, cfg), cfg) if walked(t, cfg)]
    return sorted(tracks, key=len, reverse=True)


@dataclass(frozen=True)
class Coverage:
    tracks: int   # walking tracks
    cells: int    # cells their returns fall in (inside the grid)
    marked: int   # ... of which within ``reach`` cells of a cell the layer marks moving

    @property
    def share(self) -> float:
        return self.marked / self.cells if self.cells else float("nan")

    def to_json(self) -> dict:
        return {"tracks": self.tracks, "cells": self.cells, "marked": self.marked, "share": self.share}


def coverage(tracks: list[list[Cluster]], grid, moving: np.ndarray, reach: int = 1) -> Coverage:
    """How many of the cells the ``tracks``' returns fall in lie within ``reach`` cells of a ``moving`` cell
    of ``grid`` (a mosaic and its ``hslam.mapping.dynamic.moving_cells`` mask; ``reach`` as in
    ``hslam.eval.moving.score``: the mosaic resamples rotated submaps to the nearest cell)."""
    pts = np.vstack([c.points for t in tracks for c in t]) if tracks else np.zeros((0, 2))
    cells = grid.world_to_cell(pts)
    cells = np.unique(cells[grid.contains(cells)], axis=0)
    near = binary_dilation(moving, np.ones((3, 3), bool), iterations=reach) if reach > 0 else moving
    hit = int(near[cells[:, 1], cells[:, 0]].sum()) if len(cells) else 0
    return Coverage(len(tracks), len(cells), hit)
