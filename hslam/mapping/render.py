"""Render an occupancy grid as a PNG people want to look at (numpy + pillow, no matplotlib).

Observed cells are shaded by occupancy probability, stretched over the
clamp range ``[p(l_min), p(l_max)]`` so free is white and walls are black;
unobserved cells are a flat mid-gray. The picture is cropped to the observed
area plus a small margin, with north (+y) up.
"""

from __future__ import annotations

import io

import numpy as np

from ..io.atomic import atomic_write_bytes
from .grid import OccupancyGrid

UNKNOWN_GRAY = 150


def grayscale(grid: OccupancyGrid) -> np.ndarray:
    """uint8 image of ``grid`` in grid order ``[iy, ix]`` (not flipped)."""
    cfg = grid.cfg
    p_lo, p_hi = (1.0 / (1.0 + np.exp(-v)) for v in (cfg.l_min, cfg.l_max))
    p = grid.probability().astype(np.float64)
    shade = np.clip((p_hi - p) / (p_hi - p_lo), 0.0, 1.0) * 255.0
    return np.where(grid.observed, np.rint(shade), UNKNOWN_GRAY).astype(np.uint8)


def render_png(grid: OccupancyGrid, path, margin_m: float = 0.5, scale: int = 1) -> tuple[int, int]:
    """Write ``grid`` as a grayscale PNG at ``path`` (atomically); returns ``(width, height)`` in pixels.

    ``scale`` > 1 enlarges every cell to ``scale`` x ``scale`` pixels (nearest).
    """
    from PIL import Image

    margin = int(round(margin_m / grid.resolution))
    view = grid.crop() if grid.observed.any() else grid
    pixels = np.pad(grayscale(view)[::-1], margin, constant_values=UNKNOWN_GRAY)  # beyond the crop is unseen
    img = Image.fromarray(np.ascontiguousarray(pixels))
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    atomic_write_bytes(path, buf.getvalue())
    return img.width, img.height
