"""What every log reader shares: the ``LogReader`` base, its error policy and
statistics, the ``ScanGuard`` every scan passes before it is yielded, beam
angle conventions, and the streaming odometry interpolator.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import LogFormatError
from ..types import LogInfo, Scan
from .reader_config import ReaderConfig

log = logging.getLogger("hslam.io")

_WARN_LIMIT = 5  # warnings per problem kind before the reader goes quiet

# An odometry step between consecutive scans longer than JUMP_M + JUMP_SPEED * dt, or turning
# more than JUMP_RAD + JUMP_TURN_RATE * dt, is a jump (a reset or a corrupt record), not motion.
# The real Freiburg logs step at most 1.2 m / 1.5 rad between scans.
JUMP_M = 2.0
JUMP_SPEED = 10.0      # m/s
JUMP_RAD = math.pi / 2
JUMP_TURN_RATE = 4.0   # rad/s
REORDER_SCANS = 8      # scans held back to put slightly out-of-order stamps back in order
GAP_S, GAP_PERIODS = 5.0, 20.0  # a pause longer than both of these between scans is a time gap (a note)
STALE_ODOM_S = 1.0     # scans this long after the last odometry message get it anyway (a note)


@dataclass
class ReadStats:
    """Counts filled while a reader iterates: skipped message types and bad records."""

    skipped: Counter = field(default_factory=Counter)  # message type -> count
    bad: Counter = field(default_factory=Counter)      # problem kind -> count (skipped or repaired)
    notes: Counter = field(default_factory=Counter)    # kept as they are, with a warning

    def as_dict(self) -> dict[str, int]:
        out = dict(sorted(self.skipped.items()))
        out.update({f"bad {k}": v for k, v in sorted(self.bad.items())})
        out.update({f"note {k}": v for k, v in sorted(self.notes.items())})
        return out


class LogReader:
    """A log opened for streaming. Subclasses implement ``scans()``."""

    format = ""

    def __init__(self, path, config: ReaderConfig | None = None):
        self.path = Path(path)
        self.config = config or ReaderConfig()
        self.stats = ReadStats()
        self.has_given_poses = False  # set by scans(): the log carries a given (corrected) pose
        self.extra: dict = {}         # reader-specific facts for LogInfo.extra, set by scans()
        self.quiet = False            # count bad records without warning (a second pass over the log)
        self.no_return_found: float | None = None  # set by open_log: the log's no-return value (hslam.io.no_return)

    def scans(self) -> Iterator[Scan]:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def interpolates_odometry(self) -> bool:
        """Whether odometry is looked up at ``stamp + reader.odom_time_offset`` (so the
        offset matters), rather than carried inside each laser record."""
        return False

    def bad(self, where, kind: str, what: str, action: str = "skipped") -> None:
        """A bad record: raise in strict mode, else warn (the first few times) and count."""
        if self.config.on_error == "strict":
            raise LogFormatError(self.path, where, what)
        self._warn(self.stats.bad, where, kind, f"{what}; {action}")

    def note(self, where, kind: str, what: str) -> None:
        """Something odd but usable: warn (the first few times) and count, in either mode."""
        self._warn(self.stats.notes, where, kind, what)

    def _warn(self, counter: Counter, where, kind: str, what: str) -> None:
        counter[kind] += 1
        n = counter[kind]
        if n <= _WARN_LIMIT and not self.quiet:
            loc = f"{self.path}:{where}" if where is not None else str(self.path)
            more = " (further ones counted silently)" if n == _WARN_LIMIT else ""
            log.warning("%s: %s%s", loc, what, more)

    def info(self) -> LogInfo:
        """Iterate the log once and summarise it: counts, the scan rate (median of the intervals),
        the range limits each scan carried and the laser offset it will be given."""
        n, beams, has_odom = 0, set(), False
        stamps, limits, offsets = [], set(), {}
        for s in self.scans():
            n += 1
            beams.add(s.n_beams)
            stamps.append(s.stamp)
            has_odom = has_odom or s.odom is not None
            limits.add((s.range_min, s.range_max))
            if len(offsets) < 5:
                offsets.setdefault(tuple(np.round(s.T_base_laser, 9)), None)
        t = np.sort(np.asarray(stamps))
        dt = np.diff(t)
        dt = dt[dt > 0]
        extra = {"start_stamp": float(t[0]) if n else None,
                 "scan_rate_hz": float(1.0 / np.median(dt)) if dt.size else None,
                 "range_min": sorted({float(a) for a, _ in limits}),
                 "no_return_m": sorted({float(b) for _, b in limits}),
                 **self.extra}
        if self.no_return_found is not None:
            extra["no_return_found_m"] = self.no_return_found
        if "laser_offset" not in extra:
            extra["laser_offset"] = [{"x": o[0], "y": o[1], "theta_deg": math.degrees(o[2]),
                                      "source": "reader.laser_offset" if self.config.laser_offset is not None
                                      else f"{self.format} log"}
                                     for o in offsets]
        return LogInfo(path=str(self.path), format=self.format, scans=n, beams=sorted(beams),
                       duration_s=float(t[-1] - t[0]) if n else 0.0, has_odometry=has_odom,
                       has_poses=self.has_given_poses, skipped=self.stats.as_dict(), extra=extra)


def _wrap(a: float) -> float:
    """Scalar angle wrap to (-pi, pi] (``se2.wrap`` without NumPy's per-call cost)."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def _spread(n: int, fov: float) -> np.ndarray:
    return -fov / 2.0 + np.arange(n) * (fov / max(n - 1, 1))


def carmen_angles(n: int, fov_deg: float) -> np.ndarray:
    """CARMEN's convention: 180/181 beams 1 deg apart, 360/361 0.5 deg apart, from -90 deg;
    other counts are spread evenly over ``fov_deg``."""
    if n in (180, 181):
        return np.deg2rad(-90.0 + np.arange(n) * 1.0)
    if n in (360, 361):
        return np.deg2rad(-90.0 + np.arange(n) * 0.5)
    return _spread(n, np.deg2rad(fov_deg))


class AngleCache:
    """Beam angle arrays, computed once per layout and shared read-only between scans."""

    def __init__(self, config: ReaderConfig):
        self.mode, self.fov_deg = config.beam_angles, config.fov_deg
        self._cache: dict = {}

    def get(self, n: int, start: float | None = None, step: float | None = None,
            mirrored: bool = False) -> np.ndarray:
        """Angles of ``n`` beams; ``start``/``step`` are the log's own (None where it has none);
        ``mirrored``: the laser is mounted upside down, so each angle is negated."""
        key = (n, start, step, mirrored)
        a = self._cache.get(key)
        if a is None:
            if self.mode == "spread":
                a = _spread(n, np.deg2rad(self.fov_deg))
            elif self.mode == "log" and start is not None:
                a = start + np.arange(n) * step
            else:
                a = carmen_angles(n, self.fov_deg)
            a = np.asarray(a, dtype=np.float64) * (-1.0 if mirrored else 1.0)
            a.flags.writeable = False
            self._cache[key] = a
        return a


class OdomSync:
    """Pairs scans with odometry interpolated at ``stamp + time_offset``.

    Linear in x, y and the unwrapped yaw between the two odometry messages that
    surround the query time. Messages arrive in time order, so a scan waits
    (bounded by ``max_pending``) until odometry past its query time arrives.
    Scans before the first odometry wait for it and then get the first
    odometry (no extrapolation); scans after the last get the last one. When
    the buffer overflows the oldest scan gets the latest odometry (or none).
    """

    def __init__(self, time_offset: float = 0.0, max_pending: int = 2000, history: int = 256):
        self.time_offset = time_offset
        self.max_pending = max_pending
        self._t: deque = deque(maxlen=history)
        self._p: deque = deque(maxlen=history)  # (x, y, yaw unwrapped)
        self._pending: deque = deque()
        self.overflows = 0
        self.stale = 0

    def add_odom(self, t: float, x: float, y: float, yaw: float) -> list:
        """Record odometry; returns the ``(item, odom)`` pairs it releases.
        Odometry going back in time is ignored: returns None so the caller can count it."""
        if self._t and t < self._t[-1]:
            return None
        if self._p:
            yaw = self._p[-1][2] + _wrap(yaw - self._p[-1][2])
        self._t.append(t)
        self._p.append((x, y, yaw))
        out = []
        while self._pending and self._pending[0][0] <= t:
            q, item = self._pending.popleft()
            out.append((item, self._at(q)))
        return out

    def add_scan(self, stamp: float, item) -> list:
        """Queue ``item`` (a scan waiting for odometry); returns the pairs ready now."""
        q = stamp + self.time_offset
        if not self._pending and self._t and q <= self._t[-1]:
            return [(item, self._at(q))]
        self._pending.append((q, item))
        out = []
        while len(self._pending) > self.max_pending:
            self.overflows += 1
            q, old = self._pending.popleft()
            out.append((old, self._at(q)))
        return out

    def flush(self) -> list:
        """Release every waiting scan (end of log). ``stale`` counts the ones more than
        ``STALE_ODOM_S`` past the last odometry message (they get it anyway)."""
        out = [(item, self._at(q)) for q, item in self._pending]
        self.stale = sum(q > self._t[-1] + STALE_ODOM_S for q, _ in self._pending) if self._t else 0
        self._pending.clear()
        return out

    def note_stale(self, reader: "LogReader") -> None:
        """Tell ``reader`` about the scans ``flush`` gave stale odometry."""
        if self.stale:
            reader.note(None, "stale odometry", f"{self.stale} scans at the end come more than {STALE_ODOM_S} s "
                                                f"after the last odometry ({self._t[-1]:.6f}) and got it anyway")

    def _at(self, q: float) -> np.ndarray | None:
        if not self._t:
            return None
        i = bisect.bisect_left(self._t, q)
        if i == 0:
            p = self._p[0]
        elif i == len(self._t):
            p = self._p[-1]
        else:
            t0, t1 = self._t[i - 1], self._t[i]
            a, b = self._p[i - 1], self._p[i]
            w = (q - t0) / (t1 - t0) if t1 > t0 else 1.0
            p = (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), a[2] + w * (b[2] - a[2]))
        return np.array([p[0], p[1], _wrap(p[2])])


