"""The run loop: reader -> local SLAM -> global EKF (+ loop closing) -> results.

``Pipeline.run`` streams a log through the stages and returns a
``RunResult``; ``hslam.outputs`` writes it. No file I/O happens here.
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from . import se2
from .config import Config
from .estimation.ekf import SubmapEKF
from .errors import HslamError
from .estimation.loops import LoopAttempt
from .local_slam import LocalSLAM
from .mapping.grid import OccupancyGrid
from .odometry import make_odometry

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """Everything a run produced, in memory."""

    stamps: np.ndarray            # (n,) scan stamps
    scan_submap: np.ndarray       # (n,) submap index of each scan
    T_submap_laser: np.ndarray    # (n, 3) each scan's pose in its submap
    submap_poses: np.ndarray      # (k, 3) EKF posterior T_world_submap
    submap_poses_open_loop: np.ndarray  # (k, 3) the chain before any loop update
    covariance: np.ndarray        # (3k, 3k) EKF covariance
    grids: list[OccupancyGrid]    # submap grids, cropped to what they observed
    edges: list[tuple[int, int, np.ndarray, np.ndarray]]  # (i, j, z, R): odometry chain + accepted loops
    loops: list[LoopAttempt]
    counts: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    def world_poses(self, open_loop: bool = False) -> np.ndarray:
        """Every scan's world pose ``T_world_submap (+) T_submap_laser``."""
        m = self.submap_poses_open_loop if open_loop else self.submap_poses
        return se2.compose(m[self.scan_submap], self.T_submap_laser)


class Pipeline:
    """Hierarchical submap SLAM over one log."""

    def __init__(self, cfg: Config, loops: bool = True):
        self.cfg = cfg
        self.loops_enabled = loops and cfg.loops.enabled

    def run(self, reader, progress=None) -> RunResult:
        cfg = self.cfg
        t0 = time.perf_counter()
        scans = iter(reader.scans())
        first = next(scans, None)
        if first is None:
            raise HslamError(f"{reader.path}: the log has no scans")
        odometry = make_odometry(cfg.odometry, has_odometry=first.odom is not None)
        local = LocalSLAM(cfg.local, cfg.submaps, cfg.grid, cfg.matcher, cfg.preprocess, odometry)
        ekf = SubmapEKF(origin_sigma=(cfg.loops.origin_sigma,) * 3)
        chain = [np.zeros(3)]
        grids: list[OccupancyGrid] = []
        edges = []
        closer = None
        if self.loops_enabled:
            from .estimation.closer import LoopCloser
            closer = LoopCloser(cfg.loops, cfg.matcher, cfg.preprocess)
        stamps, ids, poses = [], [], []

        for scan in itertools.chain([first], scans):
            rec, start = local.process(scan)
            stamps.append(rec.stamp)
            ids.append(rec.submap)
            poses.append(rec.T_submap_laser)
            if start is not None:
                ekf.add_submap(start.parent, start.T_parent_new, start.covariance)
                chain.append(se2.compose(chain[start.parent], start.T_parent_new))
                edges.append((start.parent, start.index, start.T_parent_new, start.covariance))
                grids.append(start.finished.grid.crop(margin=2))
                if closer is not None:
                    closer.add_submap(start.parent, grids[-1], start.covariance)
            if closer is not None:
                accepted = closer.step(rec, local, ekf)
                edges.extend(accepted)
            if progress is not None:
                progress(1)
        grids.append(local.submap.grid.crop(margin=2))
        elapsed = time.perf_counter() - t0
        n = len(stamps)
        return RunResult(
            stamps=np.asarray(stamps), scan_submap=np.asarray(ids, dtype=np.int64),
            T_submap_laser=np.asarray(poses).reshape(n, 3), submap_poses=ekf.poses(),
            submap_poses_open_loop=np.asarray(chain), covariance=ekf.P, grids=grids, edges=edges,
            loops=list(closer.attempts) if closer is not None else [],
            counts={"scans": n, "submaps": len(grids), "unmatched": local.n_unmatched,
                    "loops_accepted": sum(a.accepted for a in closer.attempts) if closer else 0,
                    "loops_rejected": sum(not a.accepted for a in closer.attempts) if closer else 0,
                    "reader_skipped": reader.stats.as_dict()},
            timings={"slam_s": elapsed, "scans_per_s": n / elapsed if elapsed > 0 else float("nan")},
        )
