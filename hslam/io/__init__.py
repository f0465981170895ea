"""Log readers: one per format, registered in ``READERS``; ``open_log`` picks one.

Every reader streams: ``LogReader.scans()`` yields ``hslam.types.Scan`` one by
one and never loads the log whole.
"""

from __future__ import annotations

import gzip
import importlib
import zlib
from pathlib import Path

from ..errors import LogFormatError
from .base import LogReader, ReadStats
from .reader_config import ReaderConfig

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

__all__ = ["READERS", "LogReader", "ReadStats", "ReaderConfig", "guess_format", "open_log"]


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


def guess_format(path) -> str:
    """The reader name for ``path`` from its content (not its name, except ROS2 storage files)."""
    path = Path(path)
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


def open_log(path, config: ReaderConfig | None = None) -> LogReader:
    """Open ``path`` with the reader ``config.format`` names, or the one its content suggests."""
    config = config or ReaderConfig()
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    name = guess_format(path) if config.format == "auto" else config.format
    module, cls = READERS[name].split(":")
    return getattr(importlib.import_module(module), cls)(path, config)
