"""Finished submaps, stored compactly and within a memory budget.

A finished submap is immutable. The store keeps it cropped (the pipeline
crops before adding), as float16 log-odds plus an observed mask (3 bytes a
cell instead of 8), holds up to ``budget_mb`` of them in memory (least
recently used first out) and spills the rest to ``directory``, loading them
back on demand (loop verification, mosaic, outputs). The observed mask
of every submap (one bit a cell) stays in memory so loop candidates can be screened without
loading anything. A submap's moving-object evidence (``hslam.mapping.dynamic``) is kept sparse,
the flat indices and float16 values of its nonzero cells: a few percent of the cells, so the layer
barely counts against the budget, and the loop closer, which matches the log-odds only, never
expands it (:meth:`SubmapStore.get` with ``moving=False``).

With a persistent ``directory`` (checkpointing), every submap is written
there once when added, so a checkpoint only has to name the directory.
"""

from __future__ import annotations

import collections
import functools
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import HslamError
from ..options import opt
from .grid import GridConfig, OccupancyGrid, cells_of, grid_extent



@dataclass(frozen=True, eq=False)
class SubmapMeta:
    """What the store keeps in memory for every submap, loaded or not: its frame and a
    bit-packed observed mask (one bit a cell), enough to screen loop candidates."""

    origin: np.ndarray      # (2,) corner of cell (0, 0) in the submap frame
    shape: tuple[int, int]  # (ny, nx)
    resolution: float
    packed: np.ndarray      # np.packbits(observed, axis=1)

    @functools.cached_property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` in the submap frame (cached: loop screening reads every submap's
        on every try)."""
        return grid_extent(self.origin, self.shape, self.resolution)

    def _cells(self, xy) -> np.ndarray:
        return cells_of(xy, self.origin, self.resolution)

    def _cell(self, xy) -> tuple[int, int]:
        """``_cells(xy)[0]`` in Python floats for a point of ordinary size (the same subtraction, division and
        floor; loop screening asks this of every candidate submap on every try), else through ``_cells``."""
        x, y = np.asarray(xy, float).reshape(-1, 2)[0].tolist()
        if not (abs(x) < 1e12 and abs(y) < 1e12):  # inf, nan, or beyond any grid: the array form's answer
            cx, cy = self._cells(xy)[0]
            return int(cx), int(cy)
        x0, y0 = self.origin.tolist()
        return math.floor((x - x0) / self.resolution), math.floor((y - y0) / self.resolution)

    def observed_at(self, xy) -> np.ndarray:
        """Whether the cell under each point ``(n, 2)`` (submap frame) was observed."""
        c = self._cells(xy)
        ny, nx = self.shape
        inside = (c[:, 0] >= 0) & (c[:, 0] < nx) & (c[:, 1] >= 0) & (c[:, 1] < ny)
        out = np.zeros(c.shape[0], dtype=bool)
        cx, cy = c[inside, 0], c[inside, 1]
        out[inside] = (self.packed[cy, cx >> 3] >> (7 - (cx & 7))) & 1 == 1
        return out

    def observed_within(self, xy, slack: float) -> np.ndarray:
        """Whether each point ``(n, 2)`` lies within about ``slack`` metres of an observed cell: exact
        (:meth:`observed_at`) for a slack under one block, else on blocks of ``BLOCK`` cells, never
        saying no where the exact answer would be yes (loop screening under an uncertain prediction)."""
        if slack < self.BLOCK * self.resolution:
            return self.observed_at(xy)
        dist = self._block_distance
        b = np.floor((np.asarray(xy, float).reshape(-1, 2) - self.origin) / (self.BLOCK * self.resolution))
        b = b.astype(np.int64)
        ny, nx = dist.shape
        # outside the grid: the distance to its nearest block plus that block's own distance
        bx, by = np.clip(b[:, 0], 0, nx - 1), np.clip(b[:, 1], 0, ny - 1)
        outside = np.maximum(np.abs(b[:, 0] - bx), np.abs(b[:, 1] - by))
        return (dist[by, bx] + outside - 1) * self.BLOCK * self.resolution <= slack

    BLOCK = 8  # cells per block side of the coarse distance-to-observed map

    @functools.cached_property
    def _block_distance(self) -> np.ndarray:
        """Chessboard distance (blocks) from each block to the nearest block holding an observed cell
        (computed once per submap, on its first uncertain screening)."""
        from scipy.ndimage import distance_transform_cdt

        ny, nx = self.shape
        obs = np.unpackbits(self.packed, axis=1, count=nx).astype(bool)
        k = self.BLOCK
        pad = np.zeros((-(-ny // k) * k, -(-nx // k) * k), dtype=bool)
        pad[:ny, :nx] = obs
        blocks = pad.reshape(pad.shape[0] // k, k, pad.shape[1] // k, k).any(axis=(1, 3))
        if not blocks.any():
            return np.full(blocks.shape, 1 << 20, dtype=np.int32)
        return distance_transform_cdt(~blocks, metric="chessboard").astype(np.int32)

    def observed_near(self, xy, reach: float) -> bool:
        """Whether any cell within ``reach`` (a square) of point ``xy`` was observed."""
        (cx, cy), r = self._cell(xy), int(np.ceil(reach / self.resolution))
        ny, nx = self.shape
        x0, x1, y0, y1 = max(cx - r, 0), min(cx + r + 1, nx), max(cy - r, 0), min(cy + r + 1, ny)
        if x0 >= x1 or y0 >= y1:
            return False
        # unpack only the bytes holding columns x0 .. x1 - 1 (bit x0 & 7 of the first is column x0)
        rows = np.unpackbits(self.packed[y0:y1, x0 >> 3:((x1 - 1) >> 3) + 1], axis=1)
        return bool(rows[:, x0 & 7:(x0 & 7) + (x1 - x0)].any())


class SubmapStore:
    """A sequence of finished submap grids (index = submap number) within a memory budget."""

    def __init__(self, grid_cfg: GridConfig, budget_mb: float = 512.0, directory: str | Path | None = None,
                 spill_dir: str | Path | None = None):
        """``directory``: persistent (a checkpoint's), every submap written there once; else the
        spilled submaps go to a folder of this store's own, ``hslam-<pid>-<random>`` in ``spill_dir``
        (default: the system's temporary folder), removed by :meth:`close` (or when the store goes):
        two runs sharing a ``spill_dir`` never see each other's files."""
        self.grid_cfg = grid_cfg
        self.budget = int(budget_mb * 2**20)
        self.persistent = directory is not None
        self._tmp = None
        if not self.persistent:
            if spill_dir is not None:
                Path(spill_dir).mkdir(parents=True, exist_ok=True)
            self._tmp = tempfile.TemporaryDirectory(prefix=f"hslam-{os.getpid()}-", dir=spill_dir)
        self.directory = Path(directory if self.persistent else self._tmp.name)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.meta: list[SubmapMeta] = []
        self._mem: collections.OrderedDict[int, dict[str, np.ndarray]] = collections.OrderedDict()
        self._bytes = 0
        self._on_disk: set[int] = set()
        self.spills = 0
        self.loads = 0

    def close(self) -> None:
        """Remove the spill folder of a non-persistent store (its submaps in memory stay readable)."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._on_disk.clear()
            self._tmp = None

    @property
    def index_nbytes(self) -> int:
        """Memory of what is kept for every submap (the packed observed masks)."""
        return sum(m.packed.nbytes for m in self.meta)

    @property
    def resident_nbytes(self) -> int:
        """Memory of the submaps held in memory now (bounded by the budget)."""
        return self._bytes

    # --- the sequence protocol the outputs use -------------------------------
    def __len__(self) -> int:
        return len(self.meta)

    def __getitem__(self, k: int) -> OccupancyGrid:
        return self.get(k)

    def get(self, k: int, moving: bool = True) -> OccupancyGrid:
        """Submap ``k``'s grid (float32 log-odds, ``last_scan`` 1 where observed), with its moving-object
        layer unless ``moving`` is false (the loop closer's matching needs the log-odds only)."""
        if k < 0:
            k += len(self.meta)
        if not 0 <= k < len(self.meta):
            raise IndexError(k)
        arrays = self._arrays(k)
        m = self.meta[k]
        g = OccupancyGrid.from_arrays(self.grid_cfg, m.origin, arrays["logodds"].astype(np.float32),
                                      arrays["observed"].astype(np.int32))
        if moving and "moving_idx" in arrays:
            dense = np.zeros(m.shape[0] * m.shape[1], np.float32)
            dense[arrays["moving_idx"]] = arrays["moving_val"]
            g.moving = dense.reshape(m.shape)
        return g

    def __iter__(self):
        return (self[k] for k in range(len(self)))

    # --- adding, spilling, loading ----------------------------------------------
    def append(self, grid: OccupancyGrid) -> int:
        """Store a finished (cropped) grid; returns its index."""
        k = len(self.meta)
        arrays = {"logodds": grid.logodds.astype(np.float16), "observed": grid.observed}
        if grid.moving is not None:  # moving-object evidence (hslam.mapping.dynamic): small counts, few cells
            arrays.update(_sparse(grid.moving))
        self.meta.append(SubmapMeta(grid.origin.copy(), grid.shape, grid.resolution,
                                    np.packbits(arrays["observed"], axis=1)))
        if self.persistent:
            self._write(k, arrays)
        self._keep(k, arrays)
        return k

    def _path(self, k: int) -> Path:
        return self.directory / f"{k:05d}.npz"

    def _write(self, k: int, arrays: dict[str, np.ndarray]) -> None:
        if self.persistent:  # a checkpoint's: atomic and synced, a resumed run reads it
            from ..io.atomic import atomic_open

            with atomic_open(self._path(k), "wb") as f:
                np.savez(f, **arrays)
        else:  # a spill into the run's own temporary folder, gone with the process: no fsync
            with open(self._path(k), "wb") as f:
                np.savez(f, **arrays)
        self._on_disk.add(k)

    def _keep(self, k: int, arrays: dict[str, np.ndarray]) -> None:
        self._mem[k] = arrays
        self._bytes += sum(a.nbytes for a in arrays.values())
        while self._bytes > self.budget and len(self._mem) > 1:
            old, old_arrays = self._mem.popitem(last=False)
            if old not in self._on_disk:
                self._write(old, old_arrays)
            self._bytes -= sum(a.nbytes for a in old_arrays.values())
            self.spills += 1

    def _arrays(self, k: int) -> dict[str, np.ndarray]:
        hit = self._mem.get(k)
        if hit is not None:
            self._mem.move_to_end(k)
            return hit
        arrays = self._read(k)
        self.loads += 1
        self._keep(k, arrays)
        return arrays

    def _read(self, k: int) -> dict[str, np.ndarray]:
        """Submap ``k``'s arrays from its file, checked against its meta (a file in a checkpoint
        folder may have been damaged or replaced meanwhile): one ``HslamError`` naming it."""
        path, m = self._path(k), self.meta[k]
        try:
            z = np.load(path, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise ValueError("not an npz archive")
            with z:
                arrays = {name: z[name] for name in z.files}
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
            raise HslamError(f"{path}: unreadable submap ({str(e)[:120]})") from None
        dense = arrays.pop("moving", None)  # a checkpoint's layer written before the store kept it sparse
        if dense is not None and dense.dtype == np.float16 and dense.shape == m.shape:
            arrays.update(_sparse(dense))
        want = {"logodds": (np.float16, m.shape), "observed": (np.bool_, m.shape)}
        idx = arrays.get("moving_idx")
        if idx is not None:
            want.update(moving_idx=(np.int64, idx.shape), moving_val=(np.float16, idx.shape))
        fits = (dense is None or "moving_idx" in arrays) and set(arrays) == set(want) and all(
            arrays[name].dtype == dtype and arrays[name].shape == shape for name, (dtype, shape) in want.items())
        if fits and idx is not None and idx.size:
            fits = 0 <= idx.min() and idx.max() < m.shape[0] * m.shape[1]
        if not fits:
            raise HslamError(f"{path}: not submap {k} as this run stored it (arrays, dtypes or shape {m.shape})")
        return arrays

    # --- checkpoints (hslam.runner.checkpoint) -------------------------------------------------------
    def to_state(self) -> dict:
        """What the store keeps per submap (their grids are on disk already: only a store with a
        persistent directory can be checkpointed)."""
        if not self.persistent:
            raise TypeError("only a store with a persistent directory can be checkpointed")
        m = self.meta
        return {"origin": np.array([x.origin for x in m], dtype=np.float64).reshape(-1, 2),
                "shape": np.array([x.shape for x in m], dtype=np.int64).reshape(-1, 2),
                "resolution": np.array([x.resolution for x in m], dtype=np.float64),
                "packed": np.concatenate([x.packed.ravel() for x in m]) if m else np.zeros(0, np.uint8),
                "spills": self.spills, "loads": self.loads}

    def restore(self, f) -> None:
        """Take back :meth:`to_state`'s tree; the submaps it names must be in ``directory``."""
        origin = f.array("origin", np.float64, (None, 2))
        shape = f.array("shape", np.int64, (len(origin), 2))
        resolution = f.array("resolution", np.float64, (len(origin),))
        f.check((shape > 0).all() and (resolution > 0).all(), "shape", "not a positive grid size")
        rows = shape[:, 0] * ((shape[:, 1] + 7) // 8)
        packed = f.array("packed", np.uint8, (int(rows.sum()),))
        missing = [k for k in range(len(origin)) if not self._path(k).is_file()]
        f.check(not missing, "origin", f"submap {missing[0] if missing else 0} is not in {self.directory}")
        chunks = np.split(packed, np.cumsum(rows)[:-1]) if len(origin) else []
        self.meta = [SubmapMeta(origin[k], (int(shape[k, 0]), int(shape[k, 1])), float(resolution[k]),
                                chunks[k].reshape(int(shape[k, 0]), -1)) for k in range(len(origin))]
        self._mem.clear()
        self._bytes = 0
        self._on_disk = set(range(len(self.meta)))
        self.spills, self.loads = f.integer("spills"), f.integer("loads")


def _sparse(moving: np.ndarray) -> dict[str, np.ndarray]:
    """A moving-object layer as the flat indices (int64) and float16 values of its nonzero cells."""
    flat = moving.reshape(-1)
    idx = np.flatnonzero(flat)
    return {"moving_idx": idx.astype(np.int64), "moving_val": flat[idx].astype(np.float16)}


@dataclass(frozen=True)
class StoreConfig:
    budget_mb: float = opt(512.0, "finished submaps kept in memory up to this size (MB); the rest are spilled to disk")
    spill_dir: str | None = opt(None, "where spilled submaps go, in a folder of each run's own removed at its end; null = "
                                      "the system's temporary folder (the checkpoint folder when checkpointing)")
