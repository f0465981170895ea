"""Scenario files and the simulation loop that streams scans with ground truth.

A scenario is a YAML file (``hslam/sim/scenarios/<name>.yaml`` for the
shipped ones) read with ``yaml.safe_load`` into :class:`ScenarioConfig`;
unknown keys are errors at every level. :class:`Simulator` yields one
:class:`SimFrame` per scan and keeps nothing of the past, so memory does not
grow with the scan count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import ConfigError
from ..options import from_dict, opt, read_yaml
from .motion import MotionConfig, MovingObject, MovingObjectConfig, OdometryConfig, Path as Route, WheelOdometry
from .raycast import SegmentGrid, cast
from .world import WorldConfig, build_segments

SCENARIO_DIR = Path(__file__).with_name("scenarios")


@dataclass(frozen=True)
class LaserConfig:
    """A planar laser at the robot's base origin, looking along its heading."""

    beams: int = opt(180, "number of beams")
    fov_deg: float = opt(180.0, "field of view, degrees, centred on the heading")
    resolution_deg: float = opt(0.0, "beam spacing, degrees, from -fov/2; 0 = fov/(beams-1) (beams on both edges)")
    max_range: float = opt(30.0, "farthest return, metres; beyond it the beam reads no_return")
    noise_std: float = opt(0.01, "Gaussian range noise, metres (ranges are then rounded to millimetres)")
    no_return: float = opt(81.91, "reading of a beam that hits nothing (81.91 as in the Freiburg logs), metres")
    rate_hz: float = opt(5.0, "scans per second")

    def validate(self) -> None:
        if self.beams < 2 or not 0 < self.fov_deg <= 360 or self.resolution_deg < 0:
            raise ConfigError("laser: needs beams >= 2, 0 < fov_deg <= 360, resolution_deg >= 0")
        if self.max_range <= 0 or self.rate_hz <= 0 or self.noise_std < 0 or self.no_return <= self.max_range:
            raise ConfigError("laser: needs max_range > 0, rate_hz > 0, noise_std >= 0, no_return > max_range")

    def angles(self) -> np.ndarray:
        """Beam angles in the laser frame, radians."""
        res = self.resolution_deg or self.fov_deg / (self.beams - 1)
        return np.radians(-self.fov_deg / 2 + res * np.arange(self.beams))


@dataclass(frozen=True)
class MovingObjectsConfig:
    enabled: bool = opt(False, "simulate the objects (also switched on by `hslam sim --moving-objects`)")
    objects: list[MovingObjectConfig] = opt([], "the people and cars")


@dataclass(frozen=True)
class ScenarioConfig:
    """One simulated run: world, laser, route, odometry error and moving objects."""

    name: str = opt("scenario", "short name, used in the outputs")
    description: str = opt("", "what the scenario is for")
    scans: int = opt(1000, "number of scans (`--scans` overrides); an open route may end earlier")
    seed: int = opt(0, "random seed (`--seed` overrides)")
    start_stamp: float = opt(1.0e9, "stamp of the first scan, seconds")
    clearance: float = opt(0.3, "the route keeps at least this far from walls, metres (checked by tests)")
    world: WorldConfig = opt(WorldConfig(), "the static walls")
    laser: LaserConfig = opt(LaserConfig(), "the laser")
    motion: MotionConfig = opt(MotionConfig(waypoints=[[0.0, 0.0], [1.0, 0.0]]), "the robot's route")
    odometry: OdometryConfig = opt(OdometryConfig(), "wheel odometry error model")
    moving_objects: MovingObjectsConfig = opt(MovingObjectsConfig(), "moving objects hit by the rays")

    def validate(self) -> None:
        if self.scans < 1:
            raise ConfigError(f"scans: {self.scans} must be at least 1")
        if self.seed < 0:
            raise ConfigError(f"seed: {self.seed} must be at least 0")
        ids = [o.id for o in self.moving_objects.objects]
        if len(set(ids)) != len(ids) or min(ids, default=0) < 0:
            raise ConfigError("moving_objects.objects: ids must be distinct and >= 0")


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path) -> ScenarioConfig:
    """A shipped scenario by name, or a scenario YAML file by path."""
    path = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(f"scenario {name_or_path!r}: neither a shipped one ({', '.join(shipped_scenarios())}) "
                              "nor a YAML file")
    data = read_yaml(path, "scenario file")
    try:
        return from_dict(ScenarioConfig, data, where="")
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


