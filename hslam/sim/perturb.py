"""Real laser, synthetic odometry: seeded wheel-odometry drift for a log with given poses.

A corrected CARMEN log (FLASER pose fields = a SLAM-corrected path, e.g. the
Radish logs) becomes a raw log for loop-closure experiments: the laser records
are kept exactly, the pose and odometry fields carry drifting odometry, and the
given poses become the ground truth. Drift model (hslam issue 11), per step
between consecutive scans, with the true step ``(dx, dy, dth)`` in the previous
true pose's frame and ``d = hypot(dx, dy)``::

    dx' = (1 + scale) dx + N(0, trans d + xy_per_rad |dth|)
    dy' = (1 + scale) dy + N(0, trans d + xy_per_rad |dth|)
    dth' = dth + N(0, rot |dth| + radians(walk_deg) d) + radians(bias_deg) d

(the second argument of N is the standard deviation; the issue fixes
``xy_per_rad`` at 0.01 m per radian, a knob here so that all-zero knobs give
noise-free odometry). The odometry starts at
the first given pose and composes the noisy steps.

The given poses are taken as laser poses and the output puts the laser at the
base origin (``PARAM robot_frontlaser_offset 0``), so ``ground_truth.tum`` is
both the base and the laser path. Stamps: when any stamp fails to increase
(some Radish logs repeat one stamp throughout) the whole log is re-stamped
``RESTAMP_BASE + i`` seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import se2
from ..errors import ConfigError, HslamError
from ..io import guess_format
from ..io.carmen import CarmenReader, write_carmen_flaser
from ..io.trajectory import write_tum
from ..types import Scan, Trajectory
from .scenario import check_seed
from .writer import CARMEN_NAME, open_text

RESTAMP_BASE = 1e9  # seconds; re-stamped scan i gets RESTAMP_BASE + i


@dataclass(frozen=True)
class DriftModel:
    """The wheel-odometry drift model of the module docstring; the defaults are issue 11's."""

    trans: float = 0.03     # x, y noise std per metre travelled
    xy_per_rad: float = 0.01  # x, y noise std (m) per radian turned
    rot: float = 0.02       # heading noise std per radian turned
    walk_deg: float = 0.5   # heading random walk, deg std per metre
    bias_deg: float = 0.05  # heading bias, deg per metre
    scale: float = 0.01     # translation scale error

    def __post_init__(self):
        for name, value in dataclasses.asdict(self).items():
            if (why := self.problem(name, value)) is not None:
                raise ConfigError(f"drift model: {name} {value}: {why}")

    @staticmethod
    def problem(name: str, value: float) -> str | None:
        """Why ``value`` is no good for field ``name``, or None."""
        if not np.isfinite(value):
            return "must be a finite number"
        if name in ("trans", "xy_per_rad", "rot", "walk_deg") and value < 0:
            return "a noise std must be >= 0"
        if name == "scale" and value <= -1:
            return "must be > -1 (translation times 1 + scale)"
        return None

    def steps(self, true_steps: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy odometry steps ``(n, 3)`` for the true steps ``(n, 3)`` (each in its previous pose's frame)."""
        dx, dy, dth = np.asarray(true_steps, dtype=float).reshape(-1, 3).T
        d, turn = np.hypot(dx, dy), np.abs(dth)
        z = rng.standard_normal((dx.size, 3))
        xy_std = self.trans * d + self.xy_per_rad * turn
        th_std = self.rot * turn + np.radians(self.walk_deg) * d
        return np.column_stack([(1.0 + self.scale) * dx + xy_std * z[:, 0],
                                (1.0 + self.scale) * dy + xy_std * z[:, 1],
                                dth + th_std * z[:, 2] + np.radians(self.bias_deg) * d])


def drift(truth: np.ndarray, model: DriftModel, seed: int) -> np.ndarray:
    """Odometry poses ``(n, 3)`` along the true poses ``(n, 3)``: starts at ``truth[0]``, composes noisy steps."""
    truth = np.asarray(truth, dtype=float).reshape(-1, 3)
    check_seed(seed)
    noisy = model.steps(se2.between(truth[:-1], truth[1:]), np.random.default_rng(seed))
    odom = np.empty_like(truth)
    odom[0] = truth[0]
    for i, step in enumerate(noisy, start=1):
        odom[i] = se2.compose(odom[i - 1], step)
    return odom


class _FileOrderReader(CarmenReader):
    """``CarmenReader`` that yields every laser record in file order, whatever its stamp.

    While reading, each laser record's stamp field is replaced by its record
    number, so repeated or backward stamps are neither dropped nor re-sorted;
    ``written[number]`` is the stamp the log wrote.
    """

    def scans(self):
        self.written: list[float] = []
        return super().scans()

    def _laser(self, kind, parts, lineno):
        if kind in self._wanted and self._locked in (None, kind):
            self.written.append(float(parts[-3]))
            parts = [*parts[:-3], str(len(self.written) - 1), *parts[-2:]]
        return super()._laser(kind, parts, lineno)


@dataclass(frozen=True, eq=False)
class GivenLog:
    """The laser scans of a log with given poses, in file order, and the stamps to write."""

    scans: list[Scan]
    truth: Trajectory   # the given poses at the output stamps
    restamped: bool     # the log's stamps did not all increase: stamps are RESTAMP_BASE + i


def read_given(path) -> GivenLog:
    """Read a CARMEN log with given (corrected) poses with hslam's reader; a log without them is an error."""
    path = Path(path)
    if guess_format(path) != "carmen":
        raise HslamError(f"{path}: perturb reads CARMEN logs with given (corrected) poses")
    reader = _FileOrderReader(path)
    scans = list(reader.scans())
    if not reader.has_given_poses:
        raise HslamError(f"{path}: no given poses (FLASER pose fields equal the odometry and no NEFF records): "
                         "perturb needs a corrected log")
    written = np.array([reader.written[int(s.stamp)] for s in scans])
    restamped = bool(np.any(np.diff(written) <= 0))
    stamps = RESTAMP_BASE + np.arange(len(scans), dtype=float) if restamped else written
    poses = np.array([s.pose for s in scans], dtype=float).reshape(-1, 3)
    return GivenLog(scans, Trajectory(stamps, poses), restamped)


@dataclass(frozen=True)
class PerturbResult:
    """What :func:`perturb_log` wrote."""

    log: Path
    ground_truth: Path
    scans: int
    restamped: bool


def perturb_log(log, out_dir, seed: int, model: DriftModel = DriftModel(),
                carmen_name: str = CARMEN_NAME, started=None) -> PerturbResult:
    """Write ``out_dir/carmen_name`` (raw CARMEN log: FLASER pose = odometry fields = drifting odometry,
    ODOM lines, laser offset 0) and ``out_dir/ground_truth.tum`` (the given poses); both atomic.
    ``started()``, when given, is called once ``log`` has been read, before the first file is written."""
    given = read_given(log)
    odom = drift(given.truth.poses, model, seed)
    if started is not None:
        started()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    zero = np.zeros(3)
    scans = (dataclasses.replace(s, index=i, stamp=float(t), odom=o, pose=None, T_base_laser=zero)
             for i, (s, t, o) in enumerate(zip(given.scans, given.truth.stamps, odom)))
    knobs = " ".join(f"{k}={v}" for k, v in dataclasses.asdict(model).items())
    with open_text(out / carmen_name) as f:
        f.write(f"# hslam sim perturb {Path(log).name} seed={seed} {knobs}"
                f"{' restamped' if given.restamped else ''}\n"
                "# pose fields = synthetic wheel odometry; laser at the base origin\n")
        write_carmen_flaser(f, scans, host="hslam-perturb")
    write_tum(out / "ground_truth.tum", given.truth)
    return PerturbResult(out / carmen_name, out / "ground_truth.tum", len(given.scans), given.restamped)
