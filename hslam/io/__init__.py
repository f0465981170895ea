"""Log readers: one per format, registered in ``READERS``; ``open_log`` picks one.

Every reader streams: ``LogReader.scans()`` yields ``hslam.types.Scan`` one by
one and never loads the log whole.

Bad logs. ``reader.on_error: skip`` (the default) warns ``FILE:LINE: what`` (or
``FILE:message N``) for the first five of each kind, counts them in
``reader.stats`` (``hslam info`` shows them under ``skipped``) and goes on;
``strict`` raises ``LogFormatError`` at the first *bad* record (``hslam``
prints ``hslam: error: FILE:LINE: what``, exit 2). *Notes* warn in both modes.
Fatal cases exit 2 in both modes, and ``hslam run`` then writes nothing.

===================================  ===================================================
case                                 behaviour
===================================  ===================================================
empty file, random bytes, directory  fatal: "empty file" / "unknown log format"
  without metadata.yaml
FIFO, device (/dev/zero), socket     fatal: "a FIFO (named pipe), not a log file", refused
                                       before anything opens it
no usable laser record at all        fatal: "no FLASER/... laser messages (record types
  (incl. all scans empty or bad)       found: ..., N bad ...)"
cut bag, bag without LaserScan       fatal: "cannot open bag" (hint: rosbag reindex) /
                                       "no sensor_msgs/LaserScan topic; topics present"
truncated or malformed record        bad: skipped ("... (the last line is cut ...)")
non-numeric field, NaN/inf odometry  bad: skipped (ODOM records, scans, bag odometry)
  pose, stamp or PARAM offset
garbage line (no record type word)   skipped and warned, counted as "garbage line"
unknown record type                  skipped silently, counted under its name
NaN, -inf, negative, zero ranges     kept; ``hslam.preprocess`` drops those readings
+inf or >= range_max ranges          kept; no-return misses (free space, no hit)
readings piling up at one value      warning: read as no-returns (``hslam.io.no_return``;
  below range_max (a logger's           ``reader.detect_no_return``)
  no-return marker)
empty scan (n = 0)                   bad: skipped
beam count changes mid-log           note: kept (angles per count)
stamps slightly out of order         note: up to ``REORDER_SCANS`` scans re-sorted
a scan written twice (same stamp,    note: the copy skipped (nothing is lost)
  readings and odometry)
repeated stamp, stamp behind scans   bad: skipped
  already yielded
stamp ahead of the 8 scans after it  bad: skipped (a single forward spike)
odometry jump (step over ``JUMP_M``  bad: bridged -- the step is the previous step
  + ``JUMP_SPEED``*dt or ``JUMP_RAD``   scaled to dt (constant velocity) and all later
  + ``JUMP_TURN_RATE``*dt)              odometry is shifted to continue from there
pause over ``GAP_S`` and 20 periods   note: kept; odometry covers the gap
scans after the odometry ends        note: they get the last odometry
cut gzip stream                      bad: the scans before the cut are read, "the rest
                                       of the log is lost"
corrupt bag message                  bad: skipped (a cut chunk ends the log)
===================================  ===================================================

The limits (``JUMP_*``, ``REORDER_SCANS``, ``GAP_*``) live in ``hslam.io.base``.
"""

from __future__ import annotations

import dataclasses
import gzip
import importlib
import logging
import os
import stat
import zlib
from pathlib import Path

from ..errors import LogFormatError
from .base import LogReader, ReadStats
from .reader_config import ReaderConfig

log = logging.getLogger(__name__)

# Format name -> "module:class" (imported on use, so rosbags loads only for bags).
READERS = {
    "carmen": "hslam.io.carmen:CarmenReader",
    "rosbag": "hslam.io.rosbag:BagReader",
}

_GZIP_MAGIC = b"\x1f\x8b"
_ROS1_MAGIC = b"#ROSBAG V2.0"
_ROS2_MAGICS = (b"SQLite format 3\x00", b"\x89MCAP")
_SNIFF_BYTES = 8192

# Record types that mark a CARMEN log (the first word of a line).
CARMEN_TYPES = frozenset(
    "FLASER RLASER LASER3 LASER4 ROBOTLASER0 ROBOTLASER1 ROBOTLASER2 RAWLASER1 RAWLASER2 RAWLASER3 "
    "RAWLASER4 ODOM PARAM SYNC NEFF TRUEPOS POSITIONLASER GPS-RMC GPS-GGA SONAR BUMPER".split())

