"""The run loop: reader -> local SLAM -> global EKF (+ loop closing) -> results.

``Pipeline.run`` streams a log through the stages and returns a
``RunResult``; :mod:`hslam.runner` runs the pre-passes before it (the odometry
time offset), writes its results and its checkpoints. The pipeline opens and
writes no file itself: it reads the reader it is given, hands its state to the
checkpoint sink it is given, and the submap store spills grids only into the
folder named in the config (``store.spill_dir``) or by that sink.
"""

from __future__ import annotations

import itertools
import logging
import resource
import time
from dataclasses import dataclass, field

import numpy as np

from . import se2
from .config import Config
from .errors import HslamError
from .estimation.ekf import SubmapEKF
from .estimation.loops import LoopAttempt, LoopCloser
from .local_slam import LocalSLAM
from .mapping.store import SubmapStore
from .odometry import SOURCES, make_odometry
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


    def to_state(self) -> dict:
        """The run's state as a tree of arrays and scalars (what :mod:`hslam.runner.checkpoint` stores)."""
        i, j, z, R = zip(*self.edges) if self.edges else ((), (), (), ())
        return {"local": self.local.to_state(), "odometry_source": self.local.odometry.name,
                "ekf": self.ekf.to_state(), "store": self.store.to_state(),
                "closer": None if self.closer is None else self.closer.to_state(),
                "chain": np.array(self.chain, dtype=np.float64).reshape(-1, 3),
                "edges": {"i": np.array(i, dtype=np.int64), "j": np.array(j, dtype=np.int64),
                          "z": np.array(z, dtype=np.float64).reshape(-1, 3),
                          "R": np.array(R, dtype=np.float64).reshape(-1, 3, 3)},
                "stamps": np.array(self.stamps, dtype=np.float64), "ids": np.array(self.ids, dtype=np.int64),
                "poses": np.array(self.poses, dtype=np.float64).reshape(-1, 3),
                "slam_s": self.slam_s, "odom_time_offset": self.odom_time_offset, "T_base_laser": self.T_base_laser,
                "peak_rss_mb": {"scans": np.array(list(self.peak_rss_mb), dtype=np.int64),
                                "mb": np.array(list(self.peak_rss_mb.values()), dtype=np.float64)}}

    def restore(self, f, scans: int) -> None:
        """Take back :meth:`to_state`'s tree, every value checked (``f``: a ``hslam.runner.checkpoint.Fields``)."""
        self.local.restore(f.section("local"))
        self.ekf.restore(f.section("ekf"))
        self.store.restore(f.section("store"))
        k = self.ekf.n_submaps
        f.check(len(self.store) == k - 1, "store", f"{len(self.store)} finished submaps for {k} in the EKF")
        f.check(self.local.submap.index == k - 1, "local", f"the active submap is not submap {k - 1}")
        f.check((self.closer is None) == (not f.has("closer")), "closer", "loop closing on in one, off in the other")
        if self.closer is not None:
            self.closer.restore(f.section("closer"), k)
        self.chain = list(f.array("chain", np.float64, (k, 3)))
        e = f.section("edges")
        i, j = e.array("i", np.int64, (None,)), e.array("j", np.int64, (None,))
        z, R = e.array("z", np.float64, (len(i), 3)), e.array("R", np.float64, (len(i), 3, 3))
        e.check(len(j) == len(i) and ((i >= 0) & (i < k) & (j >= 0) & (j < k)).all(), "i",
                f"not one submap pair 0..{k - 1} per edge")
        self.edges = [(int(i[n]), int(j[n]), z[n], R[n]) for n in range(len(i))]
        self.stamps = [float(t) for t in f.array("stamps", np.float64, (scans,))]
        ids = f.array("ids", np.int64, (scans,))
        f.check(((ids >= 0) & (ids < k)).all(), "ids", f"a submap index outside 0..{k - 1}")
        self.ids = [int(v) for v in ids]
        self.poses = list(f.array("poses", np.float64, (scans, 3)))
        self.slam_s = f.number("slam_s")
        self.odom_time_offset = f.number("odom_time_offset", optional=True)
        self.T_base_laser = f.array("T_base_laser", np.float64, (3,))
        p = f.section("peak_rss_mb")
        at = p.array("scans", np.int64, (None,))
        self.peak_rss_mb = dict(zip(map(int, at), map(float, p.array("mb", np.float64, (len(at),)))))


PROFILE_EVERY = 10_000


