"""CARMEN text logs (plain or gzip, told apart by magic): a streaming reader, the
ODOM and FLASER line formats, and a small FLASER/ODOM writer built on them (the
simulator's ``hslam.sim.writer`` streams its logs with the same lines).

Record layouts (the CARMEN logger's format; n = readings, m = remissions)::

    FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_ts host logger_ts
    ROBOTLASER1 type start fov res max_range acc rem_mode n r.. m rem.. laser_pose(3)
                robot_pose(3) tv rv fwd side turn ipc_ts host logger_ts
    RAWLASER1   type start fov res max_range acc rem_mode n r.. m rem.. ipc_ts host logger_ts
    ODOM x y theta tv rv accel ipc_ts host logger_ts
    PARAM name value ...

``Scan.stamp`` is the ipc_ts field. RAWLASER carries no pose: its odometry is
interpolated from the ODOM lines (``OdomSync``, bounded look-ahead).
"""

from __future__ import annotations

import gzip
import re
import zlib
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from ..errors import LogFormatError
from ..se2 import between, wrap
from ..types import Scan
from .base import AngleCache, LogReader, OdomSync, ReadStats, ScanGuard

# Laser record types each ``ReaderConfig.laser`` choice reads.
LASERS = {
    "front": ("FLASER", "ROBOTLASER1", "RAWLASER1"),
    "rear": ("RLASER", "ROBOTLASER2", "RAWLASER2"),
}
_ALL_LASERS = frozenset(("FLASER", "RLASER", "ROBOTLASER1", "ROBOTLASER2",
                         "RAWLASER1", "RAWLASER2", "RAWLASER3", "RAWLASER4"))
_OFFSET_PARAM = {"front": "robot_frontlaser_offset", "rear": "robot_rearlaser_offset"}
_POSE_TOL = 1e-9
# The longest line read: a record of 10^5 readings is about 1 MB; /dev/zero or a gzip bomb
# of NULs is one endless "line" that would be read until memory runs out.
MAX_LINE = 16 << 20
_RECORD_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*$")  # what a record type looks like