__all__ = ["READERS", "LogReader", "ReadStats", "ReaderConfig", "check_regular", "guess_format", "open_log"]


def _looks_like_carmen(head: bytes) -> bool:
    """ASCII text in which some of the first lines start with a CARMEN record type."""
    try:
        text = head.decode("ascii")
    except UnicodeDecodeError:
        return False
    lines = [ln for ln in text.splitlines()[:-1] or text.splitlines() if ln.strip()]
    words = [ln.split()[0] for ln in lines if not ln.lstrip().startswith("#")]
    return any(w in CARMEN_TYPES for w in words[:50])


def _gunzip_head(path: Path) -> bytes:
    with gzip.open(path, "rb") as f:
        try:
            return f.read(_SNIFF_BYTES)
        except (EOFError, OSError, zlib.error) as e:
            raise LogFormatError(path, None, f"gzip stream is cut or corrupt ({e})") from None


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def check_regular(path) -> None:
    """``LogFormatError`` unless ``path`` is a regular file or a folder (symlinks followed).
    A FIFO would block the first read until some writer comes, ``/dev/zero`` never ends:
    refused before anything opens them."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(2, "No such file or directory", str(path)) from None
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise LogFormatError(path, None, f"{_file_kind(mode)}, not a log file; hslam reads regular files "
                                         "(or a ROS2 bag folder) only")


def guess_format(path) -> str:
    """The reader name for ``path`` from its content (not its name, except ROS2 storage files)."""
    path = Path(path)
    check_regular(path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag"
        raise LogFormatError(path, None, "a directory that is no ROS2 bag (no metadata.yaml)")
    with open(path, "rb") as f:
        head = f.read(_SNIFF_BYTES)
    if not head:
        raise LogFormatError(path, None, "empty file")
    if head.startswith(_ROS1_MAGIC) or head.startswith(_ROS2_MAGICS) or path.suffix in (".db3", ".mcap"):
        return "rosbag"
    if head.startswith(_GZIP_MAGIC):
        head = _gunzip_head(path)
        if not head:
            raise LogFormatError(path, None, "empty gzip file")
    if _looks_like_carmen(head):
        return "carmen"
    raise LogFormatError(path, None, "unknown log format (expected CARMEN text, maybe gzipped, "
                                     "a ROS1 .bag or a ROS2 bag directory/.db3/.mcap)")


_FORMAT_NAMES = {"carmen": "CARMEN text log", "rosbag": "ROS bag"}


def _forced(path: Path, name: str) -> str:
    """A format the user named (``--format``, ``reader.format``) that the content plainly is not is refused:
    the reader's own error would mislead (a text log read as a bag was told to run ``rosbag reindex``, a
    bag read as CARMEN listed its binary fragments as record types). Content that fits no format is
    left to the named reader."""
    try:
        sniffed = guess_format(path)
    except LogFormatError:
        return name
    if sniffed != name:
        raise LogFormatError(path, None, f"format {name} was asked for (--format / reader.format), but the file is "
                                         f"a {_FORMAT_NAMES[sniffed]}: give --format auto (or {sniffed})")
    return name


def open_log(path, config: ReaderConfig | None = None) -> LogReader:
    """Open ``path`` with the reader ``config.format`` names, or the one its content suggests."""
    config = config or ReaderConfig()
    path = Path(path)
    check_regular(path)
    name = guess_format(path) if config.format == "auto" else _forced(path, config.format)
    module, cls = READERS[name].split(":")
    make = getattr(importlib.import_module(module), cls)
    if not config.detect_no_return:
        return make(path, config)
    from .no_return import probe
    spike = probe(make(path, config), config.no_return_probe_s)
    if spike is None:
        return make(path, dataclasses.replace(config, detect_no_return=False))
    log.warning("%s: %s; read as no-returns (reader.no_return_range %.2f; reader.detect_no_return: false "
                "reads them as returns)", path, spike.describe(config.no_return_probe_s), spike.start)
    reader = make(path, dataclasses.replace(config, no_return_range=spike.start, detect_no_return=False))
    reader.no_return_found = spike.start
    return reader