def _between(a, b) -> tuple[float, float, float]:
    """Scalar ``se2.between``: pose ``b`` in the frame of pose ``a``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, _wrap(b[2] - a[2])


def _compose(a, b) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], _wrap(a[2] + b[2])])


def _same(a, b) -> bool:
    """Two odometry readings (or None) are the same."""
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


class ScanGuard:
    """What every scan passes between a reader's records and the ``Scan``s it yields.

    * a scan with a non-finite stamp, odometry, pose or beam angle, or with no
      readings, is bad (skipped);
    * stamps must increase: up to ``REORDER_SCANS`` scans are held back, so
      slightly out-of-order stamps are re-sorted (a note); a copy of a scan (its
      stamp, readings and odometry) is skipped with a note; another stamp equal to one
      already seen, or behind scans already yielded, is bad (skipped); a stamp
      ahead of the ``REORDER_SCANS`` scans that follow it is bad (skipped);
    * a change of the beam count, or a pause of over ``GAP_S`` and
      ``GAP_PERIODS`` scan periods, is a note;
    * an odometry jump (``JUMP_*``) is bad: the step is replaced by the previous
      step scaled to the time between the scans (constant velocity), and all
      later odometry is shifted to continue from there.

    Scans are numbered in the order they are yielded.
    """

    def __init__(self, reader: LogReader):
        self.reader = reader
        self._held: list = []      # [stamp, arrival, kwargs, odom, where, overtaken], sorted by stamp
        self._arrivals = 0
        self._last_stamp = -math.inf
        self._last = None          # (fields, odometry) of the last scan yielded: a copy of it is no bad record
        self._last_arrival = -1
        self._n = 0
        self._beams = None
        self._period = None        # running mean of the time between scans
        self._odo = None           # (stamp, raw odom, fixed odom, step, dt) of the last scan yielded
        self._fix = None           # T_fixed_raw once a jump was bridged

    def push(self, kwargs: dict, odom, where) -> list[Scan]:
        """Offer one scan (``Scan`` fields but index and odom); returns the scans ready to yield."""
        problem = self._invalid(kwargs, odom)
        if problem:
            self.reader.bad(where, *problem)
            return []
        t = kwargs["stamp"]
        same = [(h[2], h[3]) for h in self._held if h[0] == t] + ([self._last] if t == self._last_stamp else [])
        if any(np.array_equal(k["ranges"], kwargs["ranges"]) and _same(o, odom) for k, o in same):
            # a copy of a scan (a driver or a bag merge writing it twice): nothing is lost by skipping it
            self.reader.note(where, "duplicate scan", f"stamp {t:.6f}: the same readings as the scan with that "
                                                      "stamp; skipped")
            return []
        repeat = bool(same)
        if repeat or t < self._last_stamp:
            what = "repeats a stamp already seen" if repeat else \
                f"goes back behind scans already passed on (stamp {self._last_stamp:.6f})"
            self.reader.bad(where, "stamp", f"stamp {t:.6f} {what}")
            return []
        for h in self._held:
            h[5] += h[0] > t
        bisect.insort(self._held, [t, self._arrivals, kwargs, odom, where, 0], key=lambda h: h[0])
        self._arrivals += 1
        if self._held[-1][5] >= REORDER_SCANS:
            h = self._held.pop()
            self.reader.bad(h[4], "stamp", f"stamp {h[0]:.6f} is ahead of the {REORDER_SCANS} scans after it")
        out = []
        while len(self._held) > REORDER_SCANS:
            out.append(self._yield(self._held.pop(0)))
        return out

    def flush(self) -> list[Scan]:
        """The scans still held (end of log)."""
        out = [self._yield(h) for h in self._held]
        self._held.clear()
        return out

    @property
    def count(self) -> int:
        return self._n

    @staticmethod
    def _invalid(kwargs: dict, odom) -> tuple[str, str] | None:
        """``(kind, what)`` of what makes a scan unusable, or None."""
        if kwargs["ranges"].shape[0] == 0:
            return "empty scan", "empty scan (0 readings)"
        if not math.isfinite(kwargs["stamp"]):
            return "non-finite scan", f"stamp is {kwargs['stamp']}"
        for name, v in (("odometry", odom), ("pose", kwargs.get("pose"))):
            if v is not None and not np.isfinite(v).all():
                return "non-finite scan", f"{name} {np.array2string(np.asarray(v), precision=3)} is not finite"
        if not np.isfinite(kwargs["angles"]).all() or not np.isfinite(kwargs["T_base_laser"]).all():
            return "non-finite scan", "beam angles or laser offset not finite"
        return None

    def _yield(self, h) -> Scan:
        t, arrival, kwargs, odom, where = h[:5]
        if arrival < self._last_arrival:
            self.reader.note(where, "stamp order", f"stamp {t:.6f} is after a later scan's; re-sorted")
        self._last_arrival = max(self._last_arrival, arrival)
        n = kwargs["ranges"].shape[0]
        if self._beams is not None and n != self._beams:
            self.reader.note(where, "beam count", f"{n} beams, the scan before had {self._beams}; kept")
        self._beams = n
        self._gap(t, where)
        if odom is not None:
            odom = self._odometry(t, odom, where)
        self._last_stamp = t
        self._last = (kwargs, h[3])
        self._n += 1
        return Scan(index=self._n - 1, odom=odom, **kwargs)

    def _gap(self, t: float, where) -> None:
        """Note a pause of over ``GAP_S`` and ``GAP_PERIODS`` typical scan periods (a running mean)."""
        if self._last_stamp == -math.inf:
            return
        dt = t - self._last_stamp
        if self._period is not None and dt > GAP_S and dt > GAP_PERIODS * self._period:
            self.reader.note(where, "time gap", f"no scan for {dt:.2f} s ({dt / self._period:.0f} scan periods)")
        else:
            self._period = dt if self._period is None else 0.9 * self._period + 0.1 * dt

    def _odometry(self, t: float, raw: np.ndarray, where) -> np.ndarray:
        fixed = raw if self._fix is None else _compose(self._fix, raw)
        step, dt = None, 0.0
        if self._odo is not None:
            t0, raw0, fixed0, step0, dt0 = self._odo
            dt = t - t0
            step = _between(raw0, raw)
            dist, turn = math.hypot(step[0], step[1]), abs(step[2])
            if dist > JUMP_M + JUMP_SPEED * dt or turn > JUMP_RAD + JUMP_TURN_RATE * dt:
                self.reader.bad(where, "odometry jump", f"odometry jumps {dist:.2f} m / {math.degrees(turn):.1f} deg "
                                f"in {dt:.3f} s", action="bridged at the previous step's velocity")
                k = min(dt / dt0, 3.0) if step0 is not None and dt0 > 0 else 0.0
                step = (0.0, 0.0, 0.0) if step0 is None else tuple(k * v for v in step0)
                fixed = _compose(fixed0, step)
                c, s = math.cos(raw[2]), math.sin(raw[2])   # T_fixed_raw = fixed (+) (-) raw
                inv = (-c * raw[0] - s * raw[1], s * raw[0] - c * raw[1], -raw[2])
                self._fix = _compose(fixed, inv)
        self._odo = (t, raw, fixed, step, dt)
        return fixed
