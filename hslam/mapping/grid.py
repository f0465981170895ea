"""Log-odds occupancy grid (Wang 2004, eqs. 3.12-3.13; Elfes 1989; Thrun et al. 2005, ch. 9).

Each cell holds ``l = log(p / (1 - p))``. A scan updates the cells it sees by

    l_t = l_{t-1} + log(p(m|z) / (1 - p(m|z))) - l0,    l0 = log(p0 / (1 - p0))

with the inverse sensor model ``p(m|z) = p_hit`` at the end cell of a return
and ``p_miss`` along the beam before it (``hslam.mapping.inserter``), and the
result clamped to ``[l_min, l_max]`` so the map can still change. A new grid
holds ``l0`` everywhere. (Seed 001 prints ``+ l0`` in eq. 3.12; the prior is
subtracted, as in Thrun et al., Probabilistic Robotics, table 9.1, so that it
is not counted once per scan. With the default ``p0 = 0.5``, ``l0 = 0``.)

Array convention: ``logodds[iy, ix]``; cell ``(ix, iy)`` covers world
``[x0 + ix*res, x0 + (ix+1)*res) x [y0 + iy*res, y0 + (iy+1)*res)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..options import opt
from ..se2 import transform_points


BYTES_PER_CELL = 8  # float32 log-odds + int32 last scan (a moving-object layer adds 4)


def machine_memory() -> int:
    """Physical memory of this machine (bytes)."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 60  # unknown: no refusal


def human_bytes(n: float) -> str:
    if not math.isfinite(n):
        return "more bytes than a float holds"
    unit = 0
    while n >= 1024 and unit < 6:
        n, unit = n / 1024, unit + 1
    return f"{n:.0f} B" if unit == 0 else f"{n:.3g} {'KMGTPE'[unit - 1]}iB"


def check_grid_memory(width: float, height: float, resolution: float, what: str, hint: str,
                      bytes_per_cell: int = BYTES_PER_CELL) -> None:
    """Refuse, before allocating, a ``width`` x ``height`` m grid at ``resolution`` that needs more
    memory than the machine has: ``ConfigError`` with the number (``what`` names the grid)."""
    nx, ny = width / resolution, height / resolution
    need = math.ceil(nx) * math.ceil(ny) * bytes_per_cell if max(nx, ny) < 1e15 else math.inf
    have = machine_memory()
    if need > have:
        raise ConfigError(f"{what}: a {width:g} x {height:g} m grid at {resolution:g} m needs {human_bytes(need)}; "
                          f"this machine has {human_bytes(have)} ({hint})")


def logodds(p):
    """``log(p / (1 - p))``."""
    return np.log(p / (1.0 - p))


def grid_extent(origin, shape: tuple[int, int], resolution: float) -> tuple[float, float, float, float]:
    """``(x_min, y_min, x_max, y_max)`` covered by ``shape = (ny, nx)`` cells of ``resolution`` from the
    corner ``origin`` of cell (0, 0), in the grid's own frame."""
    ny, nx = shape
    x0, y0 = origin
    return x0, y0, x0 + nx * resolution, y0 + ny * resolution


def world_corners(extent, T_world_grid) -> np.ndarray:
    """The four corners ``(4, 2)`` of ``extent`` (:func:`grid_extent`) moved into the world by
    ``T_world_grid``, counter-clockwise from ``(x_min, y_min)``: a submap's footprint."""
    x0, y0, x1, y1 = extent
    return transform_points(T_world_grid, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))


def cells_of(xy, origin, resolution: float) -> np.ndarray:
    """``(n, 2)`` points -> ``(n, 2)`` int64 cells ``(ix, iy)`` of the lattice with cell (0, 0) at
    ``origin`` (may lie outside any grid)."""
    return np.floor((np.asarray(xy, dtype=float).reshape(-1, 2) - origin) / resolution).astype(np.int64)


STORED_FLOAT_MAX = float(np.finfo(np.float16).max)  # the submap store keeps log-odds and moving evidence in float16


def check_stored_float16(cfg, section: str, keys) -> None:
    """Refuse a value of ``cfg`` under ``keys`` that the submap store's float16 layers cannot hold."""
    for key in keys:
        if not abs(getattr(cfg, key)) <= STORED_FLOAT_MAX:
            raise ConfigError(f"{section}.{key}: {getattr(cfg, key)} does not fit the stored submaps' float16 "
                              f"layers (|value| <= {STORED_FLOAT_MAX:g})")