def _open_text(path: Path):
    with open(path, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
    opener = gzip.open if gz else open
    return opener(path, "rt", encoding="latin-1")


def _fields(parts: list[str], need: int, n: int) -> None:
    if len(parts) != need:
        raise ValueError(f"{parts[0]} declares {n} readings: expected {need} fields, found {len(parts)}")


def _floats(parts: list[str]) -> np.ndarray:
    try:
        return np.array(parts, dtype=np.float64)
    except ValueError as e:
        raise ValueError(f"non-numeric field ({e})") from None


def _count(parts: list[str], i: int) -> int:
    try:
        n = int(parts[i])
    except (ValueError, IndexError):
        raise ValueError(f"{parts[0]}: field {i} must be a reading count") from None
    if n < 0:
        raise ValueError(f"{parts[0]}: negative reading count {n}")
    return n


def _parse_flaser(parts):
    """-> (stamp, ranges, pose, odom, start, step, max_range)."""
    n = _count(parts, 1)
    _fields(parts, n + 11, n)
    v = _floats(parts[2:n + 8])
    return _floats(parts[-3:-2])[0], v[:n], v[n:n + 3].copy(), v[n + 3:n + 6].copy(), None, None, None


def _parse_laser_block(parts, tail: int):
    """The ROBOTLASER/RAWLASER head: ``type start fov res max acc rem_mode n r.. m rem..``."""
    n = _count(parts, 8)
    m = _count(parts, 9 + n)
    _fields(parts, 10 + n + m + tail, n)
    head = _floats(parts[2:6])
    return n, m, _floats(parts[9:9 + n]), head


def _parse_robotlaser(parts):
    n, m, ranges, (start, _fov, res, max_range) = _parse_laser_block(parts, 14)
    v = _floats(parts[10 + n + m:10 + n + m + 11])
    return _floats(parts[-3:-2])[0], ranges, v[0:3].copy(), v[3:6].copy(), start, res, max_range


def _parse_rawlaser(parts):
    n, m, ranges, (start, _fov, res, max_range) = _parse_laser_block(parts, 3)
    return _floats(parts[-3:-2])[0], ranges, None, None, start, res, max_range


_PARSERS = {"FLASER": _parse_flaser, "RLASER": _parse_flaser,
            "ROBOTLASER1": _parse_robotlaser, "ROBOTLASER2": _parse_robotlaser,
            "RAWLASER1": _parse_rawlaser, "RAWLASER2": _parse_rawlaser,
            "RAWLASER3": _parse_rawlaser, "RAWLASER4": _parse_rawlaser}


def _parse_odom(parts):
    if len(parts) != 10:
        raise ValueError(f"ODOM: expected 10 fields, found {len(parts)}")
    v = _floats(parts[1:4] + parts[7:8])
    if not np.isfinite(v).all():
        raise ValueError(f"ODOM: pose or stamp not finite ({' '.join(parts[1:4] + parts[7:8])})")
    return v[3], v[0], v[1], v[2]


class CarmenReader(LogReader):
    """Streams the chosen laser's records of a CARMEN log as ``Scan``s."""

    format = "carmen"

    @property
    def interpolates_odometry(self) -> bool:
        """RAWLASER records carry no pose: their odometry comes from ODOM lines at the stamp."""
        return (getattr(self, "_locked", None) or "").startswith("RAWLASER")

    def scans(self) -> Iterator[Scan]:
        cfg = self.config
        self.stats = ReadStats()
        self._wanted = LASERS[cfg.laser]
        self._locked = None                      # the laser record type in use
        self._angles = AngleCache(cfg)
        self._offset = None if cfg.laser_offset is None else np.asarray(cfg.laser_offset, float)
        self._param_offset = np.array([0.0, 0.0, np.pi if cfg.laser == "rear" else 0.0])
        self._sync = OdomSync(cfg.odom_time_offset, cfg.max_pending)
        guard = ScanGuard(self)
        self._poses_differ = self._neff = False
        for lineno, line in self._lines():
            for (kwargs, where), odom in self._record(line, lineno):
                yield from guard.push(kwargs, odom, where)
        for (kwargs, where), odom in self._sync.flush():
            yield from guard.push(kwargs, odom, where)
        self._sync.note_stale(self)
        yield from guard.flush()
        if guard.count == 0:
            kinds = ", ".join(sorted(self.stats.skipped)) or "none"
            bad = "".join(f", {v} bad {k}" for k, v in sorted(self.stats.bad.items()))
            raise LogFormatError(self.path, None, f"no {'/'.join(self._wanted)} laser messages "
                                                  f"(record types found: {kinds}{bad})")
        self.has_given_poses = {"yes": True, "no": False}.get(
            cfg.given_poses, self._locked in ("FLASER", "RLASER") and (self._poses_differ or self._neff))
        self.extra = {"laser_record": self._locked}

    def _lines(self):
        lineno = 0
        with _open_text(self.path) as f:
            while True:
                try:
                    line = f.readline(MAX_LINE + 1)
                except (EOFError, OSError, zlib.error) as e:
                    self.bad(lineno + 1, "gzip", f"gzip stream is cut or corrupt ({e})",
                             action="the rest of the log is lost")
                    return
                if not line:
                    return
                lineno += 1
                if len(line) > MAX_LINE:
                    raise LogFormatError(self.path, lineno, f"line longer than {MAX_LINE >> 20} MiB without a "
                                                            "newline (starts with "
                                                            f"{line[:20]!r}); not a CARMEN log")
                yield lineno, line

    def _record(self, line: str, lineno: int) -> list:
        parts = line.split()
        if not parts:
            return []
        kind = parts[0]
        if kind.startswith("#"):
            self.stats.skipped["#comment"] += 1
            return []
        try:
            if kind in _ALL_LASERS:
                return self._laser(kind, parts, lineno)
            if kind == "ODOM":
                return self._odom(parts)
            if kind == "PARAM":
                self._param(parts)
                return []
        except ValueError as e:
            cut = "" if line.endswith("\n") else " (the last line is cut: no newline at the end of the file)"
            self.bad(lineno, kind, f"{e}{cut}")
            return []
        if not _RECORD_WORD.match(kind):
            self._warn(self.stats.skipped, lineno, "garbage line", f"not a CARMEN record ({line[:30]!r}); skipped")
            return []
        self._neff = self._neff or kind == "NEFF"
        self.stats.skipped[kind] += 1
        return []

    def _laser(self, kind: str, parts: list[str], lineno: int) -> list:
        if kind not in self._wanted or (self._locked is not None and kind != self._locked):
            self.stats.skipped[kind] += 1
            return []
        stamp, ranges, pose, odom, start, step, max_range = _PARSERS[kind](parts)
        self._locked = kind
        T_base_laser = self._offset
        if T_base_laser is None:
            T_base_laser = between(odom, pose) if kind.startswith("ROBOT") else self._param_offset.copy()
        if pose is not None and kind in ("FLASER", "RLASER") and not self._poses_differ:
            d = pose - odom
            d[2] = wrap(d[2])
            self._poses_differ = bool(np.any(np.abs(d) > _POSE_TOL))
        rmax = self.config.no_return_range
        kwargs = dict(stamp=float(stamp), ranges=ranges, angles=self._angles.get(len(ranges), start, step),
                      range_max=min(rmax, max_range) if max_range and max_range > 0 else rmax,
                      pose=pose, T_base_laser=T_base_laser)
        if odom is not None:
            return [((kwargs, lineno), odom)]
        return self._sync.add_scan(kwargs["stamp"], (kwargs, lineno))

    def _odom(self, parts: list[str]) -> list:
        t, x, y, yaw = _parse_odom(parts)
        out = self._sync.add_odom(float(t), float(x), float(y), float(yaw))
        if out is None:  # real logs jitter: dropped, counted, not an error
            self.stats.skipped["ODOM out of order"] += 1
            return []
        return out

    def _param(self, parts: list[str]) -> None:
        if len(parts) < 3:
            raise ValueError("PARAM: expected a name and a value")
        if parts[1] == _OFFSET_PARAM[self.config.laser]:
            x = _floats(parts[2:3])[0]
            if not np.isfinite(x):
                raise ValueError(f"PARAM {parts[1]}: {parts[2]} is not finite")
            self._param_offset[0] = x
        self.stats.skipped["PARAM"] += 1


def pose_text(values) -> str:
    """A pose ``x y theta`` (or any numbers) as CARMEN fields, ``%.6f``."""
    return " ".join(f"{v:.6f}" for v in values)


def carmen_stamps(stamp: float, host: str, logger_stamp: float) -> str:
    """The fields every record ends with: ``ipc_timestamp ipc_hostname logger_timestamp``."""
    return f"{stamp:.6f} {host} {logger_stamp:.6f}"


def odom_line(odom, stamps: str, velocity=None) -> str:
    """An ``ODOM x y theta tv rv accel`` line (``%.6f``); ``tv rv accel`` are ``0 0 0`` without
    ``velocity`` ``(tv, rv)``, else ``tv rv 0`` in ``%.6f``. ``stamps``: :func:`carmen_stamps`."""
    motion = "0 0 0" if velocity is None else f"{velocity[0]:.6f} {velocity[1]:.6f} 0.000000"
    return f"ODOM {pose_text(odom)} {motion} {stamps}\n"


def ranges_text(ranges) -> str:
    """Ranges as CARMEN fields, millimetres (3 decimals)."""
    return " ".join(map("{:.3f}".format, np.asarray(ranges, dtype=float).tolist()))


def flaser_line(ranges, pose, odom, stamps: str) -> str:
    """A ``FLASER n ranges.. x y theta odom_x odom_y odom_theta`` line; ``stamps``: :func:`carmen_stamps`."""
    return f"FLASER {len(ranges)} {ranges_text(ranges)} {pose_text(pose)} {pose_text(odom)} {stamps}\n"


def write_carmen_flaser(f, scans: Iterable[Scan], host: str = "hslam") -> int:
    """Write ``scans`` to text file ``f`` as CARMEN ODOM + FLASER lines; returns the count.

    FLASER's ``x y theta`` is ``scan.pose`` (or the odometry where there is
    none), ``odom_*`` is ``scan.odom`` (or the pose); ranges get 3 decimals.
    The first scan's ``T_base_laser[0]`` becomes ``PARAM robot_frontlaser_offset``.
    """
    f.write("# message formats defined: PARAM ODOM FLASER\n"
            "# FLASER num_readings [range_readings] x y theta odom_x odom_y odom_theta "
            "ipc_timestamp ipc_hostname logger_timestamp\n")
    n = 0
    for s in scans:
        if n == 0:
            f.write(f"PARAM robot_frontlaser_offset {float(s.T_base_laser[0]):.6f} {host} 0\n")
        odom = s.odom if s.odom is not None else (s.pose if s.pose is not None else np.zeros(3))
        pose = s.pose if s.pose is not None else odom
        ts = carmen_stamps(s.stamp, host, s.stamp)
        if s.odom is not None:
            f.write(odom_line(odom, ts))
        f.write(flaser_line(s.ranges, pose, odom, ts))
        n += 1
    return n
