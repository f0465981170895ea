"""The run loop: reader -> local SLAM -> global EKF (+ loop closing) -> results.

``Pipeline.run`` streams a log through the stages and returns a
``RunResult``; ``hslam.outputs`` writes it. No file I/O happens here.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import pickle
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import se2
from .config import Config
from .errors import HslamError
from .estimation.closer import LoopCloser
from .estimation.ekf import SubmapEKF
from .estimation.loops import LoopAttempt
from .local_slam import LocalSLAM
from .mapping.store import SubmapStore
from .odometry import make_odometry
from .types import Scan

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """Everything a run produced, in memory."""

    stamps: np.ndarray            # (n,) scan stamps
    scan_submap: np.ndarray       # (n,) submap index of each scan
    T_submap_laser: np.ndarray    # (n, 3) each scan's laser pose in its submap
    submap_poses: np.ndarray      # (k, 3) EKF posterior T_world_submap
    submap_poses_open_loop: np.ndarray  # (k, 3) the chain before any loop update
    covariance: np.ndarray        # (3k, 3k) EKF covariance
    grids: SubmapStore            # submap grids, cropped to what they observed (a sequence)
    edges: list[tuple[int, int, np.ndarray, np.ndarray]]  # (i, j, z, R): odometry chain + accepted loops
    loops: list[LoopAttempt]
    counts: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    memory: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    T_base_laser: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the laser's mounting offset

    def world_poses(self, open_loop: bool = False, frame: str = "base") -> np.ndarray:
        """Every scan's world pose: of the robot base, ``T_world_submap (+) T_submap_laser (-) T_base_laser``
        (``frame="base"``, what odometry and most ground truth describe), or of the laser
        (``frame="laser"``). The world frame is submap 0's, i.e. the first laser pose."""
        m = self.submap_poses_open_loop if open_loop else self.submap_poses
        laser = se2.compose(m[self.scan_submap], self.T_submap_laser)
        if frame == "laser":
            return laser
        if frame != "base":
            raise ValueError(f"frame must be 'base' or 'laser', got {frame!r}")
        return se2.compose(laser, se2.inverse(self.T_base_laser))


@dataclass
class _State:
    """Everything a run carries from scan to scan: what a checkpoint holds."""

    local: LocalSLAM
    ekf: SubmapEKF
    store: SubmapStore
    closer: LoopCloser | None
    chain: list = field(default_factory=lambda: [np.zeros(3)])
    edges: list = field(default_factory=list)
    stamps: list = field(default_factory=list)
    ids: list = field(default_factory=list)
    poses: list = field(default_factory=list)
    slam_s: float = 0.0
    odom_time_offset: float | None = None  # the reader's offset this run used (estimated or configured)
    T_base_laser: np.ndarray = field(default_factory=lambda: np.zeros(3))  # of the first scan
    peak_rss_mb: dict = field(default_factory=dict)  # scans -> peak RSS so far (MB), every PROFILE_EVERY scans


PROFILE_EVERY = 10_000
CHECKPOINT = "state.pkl"


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class _CheckpointUnpickler(pickle.Unpickler):
    """Unpickles a checkpoint, refusing every global but the classes a checkpoint holds: a crafted
    ``state.pkl`` cannot name ``os.system``, ``builtins.eval`` or any other callable (the "restricting
    globals" recipe of the pickle documentation). hslam classes are allowed from the modules whose
    state a run carries, and only classes, never functions."""

    _MODULES = ("hslam.estimation.", "hslam.local_slam", "hslam.mapping.", "hslam.matching.",
                "hslam.odometry", "hslam.pipeline", "hslam.preprocess", "hslam.types", "hslam.se2")
    _GLOBALS = {("collections", "OrderedDict"), ("collections", "deque"), ("numpy", "dtype"), ("numpy", "ndarray"),
                ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
                ("numpy._core.numeric", "_frombuffer"), ("numpy.core.multiarray", "_reconstruct"),
                ("numpy.core.multiarray", "scalar"), ("numpy.core.numeric", "_frombuffer"),
                ("pathlib", "PosixPath"), ("pathlib", "WindowsPath"), ("pathlib", "Path")}

    def find_class(self, module: str, name: str):
        if (module, name) in self._GLOBALS:
            return super().find_class(module, name)
        if module.startswith(self._MODULES) and "." not in name:
            found = super().find_class(module, name)
            if isinstance(found, type) and not issubclass(found, BaseException):
                return found
        raise pickle.UnpicklingError(f"it refers to {module}.{name}, which no hslam checkpoint holds")