@dataclass(frozen=True)
class GridConfig:
    """Occupancy grid cells and inverse sensor model (section ``grid``)."""

    resolution: float = opt(0.05, "cell size (m)")
    p_hit: float = opt(0.7, "p(occupied | a return ends in the cell)")
    p_miss: float = opt(0.4, "p(occupied | a beam passes through the cell)")
    p0: float = opt(0.5, "prior occupancy probability of an unseen cell")
    l_min: float = opt(-2.0, "lower clamp of a cell's log-odds")
    l_max: float = opt(3.5, "upper clamp of a cell's log-odds")
    hit_margin: float = opt(0.1, "a return frees no cell within this distance before its end (m): the near half of the obstacle's thickness in the inverse sensor model, so range noise does not erode surfaces from the viewer's side")
    grow_chunk: float = opt(10.0, "a growing grid (mapping with known poses) extends by at least this much (m)")

    def validate(self) -> None:
        if self.resolution <= 0:
            raise ConfigError(f"grid.resolution must be > 0, got {self.resolution}")
        if not 0.0 < self.p_miss < self.p0 < self.p_hit < 1.0:
            raise ConfigError(f"grid: need 0 < p_miss < p0 < p_hit < 1, got {self.p_miss}, {self.p0}, {self.p_hit}")
        if not self.l_min < self.l0 < self.l_max:
            raise ConfigError(f"grid: need l_min < l0 < l_max, got {self.l_min}, {self.l0:.3f}, {self.l_max}")
        check_stored_float16(self, "grid", ("l_min", "l_max"))
        if not 0 <= self.hit_margin <= 1000:
            raise ConfigError(f"grid.hit_margin must be in [0, 1000] m, got {self.hit_margin}")
        if self.grow_chunk <= 0:
            raise ConfigError(f"grid.grow_chunk must be > 0, got {self.grow_chunk}")

    @property
    def l0(self) -> float:
        return float(logodds(self.p0))

    @property
    def l_hit(self) -> float:
        return float(logodds(self.p_hit))

    @property
    def l_miss(self) -> float:
        return float(logodds(self.p_miss))


