"""Progress bars over a log, with a total and an ETA where the log tells one cheaply.

* a bag (ROS1 or ROS2) knows its message count: the bar counts scans out of
  the LaserScan topic's message count (read from the bag's index, well under
  a second even for the Freiburg bags);
* a CARMEN text log (plain or gzip) does not: counting its scans means reading
  it whole, so the bar counts the *bytes of the file read* (the compressed
  bytes of a .gz) out of the file size, with the scans so far beside it. The
  readers stream and expose no offset, so the position is the file
  descriptor's own (``/proc/self/fdinfo``, Linux); elsewhere the bar counts
  scans with no total.

A bar is drawn only when stderr is a terminal; ``update(n)`` takes the scans
done since the last call, as ``Pipeline.run(progress=...)`` passes them.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

_POLL_S = 0.2  # how often the file position is read (it costs a few system calls)


def scan_total(path, reader_config) -> int | None:
    """The number of LaserScan messages of a bag, from its index; None for other logs or on any problem."""
    try:
        from ..io import guess_format

        fmt = reader_config.format if reader_config.format != "auto" else guess_format(path)
        if fmt != "rosbag":
            return None
        from ..io.rosbag import SCAN_TYPES, _open_anyreader

        reader = _open_anyreader(Path(path))
        reader.open()
        try:
            scans = [c for c in reader.connections if c.msgtype in SCAN_TYPES]
            topics = {c.topic for c in scans}
            topic = reader_config.scan_topic or (next(iter(topics)) if len(topics) == 1 else None)
            n = sum(c.msgcount for c in scans if c.topic == topic)
            return n or None
        finally:
            reader.close()
    except Exception:  # the reader reports a bad log itself, with a clear message
        return None


def file_position(path) -> int | None:
    """The largest read offset of the descriptors this process holds open on ``path``, or None."""
    target = os.path.realpath(path)
    best = None
    try:
        fds = os.listdir("/proc/self/fd")
    except OSError:
        return None
    for fd in fds:
        try:
            if os.readlink(f"/proc/self/fd/{fd}") != target:
                continue
            with open(f"/proc/self/fdinfo/{fd}", encoding="ascii") as f:
                for line in f:
                    if line.startswith("pos:"):
                        best = max(best or 0, int(line.split()[1]))
                        break
        except (OSError, ValueError):
            continue
    return best


def _fd_positions_readable() -> bool:
    return os.path.isdir("/proc/self/fdinfo")


class LogProgress:
    """A tqdm bar over the scans of one log (see the module doc); a no-op when ``enabled`` is false."""

    def __init__(self, path, reader_config, desc: str | None = None, enabled: bool = True, file=None):
        self.path = Path(path)
        self.scans = 0
        self.bar = None
        self._next_poll = 0.0
        self._bytes = False
        self._logging = None
        if not enabled:
            return
        from tqdm import tqdm
        from tqdm.contrib.logging import logging_redirect_tqdm

        file = file or sys.stderr
        desc = desc or self.path.name
        total = scan_total(self.path, reader_config)
        if total is None and self.path.is_file() and _fd_positions_readable():
            self._bytes = True
            self.bar = tqdm(total=self.path.stat().st_size, unit="B", unit_scale=True, unit_divisor=1024,
                            desc=desc, file=file, dynamic_ncols=True)
        else:
            self.bar = tqdm(total=total, unit="scan", desc=desc, file=file, dynamic_ncols=True)
        self._logging = logging_redirect_tqdm()  # reader warnings print above the bar, not through it
        self._logging.__enter__()

    def update(self, n: int = 1) -> None:
        if self.bar is None:
            return
        self.scans += n
        if not self._bytes:
            self.bar.update(n)
            return
        now = time.monotonic()
        if now < self._next_poll:
            return
        self._next_poll = now + _POLL_S
        pos = file_position(self.path)
        if pos is not None and pos > self.bar.n:
            self.bar.update(min(pos, self.bar.total) - self.bar.n)
        self.bar.set_postfix_str(f"{self.scans} scans", refresh=False)

    def close(self) -> None:
        if self.bar is None:
            return
        if self._bytes:  # the whole file was read
            self.bar.update(self.bar.total - self.bar.n)
            self.bar.set_postfix_str(f"{self.scans} scans", refresh=False)
        self._end()

    def _end(self) -> None:
        self.bar.close()
        self.bar = None
        if self._logging is not None:
            self._logging.__exit__(None, None, None)
            self._logging = None

    def stage(self, text: str) -> None:
        """The scans are done and ``text`` (e.g. "writing outputs") is under way: the bar is filled (a bag's
        index may count messages the run never yields as scans) and says so."""
        if self.bar is None:
            return
        if self.bar.total is not None and self.bar.n < self.bar.total:
            self.bar.update(self.bar.total - self.bar.n)
        self.bar.set_postfix_str(f"{self.scans} scans, {text}" if self._bytes else text)

    @property
    def stage_callback(self):
        """``stage`` when a bar is drawn, else None."""
        return self.stage if self.bar is not None else None

    @property
    def callback(self):
        """``update`` when a bar is drawn, else None (so callers skip the call)."""
        return self.update if self.bar is not None else None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        # On an error, leave the bar where it stopped instead of filling it.
        if exc[0] is not None and self.bar is not None:
            self._end()
        self.close()


def wanted(quiet: bool = False, config_progress: bool = True) -> bool:
    """Whether to draw a bar: not asked to be quiet, enabled in the config, and stderr a terminal."""
    return not quiet and config_progress and sys.stderr.isatty()
