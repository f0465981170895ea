"""Polygon worlds: walls as line segments, built from a scenario's ``world`` section.

A world is an ``(n, 4)`` array of segments ``[x0, y0, x1, y1]`` in metres. The
section describes it with a few primitives that keep scenario files short:
open wall polylines, arrays of closed rectangles (rooms, city blocks, pillars)
and arrays of door gaps cut into whatever walls pass through them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..options import opt


@dataclass(frozen=True)
class RectArray:
    """``count[0] x count[1]`` copies of a rectangle outline, ``step`` apart."""

    rect: list[float] = opt([0.0, 0.0, 1.0, 1.0], "first rectangle [x0, y0, x1, y1], metres")
    step: list[float] = opt([0.0, 0.0], "offset between copies [dx, dy], metres")
    count: list[int] = opt([1, 1], "copies along x and along y")

    def validate(self) -> None:
        x0, y0, x1, y1 = _floats(self.rect, 4, "rect")
        if not (x1 > x0 and y1 > y0):
            raise ConfigError(f"world.rects: rect {self.rect} needs x1 > x0 and y1 > y0")
        _floats(self.step, 2, "step")
        if len(self.count) != 2 or min(self.count) < 1:
            raise ConfigError(f"world.rects: count {self.count} must be two integers >= 1")


@dataclass(frozen=True)
class DoorArray:
    """``count`` door gaps ``step`` apart, cut into every wall through ``at`` (+ k step)."""

    at: list[float] = opt([0.0, 0.0], "centre of the first door [x, y] (on a wall), metres")
    step: list[float] = opt([0.0, 0.0], "offset between doors [dx, dy], metres")
    count: int = opt(1, "number of doors")
    width: float = opt(1.0, "gap width, metres")

    def validate(self) -> None:
        _floats(self.at, 2, "at")
        _floats(self.step, 2, "step")
        if self.count < 1 or self.width <= 0.0:
            raise ConfigError(f"world.doors: count {self.count} must be >= 1 and width {self.width} > 0")


@dataclass(frozen=True)
class WorldConfig:
    """The static walls of a scenario."""

    cell: float = opt(1.0, "cell size of the ray caster's segment grid, metres")
    walls: list[list[float]] = opt([], "open polylines [x0, y0, x1, y1, x2, y2, ...], metres")
    rects: list[RectArray] = opt([], "arrays of closed rectangle outlines")
    doors: list[DoorArray] = opt([], "arrays of door gaps cut into the walls")

    def validate(self) -> None:
        if self.cell <= 0.0:
            raise ConfigError(f"world.cell: {self.cell} must be positive")
        for w in self.walls:
            if len(w) < 4 or len(w) % 2:
                raise ConfigError(f"world.walls: a polyline needs an even number >= 4 of coordinates, got {w}")


def _floats(values, n: int, name: str):
    if len(values) != n:
        raise ConfigError(f"world: {name} needs {n} numbers, got {values!r}")
    return [float(v) for v in values]


def rect_segments(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The four sides of an axis-aligned rectangle, counter-clockwise."""
    c = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]], dtype=float)
    return np.hstack([c[:-1], c[1:]])


def polyline_segments(coords) -> np.ndarray:
    p = np.asarray(coords, dtype=float).reshape(-1, 2)
    return np.hstack([p[:-1], p[1:]])


def cut_door(segments: np.ndarray, centre, width: float, tol: float = 1e-6) -> np.ndarray:
    """Remove ``width`` centred at ``centre`` from every segment that passes through it."""
    a, b = segments[:, :2], segments[:, 2:]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    u = ((centre[0] - a[:, 0]) * d[:, 0] + (centre[1] - a[:, 1]) * d[:, 1]) / length
    off = np.abs((centre[0] - a[:, 0]) * d[:, 1] - (centre[1] - a[:, 1]) * d[:, 0]) / length
    hit = (off < tol) & (u > -tol) & (u < length + tol)
    pieces = [segments[~hit]]
    for s, ui, li in zip(segments[hit], u[hit], length[hit]):
        e = (s[2:] - s[:2]) / li
        for lo, hi in ((0.0, ui - width / 2), (ui + width / 2, li)):
            if hi - lo > tol:
                pieces.append(np.concatenate([s[:2] + lo * e, s[:2] + hi * e])[None])
    return np.vstack(pieces)


def build_segments(cfg: WorldConfig) -> np.ndarray:
    """All wall segments ``(n, 4)`` of the world the section describes."""
    parts = [np.zeros((0, 4))]
    parts += [polyline_segments(w) for w in cfg.walls]
    for r in cfg.rects:
        for i in range(r.count[0]):
            for j in range(r.count[1]):
                dx, dy = i * r.step[0], j * r.step[1]
                parts.append(rect_segments(r.rect[0] + dx, r.rect[1] + dy, r.rect[2] + dx, r.rect[3] + dy))
    segments = np.vstack(parts)
    for door in cfg.doors:
        for k in range(door.count):
            centre = (door.at[0] + k * door.step[0], door.at[1] + k * door.step[1])
            segments = cut_door(segments, centre, door.width)
    return segments


def box_segments(x: float, y: float, theta: float, length: float, width: float) -> np.ndarray:
    """The four sides of a ``length x width`` box centred at ``(x, y)``, long side along ``theta``."""
    c, s = np.cos(theta), np.sin(theta)
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]], dtype=float) * [length / 2, width / 2]
    pts = np.column_stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]])
    return np.hstack([pts[:-1], pts[1:]])
