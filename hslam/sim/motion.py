"""Motion along waypoint routes, wheel odometry with growing error, moving objects.

A route is a polyline driven at constant speed. Its corners are rounded with
arcs of the configured radius where the neighbouring legs leave room, and
turned on the spot (at the turn-rate limit) where they do not (U-turns), so
the robot stays on the legs and never cuts through walls. Every piece is a
constant-velocity unicycle motion ``(v, w)``, integrated exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import ConfigError
from ..options import opt
from ..se2 import between, compose
from .world import box_segments


@dataclass(frozen=True)
class MotionConfig:
    """The robot's route and how it drives it."""

    waypoints: list[list[float]] = opt([], "route [[x, y], ...], metres; the robot starts on the first leg")
    loop: bool = opt(True, "closed route driven round and round (until the scan count); false = once to its end")
    speed: float = opt(0.5, "speed on straight legs, m/s")
    turn_rate_deg: float = opt(45.0, "largest turn rate, deg/s (arcs slow down to keep to it)")
    corner_radius: float = opt(0.5, "corner arc radius, metres; corners whose legs are too short for it get a "
                                     "smaller arc, U-turns are made on the spot")

    def validate(self) -> None:
        if len(self.waypoints) < 2 or any(len(w) != 2 for w in self.waypoints):
            raise ConfigError("motion.waypoints: needs at least two [x, y] points")
        if self.speed <= 0 or self.turn_rate_deg <= 0 or self.corner_radius < 0:
            raise ConfigError("motion: speed and turn_rate_deg must be positive, corner_radius >= 0")


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel odometry error: random walk that grows with motion, plus systematic bias."""

    start: list[float] = opt([0.0, 0.0, 0.0], "odometry pose [x, y, theta] at the first scan (m, m, rad)")
    trans_noise: float = opt(0.02, "translation noise, m per sqrt(m) travelled (variance grows with distance)")
    rot_noise: float = opt(0.03, "heading noise, rad per sqrt(rad) turned")
    rot_per_trans_noise: float = opt(0.005, "heading noise, rad per sqrt(m) travelled")
    scale_bias: float = opt(0.005, "systematic distance scale error (0.005: reports 0.5 % too far)")
    turn_bias: float = opt(0.01, "systematic turn scale error (0.01: reports turns 1 % too large)")
    drift_deg_per_m: float = opt(0.05, "systematic heading drift per metre travelled (unequal wheels), deg/m")

    def validate(self) -> None:
        if len(self.start) != 3:
            raise ConfigError("odometry.start: expected [x, y, theta]")
        if min(self.trans_noise, self.rot_noise, self.rot_per_trans_noise) < 0:
            raise ConfigError("odometry: noise levels must be >= 0")


@dataclass(frozen=True)
class MovingObjectConfig:
    """A person (circle) or car (box) moving along its own route at constant speed."""

    id: int = opt(0, "object id written to the ground truth")
    shape: Literal["circle", "box"] = opt("circle", "circle (radius) or box (length x width, long side ahead)")
    radius: float = opt(0.25, "circle radius, metres")
    size: list[float] = opt([4.5, 1.8], "box [length, width], metres")
    speed: float = opt(1.2, "m/s")
    waypoints: list[list[float]] = opt([], "route [[x, y], ...], metres")
    loop: bool = opt(False, "closed route; false = walk it back and forth")
    start_delay: float = opt(0.0, "seconds spent at the first waypoint before moving")

    def validate(self) -> None:
        if len(self.waypoints) < 2 or self.speed <= 0 or self.radius <= 0 or len(self.size) != 2:
            raise ConfigError(f"moving object {self.id}: needs >= 2 waypoints, speed > 0, radius > 0, size [l, w]")


def _unicycle(x, y, h, v, w, tau):
    """Exact pose after ``tau`` seconds at constant ``(v, w)`` from ``(x, y, h)``."""
    if abs(w) < 1e-12:
        return x + v * tau * math.cos(h), y + v * tau * math.sin(h), h
    h1 = h + w * tau
    return x + v / w * (math.sin(h1) - math.sin(h)), y - v / w * (math.cos(h1) - math.cos(h)), h1


class Path:
    """A route as a time-indexed sequence of constant-velocity pieces ``(x, y, h, v, w, duration)``."""

    def __init__(self, waypoints, loop: bool, speed: float, turn_rate: float, corner_radius: float):
        pts = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        legs = (np.roll(pts, -1, axis=0) if loop else pts[1:]) - (pts if loop else pts[:-1])
        length = np.hypot(legs[:, 0], legs[:, 1])
        if np.any(length < 1e-9):
            raise ConfigError("route has two equal consecutive waypoints")
        heading = np.arctan2(legs[:, 1], legs[:, 0])
        n = len(legs)
        corners = range(n) if loop else range(1, n)  # corner j joins leg j-1 and leg j
        cut = np.zeros(n + 1)
        turns = {}
        for j in corners:
            d = math.remainder(heading[j % n] - heading[j - 1], 2 * math.pi)
            half = math.tan(abs(d) / 2) if abs(d) < math.pi - 1e-6 else math.inf
            r = min(corner_radius, 0.5 * min(length[j - 1], length[j % n]) / half) if half > 0 else 0.0
            r = r if r > 1e-3 else 0.0
            turns[j % n] = (d, r)
            cut[j % n] = r * half if r else 0.0
        pieces = []
        for i in range(n):
            j = (i + 1) % n if loop else i + 1  # the vertex at the end of leg i
            p = pts[i] + cut[i] * np.array([math.cos(heading[i]), math.sin(heading[i])])
            pieces.append((p[0], p[1], heading[i], speed, 0.0, (length[i] - cut[i] - cut[j]) / speed))
            if j in turns:
                pieces.append(self._corner(pts[j], heading[i], cut[j], *turns[j], speed, turn_rate))
        self.pieces = np.array([p for p in pieces if p[5] > 0], dtype=float)
        self.starts = np.concatenate([[0.0], np.cumsum(self.pieces[:, 5])])
        self.duration = float(self.starts[-1])
        self.loop = loop

    @staticmethod
    def _corner(vertex, h_in, tangent, d, r, speed, turn_rate):
        sign = 1.0 if d >= 0 else -1.0
        if r == 0.0:
            return (vertex[0], vertex[1], h_in, 0.0, sign * turn_rate, abs(d) / turn_rate)
        v = min(speed, turn_rate * r)
        x, y = vertex[0] - tangent * math.cos(h_in), vertex[1] - tangent * math.sin(h_in)
        return (x, y, h_in, v, sign * v / r, abs(d) * r / v)

    def state(self, t: float) -> tuple[float, float, float, float, float]:
        """``(x, y, theta, v, w)`` at time ``t`` from the start (a loop repeats; an open route ends still)."""
        t = t % self.duration if self.loop else min(max(t, 0.0), self.duration)
        k = min(int(np.searchsorted(self.starts, t, side="right")) - 1, len(self.pieces) - 1)
        x, y, h, v, w, _ = self.pieces[k]
        x, y, h = _unicycle(x, y, h, v, w, t - self.starts[k])
        return x, y, math.remainder(h, 2 * math.pi), v, w


class WheelOdometry:
    """Integrates true motion increments corrupted like wheel odometry.

    Per step with true increment ``u = (dx, dy, dth)`` (in the previous true
    frame), travelled distance ``d`` and turned angle ``a``:
    ``dx' = dx (1 + scale_bias) + N(0, trans_noise^2 d)`` (same for ``dy``),
    ``dth' = dth (1 + turn_bias) + drift d + N(0, rot_noise^2 a + rot_per_trans_noise^2 d)``
    (the odometry motion model of Thrun et al., Probabilistic Robotics 5.4,
    with variances linear in the motion so the error does not depend on the
    scan rate), then ``odom <- odom (+) u'``.
    """

    def __init__(self, cfg: OdometryConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.pose = np.array(cfg.start, dtype=float)
        self.drift = math.radians(cfg.drift_deg_per_m)

    def step(self, true_prev, true_cur) -> np.ndarray:
        c = self.cfg
        dx, dy, dth = between(true_prev, true_cur)
        d, a = math.hypot(dx, dy), abs(dth)
        nx, ny, nth = self.rng.standard_normal(3)
        u = (dx * (1 + c.scale_bias) + nx * c.trans_noise * math.sqrt(d),
             dy * (1 + c.scale_bias) + ny * c.trans_noise * math.sqrt(d),
             dth * (1 + c.turn_bias) + self.drift * d
             + nth * math.sqrt(c.rot_noise ** 2 * a + c.rot_per_trans_noise ** 2 * d))
        self.pose = compose(self.pose, np.array(u))
        return self.pose


class MovingObject:
    """A moving object's pose and outline at any time."""

    def __init__(self, cfg: MovingObjectConfig):
        self.cfg = cfg
        pts = [list(p) for p in cfg.waypoints]
        route = pts if cfg.loop else pts + pts[-2:0:-1]
        self.path = Path(route, True, cfg.speed, 1e3, 0.0)

    def pose(self, t: float) -> tuple[float, float, float]:
        x, y, h, _, _ = self.path.state(max(t - self.cfg.start_delay, 0.0))
        return x, y, h

    def sides(self, pose) -> np.ndarray:
        """The box's four sides (empty for a circle)."""
        if self.cfg.shape != "box":
            return np.zeros((0, 4))
        return box_segments(*pose, *self.cfg.size)

    def contains(self, pose, point) -> bool:
        """Whether ``point`` is inside the object (the robot inside an object sees through it)."""
        dx, dy = point[0] - pose[0], point[1] - pose[1]
        if self.cfg.shape == "circle":
            return math.hypot(dx, dy) <= self.cfg.radius
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return abs(c * dx + s * dy) <= self.cfg.size[0] / 2 and abs(-s * dx + c * dy) <= self.cfg.size[1] / 2
