"""Render an occupancy grid as a PNG people want to look at (numpy + pillow, no matplotlib).

Default legend: observed cells are shaded by occupancy probability, stretched
over the clamp range ``[p(l_min), p(l_max)]`` so free is white and walls are
black; unobserved cells are a flat mid-gray. Moving objects are not drawn
(pass the filtered mosaic, ``hslam.mapping.dynamic``).

``legend="seed"`` is Wang 2004's Figure 3.25: gray is neither stationary nor
moving (free or unknown), darker than gray is stationary occupancy (by
probability, black at ``p(l_max)``), whiter than gray is moving evidence
(``grid.moving``; white from ``MOVING_FULL`` events on).

The picture is cropped to the observed area plus a small margin, with north (+y) up;
``scale_bar=True`` draws a bar of a round length (1, 2 or 5 times a power of ten
metres, about a fifth of the width) with its length written above it, in the
lower left corner.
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
    with np.errstate(over="ignore"):  # a clamp of hundreds of nats: exp overflows to inf, p to 0 or 1, as it should
        p_lo, p_hi = [1.0 / (1.0 + np.exp(-v)) for v in (cfg.l_min, cfg.l_max)]

    def shade(p, observed, moving):
        s = np.clip((p_hi - p) / (p_hi - p_lo), 0.0, 1.0) * 255.0
        return np.where(observed, np.rint(s), UNKNOWN_GRAY)

    return _banded(grid, shade)


def seed_legend(grid: OccupancyGrid) -> np.ndarray:
    """uint8 image in Wang 2004's legend (gray neither, darker stationary, whiter moving), grid order."""
    cfg = grid.cfg
    p_hi = 1.0 / (1.0 + np.exp(-cfg.l_max))
    p0 = 1.0 / (1.0 + np.exp(-cfg.l0))

    span = p_hi - p0  # 0 when l_max is so near l0 that float64 cannot tell them apart: then only p_hi is dark

    def shade(p, observed, moving):
        dark = np.clip((p - p0) / span, 0.0, 1.0) if span > 0 else (p >= p_hi).astype(np.float64)
        s = UNKNOWN_GRAY * (1.0 - dark)
        if moving is not None:
            mov = np.clip(moving.astype(np.float64) / MOVING_FULL, 0.0, 1.0)
            s = np.where(mov > 0, UNKNOWN_GRAY + 40 + (215 - UNKNOWN_GRAY) * mov, s)
        return np.where(observed, np.rint(np.clip(s, 0, 255)), UNKNOWN_GRAY)

    return _banded(grid, shade)


def nice_length(target_m: float) -> float:
    """The largest 1, 2 or 5 times a power of ten not above ``target_m`` (at least 1 mm)."""
    target_m = max(float(target_m), 1e-3)
    p = 10.0 ** np.floor(np.log10(target_m))
    return float(max(m * p for m in (1.0, 2.0, 5.0) if m * p <= target_m * (1 + 1e-9)))


def _length_text(m: float) -> str:
    return f"{m:g} m" if m >= 1 else f"{m * 100:g} cm"


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def draw_scale_bar(img, m_per_px: float):
    """Draw a scale bar onto ``img`` (a PIL grayscale image) in place; returns its length in metres."""
    from PIL import ImageDraw

    w, h = img.size
    length = nice_length(0.2 * w * m_per_px)
    bar = max(int(round(length / m_per_px)), 1)
    thick = max(2, round(min(w, h) / 120))
    size = int(np.clip(min(w, h) / 25, 10, 256))  # the label grows with the picture: legible when shrunk
    font = _font(size)
    draw = ImageDraw.Draw(img)
    text = _length_text(length)
    tb = draw.textbbox((0, 0), text, font=font)
    pad = max(3, size // 3)
    x0 = pad * 2
    y1 = h - pad * 2
    box_w = max(bar, tb[2] - tb[0]) + 2 * pad
    box_h = (tb[3] - tb[1]) + thick + 3 * pad
    draw.rectangle([x0 - pad, y1 - box_h, x0 - pad + box_w, y1 + pad // 2], fill=255, outline=0)
    draw.rectangle([x0, y1 - thick, x0 + bar - 1, y1 - 1], fill=0)
    tick = max(thick // 2, 1)
    for x in (x0, x0 + bar - tick):  # end ticks, inside the bar's length
        draw.rectangle([x, y1 - 3 * thick, x + tick - 1, y1 - 1], fill=0)
    draw.text((x0 + (bar - (tb[2] - tb[0])) / 2 - tb[0], y1 - 3 * thick - pad // 2 - tb[3]), text, fill=0, font=font)
    return length


def render_png(grid: OccupancyGrid, path, margin_m: float = 0.5, scale: int = 1,
               legend: str = "occupancy", scale_bar: bool = False) -> tuple[int, int]:
    """Write ``grid`` as a grayscale PNG at ``path`` (atomically); returns ``(width, height)`` in pixels.

    ``legend`` is ``"occupancy"`` (:func:`grayscale`) or ``"seed"`` (:func:`seed_legend`);
    ``scale`` > 1 enlarges every cell to ``scale`` x ``scale`` pixels (nearest); ``scale_bar`` draws
    one (:func:`draw_scale_bar`).
    """
    shading = {"occupancy": grayscale, "seed": seed_legend}.get(legend)
    if shading is None:
        raise ValueError(f"legend must be 'occupancy' or 'seed', got {legend!r}")
    from PIL import Image

    margin = int(round(margin_m / grid.resolution))
    view = grid.crop(copy=False) if grid.observed.any() else grid  # views: a city's mosaic is not copied
    pixels = np.pad(shading(view)[::-1], margin, constant_values=UNKNOWN_GRAY)  # beyond the crop is unseen
    img = Image.fromarray(np.ascontiguousarray(pixels))
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    if scale_bar:
        draw_scale_bar(img, grid.resolution / scale)
    buf = io.BytesIO()
    img.save(buf, format="PNG")  # zlib's default level: optimize=True took 4x as long for a larger file (fr-clinic)
    atomic_write_bytes(path, buf.getvalue())
    return img.width, img.height