class OccupancyGrid:
    """A log-odds grid with a world origin; fixed extent (clips) or growing.

    ``last_scan[iy, ix]`` is the serial number (from 1) of the last scan that
    updated the cell, 0 if none: it gives the ``observed`` mask and lets the
    inserter update each cell at most once per scan.
    """

    def __init__(self, cfg: GridConfig, origin, shape: tuple[int, int], growable: bool = False):
        self.cfg = cfg
        self.resolution = float(cfg.resolution)
        self.origin = np.asarray(origin, dtype=float).reshape(2).copy()
        ny, nx = (int(shape[0]), int(shape[1]))
        if ny <= 0 or nx <= 0:
            raise ValueError(f"grid shape must be positive, got {shape}")
        check_grid_memory(nx * self.resolution, ny * self.resolution, self.resolution, "grid",
                          "raise grid.resolution")
        self.logodds = np.full((ny, nx), cfg.l0, dtype=np.float32)
        self.last_scan = np.zeros((ny, nx), dtype=np.int32)
        self.moving: np.ndarray | None = None  # moving-object evidence (hslam.mapping.dynamic), when kept
        self.growable = bool(growable)
        self.scans_inserted = 0

    @classmethod
    def from_arrays(cls, cfg: GridConfig, origin, logodds: np.ndarray, last_scan: np.ndarray) -> "OccupancyGrid":
        """A fixed-extent grid that takes ownership of ``logodds`` (float32) and ``last_scan`` (int32), both
        ``(ny, nx)``: no grid of ``l0`` is filled only to be overwritten (the store loads, crops)."""
        if logodds.dtype != np.float32 or last_scan.dtype != np.int32 or logodds.ndim != 2 \
                or logodds.shape != last_scan.shape or 0 in logodds.shape:
            raise ValueError(f"need float32 log-odds and int32 last_scan of one positive 2-D shape, got "
                             f"{logodds.dtype} {logodds.shape} and {last_scan.dtype} {last_scan.shape}")
        g = cls.__new__(cls)
        g.cfg = cfg
        g.resolution = float(cfg.resolution)
        g.origin = np.asarray(origin, dtype=float).reshape(2).copy()
        g.logodds, g.last_scan = logodds, last_scan
        g.moving = None
        g.growable = False
        g.scans_inserted = 0
        return g

    @classmethod
    def around(cls, cfg: GridConfig, center, size: float, growable: bool = False) -> "OccupancyGrid":
        """A square grid of side ``size`` (m) centred on ``center`` (x, y), origin on the cell lattice."""
        n = max(1, int(math.ceil(size / cfg.resolution)))
        c = np.floor(np.asarray(center, dtype=float)[:2] / cfg.resolution) * cfg.resolution
        return cls(cfg, c - (n // 2) * cfg.resolution, (n, n), growable)

    @property
    def shape(self) -> tuple[int, int]:
        return self.logodds.shape

    @property
    def observed(self) -> np.ndarray:
        """Cells updated by at least one scan."""
        return self.last_scan > 0

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """World ``(x_min, y_min, x_max, y_max)`` covered by the grid."""
        return grid_extent(self.origin, self.shape, self.resolution)

    def world_to_cell(self, xy) -> np.ndarray:
        """``(n, 2)`` world points -> ``(n, 2)`` int64 cells ``(ix, iy)`` (may lie outside)."""
        return cells_of(xy, self.origin, self.resolution)

    def cell_to_world(self, cells) -> np.ndarray:
        """``(n, 2)`` cells ``(ix, iy)`` -> world coordinates of their centres."""
        cells = np.asarray(cells, dtype=float).reshape(-1, 2)
        return self.origin + (cells + 0.5) * self.resolution

    def contains(self, cells) -> np.ndarray:
        """Which ``(ix, iy)`` cells lie inside the grid."""
        cells = np.asarray(cells).reshape(-1, 2)
        ny, nx = self.shape
        return (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)

    def probability(self) -> np.ndarray:
        """Occupancy probability ``1 - 1 / (1 + exp(l))`` per cell (float32)."""
        return (1.0 - 1.0 / (1.0 + np.exp(self.logodds.astype(np.float64)))).astype(np.float32)

    def grow_to(self, xy_min, xy_max) -> bool:
        """Extend the grid (data kept, origin moved by whole cells) so it covers the box; True if it grew.

        Each side that must grow grows by at least ``cfg.grow_chunk`` so that
        a robot driving out of the grid does not copy it on every scan.
        """
        lo = self.world_to_cell(xy_min)[0]
        hi = self.world_to_cell(xy_max)[0]
        ny, nx = self.shape
        chunk = max(1, int(math.ceil(self.cfg.grow_chunk / self.resolution)))
        pad = [max(0, -lo[1]), max(0, hi[1] - ny + 1), max(0, -lo[0]), max(0, hi[0] - nx + 1)]
        if not any(pad):
            return False
        pad = [p + chunk if p else 0 for p in pad]
        check_grid_memory((nx + pad[2] + pad[3]) * self.resolution, (ny + pad[0] + pad[1]) * self.resolution,
                          self.resolution, "grid", "raise grid.resolution (hslam map --resolution)")
        widths = ((pad[0], pad[1]), (pad[2], pad[3]))
        self.logodds = np.pad(self.logodds, widths, constant_values=np.float32(self.cfg.l0))
        self.last_scan = np.pad(self.last_scan, widths, constant_values=0)
        self.moving = None if self.moving is None else np.pad(self.moving, widths, constant_values=0)
        self.origin = self.origin - np.array([pad[2], pad[0]]) * self.resolution
        return True

    def crop(self, margin: int = 0, copy: bool = True) -> "OccupancyGrid":
        """A new fixed-extent grid holding the bounding box of the observed cells plus ``margin`` cells;
        a grid that observed nothing (a stretch of scans without returns) keeps its centre cell. With
        ``copy=False`` its arrays are views into this grid's (to read only: a mosaic's picture)."""
        observed = self.observed
        iy, ix = np.flatnonzero(observed.any(axis=1)), np.flatnonzero(observed.any(axis=0))  # the box's rows, columns
        if iy.size == 0:
            iy, ix = np.array([self.shape[0] // 2]), np.array([self.shape[1] // 2])
        ny, nx = self.shape
        y0, y1 = max(0, iy.min() - margin), min(ny, iy.max() + 1 + margin)
        x0, x1 = max(0, ix.min() - margin), min(nx, ix.max() + 1 + margin)
        take = np.copy if copy else (lambda a: a)
        out = OccupancyGrid.from_arrays(self.cfg, self.origin + np.array([x0, y0]) * self.resolution,
                                        take(self.logodds[y0:y1, x0:x1]), take(self.last_scan[y0:y1, x0:x1]))
        out.moving = None if self.moving is None else take(self.moving[y0:y1, x0:x1])
        out.scans_inserted = self.scans_inserted
        return out

    # --- checkpoints (hslam.runner.checkpoint) ---------------------------------------------------
    def to_state(self) -> dict:
        return {"origin": self.origin, "logodds": self.logodds, "last_scan": self.last_scan, "moving": self.moving,
                "growable": self.growable, "scans_inserted": self.scans_inserted}

    @classmethod
    def from_state(cls, cfg: GridConfig, f) -> "OccupancyGrid":
        """The grid a :meth:`to_state` tree describes (``f``: a ``hslam.runner.checkpoint.Fields``)."""
        logodds = f.array("logodds", np.float32, (None, None))
        f.check(logodds.size > 0, "logodds", "an empty grid")
        grid = cls(cfg, f.array("origin", np.float64, (2,)), logodds.shape, f.flag("growable"))
        grid.logodds = logodds
        grid.last_scan = f.array("last_scan", np.int32, logodds.shape)
        grid.moving = f.optional_array("moving", np.float32, logodds.shape)
        grid.scans_inserted = f.integer("scans_inserted")
        return grid

