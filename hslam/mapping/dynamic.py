"""The moving-object layer of a submap (Wang 2004, sec. 3.5, Figure 3.25).

Seed 001's grid maps "contain information from both stationary objects and
moving objects": gray is neither, darker than gray is "likely to be occupied
by stationary objects", whiter than gray "likely to be occupied by moving
objects". Beside the stationary log-odds ``l`` every submap keeps ``m``
(``grid.moving``, float32), a count of events that contradict the stationary
map, updated by the ray-casting inserter in the same pass and with the same
once-per-scan rule (``hslam.mapping.inserter``). The layer only watches:
``l`` is updated exactly as without it. With ``l`` and ``m`` the values
before the scan:

* a return ends in the cell and it *moved in*: the cell is free
  (``l < free_below``) and no cell within ``noise_radius + r tan(noise_angle_deg)``
  of it (``r`` the return's range) holds occupancy evidence (``l > l0``):
  ``m += 1``. The disc is registration noise in metres: a wall's return
  that lands a cell or two off the wall, in free cells, has the wall within
  it and is not a move;
* a return ends in a confidently occupied cell (``l > occupied_above``):
  ``m -= 1`` -- it behaves like a stationary object, so old contradictions
  fade (a trolley parked for good becomes stationary);
* a beam passes through a confidently occupied cell more than
  ``noise_radius`` before its return's end (anywhere along a no-return
  beam): ``m += 1`` -- something *moved out*. Closer to the end the cell may
  be the surface itself, seen a little short through range or pose noise.

``m`` is clamped to ``[0, moving_max]``. A cell *is moving* when
``m >= mark_min`` and it is not confidently occupied (``l <= occupied_above``):
moving evidence dominates. The filtered mosaic (``map.png``) uses the
*stationary view*, in which moving cells hold at most ``l0`` (never an
obstacle); the moving mosaic keeps their evidence for Wang 2004's rendering
(``map_moving.png``). The scan matcher scores against the plain log-odds,
so the layer changes no trajectory. With the stationary view in the matcher
instead, the simulated office's ATE was worse (seed 0, 500 scans without
loops: 0.040 vs 0.034 m),
mit-csail lost its way in the fast turn at scan 1581 (all relations 0.030 ->
0.43 m; without the layer, too, three scans there go unmatched), and
fr079's all-relations error moved by more than the layer could gain: it is
that sensitive to any change of the matcher's grid (0.065 m; with
``grid.p_hit`` 0.705 instead of 0.7, 0.094 m).
Inside one scan a hit wins over free (as for ``l``), so a beam grazing a
wall cell that another beam hits does not count as a move out.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..options import opt
from .grid import GridConfig, OccupancyGrid, check_stored_float16
from .mosaic import mosaics


@dataclass(frozen=True)
class DynamicConfig:
    """The moving-object layer (section ``dynamic``)."""

    enabled: bool = opt(True, "keep a moving-object layer per submap (map_moving.png); map.png leaves moving "
                              "cells out. It only watches: the trajectory is the same without it")
    free_below: float = opt(-0.3, "a cell whose log-odds is below this is free (one beam through an unseen cell "
                                  "makes it -0.41): a return there moved in")
    occupied_above: float = opt(0.8, "a cell whose log-odds is above this is confidently occupied (one return in an "
                                     "unseen cell makes it 0.85): a beam through it moved out")
    moving_max: float = opt(10.0, "upper clamp of a cell's moving evidence (events)")
    mark_min: float = opt(1.0, "moving evidence (events) from which a cell not confidently occupied is moving")
    noise_radius: float = opt(0.05, "registration noise (m): a return moved in only if no cell within this distance "
                                    "(plus noise_angle_deg's share) holds occupancy evidence, and a beam moves no "
                                    "cell out within it before its return's end")
    noise_angle_deg: float = opt(0.5, "... and the heading noise (deg): at range r the moved-in distance grows by "
                                      "r tan(noise_angle_deg)")

    def validate(self) -> None:
        if not self.free_below < self.occupied_above:
            raise ConfigError(f"dynamic: need free_below < occupied_above, got {self.free_below}, "
                              f"{self.occupied_above}")
        if not 0 < self.mark_min <= self.moving_max:
            raise ConfigError(f"dynamic: need 0 < mark_min <= moving_max, got {self.mark_min}, {self.moving_max}")
        check_stored_float16(self, "dynamic", ("free_below", "occupied_above", "moving_max"))


def moving_mask(logodds: np.ndarray, moving: np.ndarray | None, cfg: DynamicConfig) -> np.ndarray:
    """Cells whose moving evidence dominates: ``m >= mark_min`` and ``l <= occupied_above``."""
    if moving is None:
        return np.zeros(np.shape(logodds), dtype=bool)
    return (moving >= cfg.mark_min) & (logodds <= cfg.occupied_above)


def stationary_view(logodds: np.ndarray, moving: np.ndarray | None, cfg: DynamicConfig, l0: float) -> np.ndarray:
    """The log-odds with moving cells held at ``min(l, l0)``: what the matcher scores against."""
    if moving is None:
        return logodds
    mask = moving_mask(logodds, moving, cfg)
    return np.where(mask, np.minimum(logodds, np.float32(l0)), logodds)


def filtered_layers(grid_cfg: GridConfig, cfg: DynamicConfig, n_grids: int) -> tuple[tuple, tuple]:
    """The two ``(view, config)`` pairs that :func:`hslam.mapping.mosaic.mosaics` blends for a filtered
    mosaic of ``n_grids`` submaps: the stationary views, and the moving cells' evidence (``l0 + m``,
    clamped only by the sum of every submap's ``moving_max``). :func:`filtered` joins the two mosaics."""
    l0 = np.float32(grid_cfg.l0)

    def stationary(g):
        return stationary_view(g.logodds, g.moving, cfg, l0)

    def evidence(g):
        return l0 + np.where(moving_mask(g.logodds, g.moving, cfg), g.moving, 0).astype(np.float32)

    wide = dataclasses.replace(grid_cfg, l_min=grid_cfg.l0, l_max=grid_cfg.l0 + n_grids * cfg.moving_max)
    return (stationary, grid_cfg), (evidence, wide)