@dataclass(frozen=True, eq=False)
class SimFrame:
    """One simulated scan with its ground truth."""

    index: int
    stamp: float
    ranges: np.ndarray         # (n,) metres, noisy, mm-rounded; no-return beams read laser.no_return
    truth: np.ndarray          # (3,) true pose of the robot (= laser) in the world
    odom: np.ndarray           # (3,) wheel odometry pose
    velocity: tuple[float, float]  # true (v, w), m/s and rad/s
    objects: np.ndarray        # (k, 5) rows [id, x, y, theta, beams hitting it]


def check_seed(seed) -> int:
    """``seed`` as an int; ``ConfigError`` unless it is a whole number >= 0 (numpy's seeds)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed {seed!r}: must be a whole number >= 0")
    return int(seed)


class Simulator:
    """Streams :class:`SimFrame` s of a scenario; equal seeds give equal frames."""

    def __init__(self, scenario: ScenarioConfig, seed: int | None = None, moving_objects: bool | None = None,
                 scans: int | None = None):
        self.scenario = scenario
        self.seed = check_seed(scenario.seed if seed is None else seed)
        self.scans = scenario.scans if scans is None else int(scans)
        laser, m = scenario.laser, scenario.motion
        self.angles = laser.angles()
        self.segments = build_segments(scenario.world)
        self.grid = SegmentGrid.build(self.segments, scenario.world.cell, laser.max_range)
        self.route = Route(m.waypoints, m.loop, m.speed, math.radians(m.turn_rate_deg), m.corner_radius)
        enabled = scenario.moving_objects.enabled if moving_objects is None else moving_objects
        self.objects = [MovingObject(c) for c in scenario.moving_objects.objects] if enabled else []

    def _shapes(self, t: float, robot) -> tuple[list, np.ndarray, np.ndarray, np.ndarray]:
        poses, circles, sides, owners = [], [], [np.zeros((0, 4))], [np.zeros(0, dtype=np.int64)]
        for obj in self.objects:
            pose = obj.pose(t)
            poses.append(pose)
            if obj.contains(pose, robot):
                continue
            if obj.cfg.shape == "circle":
                circles.append([pose[0], pose[1], obj.cfg.radius, obj.cfg.id])
            else:
                sides.append(obj.sides(pose))
                owners.append(np.full(4, obj.cfg.id, dtype=np.int64))
        return poses, np.array(circles, dtype=float).reshape(-1, 4), np.vstack(sides), np.concatenate(owners)

    def frames(self) -> Iterator[SimFrame]:
        laser, sc = self.scenario.laser, self.scenario
        rng_laser = np.random.default_rng([self.seed, 0])
        odometry = WheelOdometry(sc.odometry, np.random.default_rng([self.seed, 1]))
        prev = None
        for k in range(self.scans):
            t = k / laser.rate_hz
            if not self.route.loop and t > self.route.duration:
                return
            x, y, th, v, w = self.route.state(t)
            truth = np.array([x, y, th])
            odom = odometry.pose.copy() if prev is None else odometry.step(prev, truth).copy()
            poses, circles, sides, owners = self._shapes(t, truth)
            true_r, owner = cast(self.grid, truth, self.angles, laser.max_range, circles, sides, owners)
            hit = np.isfinite(true_r)
            ranges = np.full(true_r.shape, laser.no_return)
            ranges[hit] = np.round(true_r[hit] + laser.noise_std * rng_laser.standard_normal(hit.sum()), 3)
            hits = [int(np.count_nonzero(owner == o.cfg.id)) for o in self.objects]
            objects = np.array([[o.cfg.id, *p, n] for o, p, n in zip(self.objects, poses, hits)],
                               dtype=float).reshape(-1, 5)
            yield SimFrame(k, sc.start_stamp + t, ranges, truth, odom, (v, w), objects)
            prev = truth