def peak_rss_mb() -> float:
    """This process's peak resident memory so far (MB; Linux's ``ru_maxrss`` is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class Pipeline:
    """Hierarchical submap SLAM over one log.

    With a checkpoint sink ``checkpoints`` (:class:`hslam.runner.checkpoint.Checkpoints`:
    ``every``, ``submap_dir`` and ``write(tree, scans)``) the run hands it its state every
    ``checkpoints.every`` scans, and its finished submaps live in ``checkpoints.submap_dir``;
    ``run(..., resume=(scans, fields))`` continues from such a state and ends exactly as a
    run left alone.
    """

    def __init__(self, cfg: Config, loops: bool = True, checkpoints=None):
        self.cfg = cfg
        self.loops_enabled = loops and cfg.loops.enabled
        self.checkpoints = checkpoints
        self.checkpoint_every = checkpoints.every if checkpoints is not None else 0

    def _start(self, first: Scan, path) -> _State:
        cfg = self.cfg
        odometry = make_odometry(cfg.odometry, has_odometry=first.odom is not None)
        if cfg.odometry.source == "auto" and first.odom is None:
            log.warning("%s has no wheel odometry: lidar-only (odometry.source auto -> %s)", path, odometry.name)
        if self.checkpoint_every and not odometry.checkpointable:
            raise HslamError(f"checkpoints are not supported with odometry.source {odometry.name}")
        return self._build(odometry)

    def _build(self, odometry) -> _State:
        cfg = self.cfg
        local = LocalSLAM(cfg.local, cfg.submaps, cfg.grid, cfg.matcher, cfg.preprocess, odometry, cfg.dynamic,
                          loop_cloud_path=cfg.loops.cloud_path if self.loops_enabled else 0.0)
        ekf = SubmapEKF(origin_sigma=(cfg.loops.origin_sigma,) * 3)
        if self.checkpoint_every:
            store = SubmapStore(cfg.grid, cfg.store.budget_mb, directory=self.checkpoints.submap_dir)
        else:
            store = SubmapStore(cfg.grid, cfg.store.budget_mb, spill_dir=cfg.store.spill_dir)
        closer = (LoopCloser(cfg.loops, cfg.matcher, cfg.preprocess, store, cfg.local.match_range)
                  if self.loops_enabled else None)
        return _State(local, ekf, store, closer)

    def _resume(self, scans: int, f) -> _State:
        """The state a checkpoint's ``Fields`` ``f`` hold (after ``scans`` scans), every value checked."""
        name = f.text("odometry_source", [k for k, v in SOURCES.items() if v.checkpointable])
        state = self._build(SOURCES[name](self.cfg.odometry))
        # the spilled submaps live beside the checkpoint: found from wherever the run is resumed
        state.restore(f, scans)
        return state

    def run(self, reader, progress=None, resume=None) -> RunResult:
        """Stream ``reader``'s scans through the stages. ``resume``: ``(scans, fields)`` of a checkpoint
        (:func:`hslam.runner.checkpoint.read`) to continue from; the reader must then be opened with
        the odometry time offset that checkpoint's run used."""
        t0 = time.perf_counter()
        if resume is not None:
            state = self._resume(*resume)
            scans = itertools.islice(reader.scans(), len(state.stamps), None)
        else:
            scans = iter(reader.scans())
            first = next(scans, None)
            if first is None:
                raise HslamError(f"{reader.path}: the log has no scans")
            state = self._start(first, reader.path)
            state.odom_time_offset = reader.config.odom_time_offset
            state.T_base_laser = np.asarray(first.T_base_laser, dtype=float).copy()
            scans = itertools.chain([first], scans)
        if progress is not None and state.stamps:
            progress(len(state.stamps))
        slam_before = state.slam_s
        for scan in scans:
            self._step(state, scan)
            if self.checkpoint_every and len(state.stamps) % self.checkpoint_every == 0:
                state.slam_s = slam_before + time.perf_counter() - t0
                self.checkpoints.write(state.to_state(), len(state.stamps))
            if len(state.stamps) % PROFILE_EVERY == 0:
                state.peak_rss_mb[len(state.stamps)] = peak_rss_mb()
            if progress is not None:
                progress(1)
        state.peak_rss_mb[len(state.stamps)] = peak_rss_mb()
        state.slam_s = slam_before + time.perf_counter() - t0
        if state.local.n_observing == 0:
            raise HslamError(f"{reader.path}: none of its {len(state.stamps)} scans has a usable reading "
                             "(every range is zero, invalid or a no-return): there is nothing to map")
        return self._result(state, reader)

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
            for i, j, z in state.closer.take_retracted():  # loops found wrong later: out of the graph too
                state.edges = [e for e in state.edges if not (e[0] == i and e[1] == j and np.array_equal(e[2], z))]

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
                    "velocity_matches": local.n_velocity, "edge_searches": local.n_edge,
                    "reach_searches": local.n_reach, "ambiguous_matches": local.n_ambiguous,
                    "loops_accepted": sum(a.accepted for a in attempts),
                    "loops_rejected": sum(not a.accepted for a in attempts),
                    "submaps_spilled": store.spills, "submaps_loaded": store.loads,
                    "reader_skipped": reader.stats.as_dict()},
            calibration={"odom_time_offset": state.odom_time_offset, "odom_scale": local.odometry_scale,
                         "odom_scale_path_m": local.odometry_told},
            T_base_laser=state.T_base_laser,
            memory={"peak_rss_mb_at_scans": dict(state.peak_rss_mb),
                    "ekf_covariance_mb": state.ekf.covariance_nbytes / 2**20,
                    "submap_index_mb": store.index_nbytes / 2**20,
                    "submaps_resident_mb": store.resident_nbytes / 2**20},
            timings={"slam_s": state.slam_s, "scans_per_s": n / state.slam_s if state.slam_s > 0 else float("nan")},
        )
