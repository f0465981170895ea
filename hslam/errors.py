"""The package's exceptions. The CLI turns every ``HslamError`` into one line."""

from __future__ import annotations


class HslamError(Exception):
    """Base class of every error hslam raises on purpose."""


class ConfigError(HslamError):
    """A config file or option is invalid (unknown key, wrong type or value)."""


class LogFormatError(HslamError):
    """A log record is malformed. Names the file, the line or message, and what is wrong."""

    def __init__(self, path, where, what: str):
        self.path = str(path)
        self.where = where
        self.what = what
        loc = f"{self.path}:{where}" if where is not None else self.path
        super().__init__(f"{loc}: {what}")


class FormatError(HslamError):
    """A non-log file (trajectory, relations, map, g2o) is malformed."""
