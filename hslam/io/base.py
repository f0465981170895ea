"""What every log reader shares: the ``LogReader`` base, its error policy and
statistics, beam angle conventions, and the streaming odometry interpolator.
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


@dataclass
class ReadStats:
    """Counts filled while a reader iterates: skipped message types and bad records."""

    skipped: Counter = field(default_factory=Counter)  # message type -> count
    bad: Counter = field(default_factory=Counter)      # problem kind -> count

    def as_dict(self) -> dict[str, int]:
        out = dict(sorted(self.skipped.items()))
        out.update({f"bad {k}": v for k, v in sorted(self.bad.items())})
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

    def scans(self) -> Iterator[Scan]:  # pragma: no cover - abstract
        raise NotImplementedError

    def bad(self, where, kind: str, what: str) -> None:
        """A bad record: raise in strict mode, else warn (the first few times) and count."""
        if self.config.on_error == "strict":
            raise LogFormatError(self.path, where, what)
        self.stats.bad[kind] += 1
        n = self.stats.bad[kind]
        if n <= _WARN_LIMIT:
            loc = f"{self.path}:{where}" if where is not None else str(self.path)
            more = " (further ones counted silently)" if n == _WARN_LIMIT else ""
            log.warning("%s: %s; skipped%s", loc, what, more)

    def info(self) -> LogInfo:
        """Iterate the log once and summarise it."""
        n, beams, t0, t1, has_odom = 0, set(), np.inf, -np.inf, False
        for s in self.scans():
            n += 1
            beams.add(s.n_beams)
            t0, t1 = min(t0, s.stamp), max(t1, s.stamp)
            has_odom = has_odom or s.odom is not None
        return LogInfo(path=str(self.path), format=self.format, scans=n, beams=sorted(beams),
                       duration_s=float(t1 - t0) if n else 0.0, has_odometry=has_odom,
                       has_poses=self.has_given_poses, skipped=self.stats.as_dict(),
                       extra={"start_stamp": float(t0) if n else None, **self.extra})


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

    def get(self, n: int, start: float | None = None, step: float | None = None) -> np.ndarray:
        """Angles of ``n`` beams; ``start``/``step`` are the log's own (None where it has none)."""
        key = (n, start, step)
        a = self._cache.get(key)
        if a is None:
            if self.mode == "spread":
                a = _spread(n, np.deg2rad(self.fov_deg))
            elif self.mode == "log" and start is not None:
                a = start + np.arange(n) * step
            else:
                a = carmen_angles(n, self.fov_deg)
            a = np.asarray(a, dtype=np.float64)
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
        """Release every waiting scan (end of log)."""
        out = [(item, self._at(q)) for q, item in self._pending]
        self._pending.clear()
        return out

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