def filtered(stationary: OccupancyGrid, moving: OccupancyGrid, cfg: DynamicConfig) -> OccupancyGrid:
    """The filtered mosaic from the two mosaics of :func:`filtered_layers`: ``stationary``, its ``moving``
    set to ``moving``'s array (overwritten in place). Evidence of a cell that the stationary mosaic calls
    confidently occupied (another submap saw a wall there) is dropped."""
    evidence = moving.logodds  # reused in place: the moving mosaic is spent
    np.subtract(evidence, np.float32(moving.cfg.l0), out=evidence)
    evidence[stationary.logodds > cfg.occupied_above] = 0
    stationary.moving = evidence
    return stationary


def filtered_mosaic(grids, poses, grid_cfg: GridConfig, cfg: DynamicConfig,
                    resolution: float | None = None, extents=None) -> OccupancyGrid:
    """The mosaic of the stationary views; its ``moving`` holds the summed evidence of the moving cells
    (:func:`filtered_layers`, :func:`filtered`)."""
    (sv, sc), (mv, mc) = filtered_layers(grid_cfg, cfg, len(extents) if extents is not None else len(grids))
    return filtered(*mosaics(grids, [poses, poses], [sc, mc], resolution, [sv, mv], extents), cfg)


def moving_cells(grid: OccupancyGrid, cfg: DynamicConfig) -> np.ndarray:
    """Boolean ``[iy, ix]`` mask of the cells a (mosaic) grid marks moving."""
    if grid.moving is None:
        return np.zeros(grid.shape, dtype=bool)
    return grid.observed & (grid.moving >= cfg.mark_min)