class Pipeline:
    """Hierarchical submap SLAM over one log.

    With ``checkpoint_dir`` and ``checkpoint_every > 0`` the run writes its state
    there atomically every ``checkpoint_every`` scans (finished submaps are
    written once, into ``checkpoint_dir/submaps``); ``run(..., resume=True)``
    continues from the last checkpoint and ends exactly as a run left alone.
    """

    def __init__(self, cfg: Config, loops: bool = True, checkpoint_dir: Path | None = None,
                 checkpoint_every: int = 0):
        self.cfg = cfg
        self.loops_enabled = loops and cfg.loops.enabled
        self.checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
        self.checkpoint_every = checkpoint_every if checkpoint_dir is not None else 0

    def _start(self, first: Scan, path) -> _State:
        cfg = self.cfg
        odometry = make_odometry(cfg.odometry, has_odometry=first.odom is not None)
        if cfg.odometry.source == "auto" and first.odom is None:
            log.warning("%s has no wheel odometry: lidar-only (odometry.source auto -> %s)", path, odometry.name)
        if self.checkpoint_every and not getattr(odometry, "checkpointable", True):
            raise HslamError(f"checkpoints are not supported with odometry.source {odometry.name}")
        local = LocalSLAM(cfg.local, cfg.submaps, cfg.grid, cfg.matcher, cfg.preprocess, odometry, cfg.dynamic,
                          loop_cloud_path=cfg.loops.cloud_path if self.loops_enabled else 0.0)
        ekf = SubmapEKF(origin_sigma=(cfg.loops.origin_sigma,) * 3)
        spill = (self.checkpoint_dir / "submaps") if self.checkpoint_every else cfg.store.spill_dir
        store = SubmapStore(cfg.grid, cfg.store.budget_mb, spill)
        closer = LoopCloser(cfg.loops, cfg.matcher, cfg.preprocess, store) if self.loops_enabled else None
        return _State(local, ekf, store, closer)

    def _checkpoint(self, state: _State) -> None:
        from .io.atomic import atomic_open

        with atomic_open(self.checkpoint_dir / CHECKPOINT, "wb") as f:
            pickle.dump({"version": 1, "scans": len(state.stamps), "state": state}, f,
                        protocol=pickle.HIGHEST_PROTOCOL)

    def _resume(self) -> _State:
        path = self.checkpoint_dir / CHECKPOINT
        try:
            with open(path, "rb") as f:
                data = _CheckpointUnpickler(f).load()
        except FileNotFoundError:
            raise HslamError(f"{path}: no checkpoint to resume from") from None
        except (pickle.UnpicklingError, EOFError, AttributeError, TypeError, ValueError, IndexError) as e:
            raise HslamError(f"{path}: unreadable checkpoint ({e})") from None
        if not isinstance(data, dict) or data.get("version") != 1 or not isinstance(data.get("state"), _State):
            raise HslamError(f"{path}: not an hslam checkpoint (version 1)")
        state = data["state"]
        # the spilled submaps live beside the checkpoint: found from wherever the run is resumed
        state.store.directory = self.checkpoint_dir / "submaps"
        return state

    def run(self, reader, progress=None, resume: bool = False) -> RunResult:
        t0 = time.perf_counter()
        if resume:
            state = self._resume()
            reader = self._with_offset(reader, state.odom_time_offset)
            scans = itertools.islice(reader.scans(), len(state.stamps), None)
        else:
            reader, offset = self._calibrated(reader)
            scans = iter(reader.scans())
            first = next(scans, None)
            if first is None:
                raise HslamError(f"{reader.path}: the log has no scans")
            state = self._start(first, reader.path)
            state.odom_time_offset = offset
            state.T_base_laser = np.asarray(first.T_base_laser, dtype=float).copy()
            scans = itertools.chain([first], scans)
        if progress is not None and state.stamps:
            progress(len(state.stamps))
        slam_before = state.slam_s
        for scan in scans:
            self._step(state, scan)
            if self.checkpoint_every and len(state.stamps) % self.checkpoint_every == 0:
                state.slam_s = slam_before + time.perf_counter() - t0
                self._checkpoint(state)
            if len(state.stamps) % PROFILE_EVERY == 0:
                state.peak_rss_mb[len(state.stamps)] = _peak_rss_mb()
            if progress is not None:
                progress(1)
        state.peak_rss_mb[len(state.stamps)] = _peak_rss_mb()
        state.slam_s = slam_before + time.perf_counter() - t0
        if state.local.n_observing == 0:
            raise HslamError(f"{reader.path}: none of its {len(state.stamps)} scans has a usable reading "
                             "(every range is zero, invalid or a no-return): there is nothing to map")
        return self._result(state, reader)

    def _calibrated(self, reader):
        """The reader with the estimated odometry time offset (wheel odometry only), and the offset."""
        cfg = self.cfg.odometry
        if not cfg.estimate_time_offset or cfg.source not in ("auto", "wheel"):
            return reader, reader.config.odom_time_offset
        from .calibration import estimate_time_offset

        found = estimate_time_offset(reader, self.cfg, cfg.calibration_s, cfg.max_time_offset)
        if found is None:
            return reader, reader.config.odom_time_offset
        return self._with_offset(reader, found[0]), found[0]

    @staticmethod
    def _with_offset(reader, offset):
        if offset is None or offset == reader.config.odom_time_offset:
            return reader
        from .io import open_log

        return open_log(reader.path, dataclasses.replace(reader.config, odom_time_offset=offset))

    @staticmethod
    def _step(state: _State, scan: Scan) -> None:
        rec, start = state.local.process(scan)
        state.stamps.append(rec.stamp)
        state.ids.append(rec.submap)
        state.poses.append(rec.T_submap_laser)
        if start is not None:
            state.ekf.add_submap(start.parent, start.T_parent_new, start.covariance)
            state.chain.append(se2.compose(state.chain[start.parent], start.T_parent_new))
            state.edges.append((start.parent, start.index, start.T_parent_new, start.covariance))
            state.store.append(start.finished.grid.crop(margin=2))
            if state.closer is not None:
                state.closer.add_submap(start.parent, start.covariance)
        if state.closer is not None:
            state.edges.extend(state.closer.step(rec, state.local, state.ekf))

    @staticmethod
    def _result(state: _State, reader) -> RunResult:
        store, closer, local = state.store, state.closer, state.local
        store.append(local.submap.grid.crop(margin=2))
        n = len(state.stamps)
        attempts = closer.attempts if closer is not None else []
        return RunResult(
            stamps=np.asarray(state.stamps), scan_submap=np.asarray(state.ids, dtype=np.int64),
            T_submap_laser=np.asarray(state.poses).reshape(n, 3), submap_poses=state.ekf.poses(),
            submap_poses_open_loop=np.asarray(state.chain), covariance=state.ekf.P, grids=store,
            edges=state.edges, loops=list(attempts),
            counts={"scans": n, "submaps": len(store), "unmatched": local.n_unmatched,
                    "velocity_matches": local.n_velocity,
                    "loops_accepted": sum(a.accepted for a in attempts),
                    "loops_rejected": sum(not a.accepted for a in attempts),
                    "submaps_spilled": store.spills, "submaps_loaded": store.loads,
                    "reader_skipped": reader.stats.as_dict()},
            calibration={"odom_time_offset": state.odom_time_offset},
            T_base_laser=state.T_base_laser,
            memory={"peak_rss_mb_at_scans": dict(state.peak_rss_mb),
                    "ekf_covariance_mb": state.ekf.covariance_nbytes / 2**20,
                    "submap_index_mb": store.index_nbytes / 2**20,
                    "submaps_resident_mb": store.resident_nbytes / 2**20},
            timings={"slam_s": state.slam_s, "scans_per_s": n / state.slam_s if state.slam_s > 0 else float("nan")},
        )
