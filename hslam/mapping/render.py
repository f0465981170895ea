"""Render an occupancy grid as a PNG people want to look at (numpy + pillow, no matplotlib).

Default legend: observed cells are shaded by occupancy probability, stretched
over the clamp range ``[p(l_min), p(l_max)]`` so free is white and walls are
black; unobserved cells are a flat mid-gray. Moving objects are not drawn
(pass the filtered mosaic, ``hslam.mapping.dynamic``).

``legend="seed"`` is seed 001's Figure 3.25: gray is neither stationary nor
moving (free or unknown), darker than gray is stationary occupancy (by
probability, black at ``p(l_max)``), whiter than gray is moving evidence
(``grid.moving``; white from ``MOVING_FULL`` events on).

The picture is cropped to the observed area plus a small margin, with north (+y) up.
"""

from __future__ import annotations

import io

import numpy as np

from ..io.atomic import atomic_write_bytes
from .grid import OccupancyGrid

UNKNOWN_GRAY = 150
MOVING_FULL = 4.0  # moving evidence (events) drawn pure white in the seed legend


BAND_ROWS = 512  # grids are shaded a band of rows at a time: float temporaries stay small at city scale


def _banded(grid: OccupancyGrid, shade) -> np.ndarray:
    """uint8 image in grid order, ``shade(p, observed, moving)`` applied to bands of rows."""
    out = np.empty(grid.shape, dtype=np.uint8)
    for r in range(0, grid.shape[0], BAND_ROWS):
        band = slice(r, r + BAND_ROWS)
        p = 1.0 - 1.0 / (1.0 + np.exp(grid.logodds[band].astype(np.float64)))
        moving = None if grid.moving is None else grid.moving[band]
        out[band] = shade(p, grid.last_scan[band] > 0, moving)
    return out


def grayscale(grid: OccupancyGrid) -> np.ndarray:
    """uint8 image of ``grid`` in grid order ``[iy, ix]`` (not flipped)."""
    cfg = grid.cfg
    p_lo, p_hi = (1.0 / (1.0 + np.exp(-v)) for v in (cfg.l_min, cfg.l_max))

    def shade(p, observed, moving):
        s = np.clip((p_hi - p) / (p_hi - p_lo), 0.0, 1.0) * 255.0
        return np.where(observed, np.rint(s), UNKNOWN_GRAY)

    return _banded(grid, shade)


def seed_legend(grid: OccupancyGrid) -> np.ndarray:
    """uint8 image in the seed's legend (gray neither, darker stationary, whiter moving), grid order."""
    cfg = grid.cfg
    p_hi = 1.0 / (1.0 + np.exp(-cfg.l_max))
    p0 = 1.0 / (1.0 + np.exp(-cfg.l0))

    def shade(p, observed, moving):
        s = UNKNOWN_GRAY * (1.0 - np.clip((p - p0) / (p_hi - p0), 0.0, 1.0))
        if moving is not None:
            mov = np.clip(moving.astype(np.float64) / MOVING_FULL, 0.0, 1.0)
            s = np.where(mov > 0, UNKNOWN_GRAY + 40 + (215 - UNKNOWN_GRAY) * mov, s)
        return np.where(observed, np.rint(np.clip(s, 0, 255)), UNKNOWN_GRAY)

    return _banded(grid, shade)


def render_png(grid: OccupancyGrid, path, margin_m: float = 0.5, scale: int = 1,
               legend: str = "occupancy") -> tuple[int, int]:
    """Write ``grid`` as a grayscale PNG at ``path`` (atomically); returns ``(width, height)`` in pixels.

    ``legend`` is ``"occupancy"`` (:func:`grayscale`) or ``"seed"`` (:func:`seed_legend`);
    ``scale`` > 1 enlarges every cell to ``scale`` x ``scale`` pixels (nearest).
    """
    shading = {"occupancy": grayscale, "seed": seed_legend}.get(legend)
    if shading is None:
        raise ValueError(f"legend must be 'occupancy' or 'seed', got {legend!r}")
    from PIL import Image

    margin = int(round(margin_m / grid.resolution))
    view = grid.crop() if grid.observed.any() else grid
    pixels = np.pad(shading(view)[::-1], margin, constant_values=UNKNOWN_GRAY)  # beyond the crop is unseen
    img = Image.fromarray(np.ascontiguousarray(pixels))
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    atomic_write_bytes(path, buf.getvalue())
    return img.width, img.height
