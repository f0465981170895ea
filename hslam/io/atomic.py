"""Atomic file writes: write to a temporary file beside the target, then rename.

A crash leaves either the old file or none, never a half-written one that
looks complete. :class:`FolderLock` keeps a second run out of a folder a run
is writing into.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import stat
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", **kwargs):
    """Open ``path`` for writing through a temporary file renamed into place on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def json_safe(value):
    """``value`` with every non-finite float (NaN, inf) replaced by None: JSON has no NaN, and a strict
    parser refuses the bare ``NaN`` that :func:`json.dumps` writes by default."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return None if isinstance(value, float) and not math.isfinite(value) else value


def atomic_write_json(path, value, **dumps_kwargs) -> None:
    """:func:`atomic_write_text` of ``value`` as strict JSON (:func:`json_safe`), newline-terminated."""
    atomic_write_text(path, json.dumps(json_safe(value), allow_nan=False, **dumps_kwargs) + "\n")


def remove_files(folder, names, keep=()) -> list[str]:
    """Remove ``FOLDER/NAME`` for each of ``names`` (files and symlinks: a folder there stays) and the
    temporary ``.NAME.XXXX.tmp`` files interrupted :func:`atomic_open` calls left; the paths in ``keep``
    stay. Returns the names removed. (``--overwrite``: an earlier run's outputs, by name.)"""
    import glob

    folder = Path(folder)
    kept = {Path(p).resolve() for p in keep}
    temps = [p for name in names for p in sorted(folder.glob(f".{glob.escape(name)}.*.tmp"))]
    removed = []
    for path in [folder / name for name in names] + temps:
        if (path.is_file() or path.is_symlink()) and path.resolve() not in kept:
            path.unlink()
            removed.append(path.name)
    return removed


def _default_mode() -> int:
    """The mode a plain ``open()`` would give a new file (0666 minus the umask), not mkstemp's 0600.
    Read once at import: reading the umask means setting it, which is not thread-safe."""
    umask = os.umask(0)
    os.umask(umask)
    return (stat.S_IRUSR | stat.S_IWUSR | stat.S_IRGRP | stat.S_IWGRP | stat.S_IROTH | stat.S_IWOTH) & ~umask


_MODE = _default_mode()


# -- an output folder held by one run ----------------------------------------------------------

LOCK_NAME = ".lock"              # flock'ed for the whole run, removed at its end
INCOMPLETE_NAME = ".incomplete"  # written first, removed as the very last step


def _holder(path: Path) -> str:
    try:
        pid = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        return ""
    return f" (pid {pid})" if pid.isdigit() else ""


class FolderLock:
    """An exclusive ``fcntl.flock`` on ``FOLDER/.lock`` for as long as a run writes into ``FOLDER``.

    ``acquire()`` creates the folder (and so checks it is writable before any
    work) and raises ``HslamError`` in one line when it cannot be written or
    another run holds it. ``release()`` removes the lock file. A killed run's
    lock file is stale: the kernel dropped its lock, the next run takes it.
    """

    def __init__(self, folder, what: str = "-o"):
        self.folder, self.what = Path(folder), what
        self.path = self.folder / LOCK_NAME
        self.fd: int | None = None

    def _fail(self, e: OSError):
        from ..errors import HslamError

        raise HslamError(f"{self.what} {self.folder}: cannot write there ({e.strerror or e})") from None

    def acquire(self) -> "FolderLock":
        import fcntl

        from ..errors import HslamError

        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            self._fail(e)
        for _ in range(10):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, _MODE)
            except OSError as e:
                self._fail(e)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise HslamError(f"{self.what} {self.folder}: another hslam run is writing into this folder"
                                 f"{_holder(self.path)}; wait for it to end or choose another folder") from None
            except OSError as e:
                os.close(fd)
                self._fail(e)
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder removed the file as we opened it: lock the new one
                os.close(fd)
                continue
            try:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode("ascii"))
            except OSError as e:
                os.close(fd)
                self._fail(e)
            self.fd = fd
            return self
        raise HslamError(f"{self.what} {self.folder}: cannot take {self.path} (other runs keep replacing it)")

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)  # while still held: a run opening it now sees another inode and retries
        os.close(self.fd)
        self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


_HELD: set[Path] = set()  # output folders this process holds (held_output)


def held_here(folder) -> bool:
    """Whether this process holds ``folder`` (inside :func:`held_output`)."""
    return Path(folder).resolve() in _HELD


@contextlib.contextmanager
def held_output(out, command: str = "hslam run"):
    """Hold the output folder ``out`` for one command: ``out/.lock`` (:class:`FolderLock`) throughout and
    ``out/.incomplete`` from the start until the block ends without an error, so partial outputs never
    look complete. Yields ``started()``, to call once the first output is written: a block that fails
    before it leaves ``out`` as it found it. Reentrant: a block inside another for the same folder
    (``hslam demo`` -> ``run_job``) leaves both files to the outer one."""
    import time

    from ..errors import HslamError

    out = Path(out)
    key = out.resolve()
    if key in _HELD:
        yield lambda: None
        return
    created = not out.exists()
    marker = out / INCOMPLETE_NAME
    had_marker = marker.exists()
    with FolderLock(out):  # creates out: a folder that cannot be written fails here, before any work
        _HELD.add(key)
        try:
            try:
                atomic_write_text(marker, f"{command} in progress (pid {os.getpid()}, started "
                                          f"{time.strftime('%Y-%m-%d %H:%M:%S')}): the outputs in this folder are "
                                          "incomplete while this file exists\n")
            except OSError as e:
                raise HslamError(f"-o {out}: cannot write there ({e.strerror or e})") from None
            state = {"writing": False}
            try:
                yield lambda: state.update(writing=True)
            except BaseException:
                if not state["writing"] and not had_marker:  # nothing written: leave no trace
                    with contextlib.suppress(OSError):
                        marker.unlink()
                        if created:
                            (out / LOCK_NAME).unlink(missing_ok=True)
                            out.rmdir()
                raise
            try:
                marker.unlink()  # the very last step: from now on the folder is complete
            except OSError as e:
                raise HslamError(f"-o {out}: cannot remove {marker} ({e.strerror or e}); {command} finished") from None
        finally:
            _HELD.discard(key)


def check_unlocked(folder, what: str = "-o") -> None:
    """``HslamError`` when another run holds ``FOLDER/.lock`` (for a clear error before other checks)."""
    import fcntl

    from ..errors import HslamError

    if held_here(folder):
        return  # this process holds it (hslam demo around its run)
    path = Path(folder) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return  # no lock file (or unreadable: acquire() will tell)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        raise HslamError(f"{what} {folder}: another hslam run is writing into this folder{_holder(path)}; "
                         "wait for it to end or choose another folder") from None
    except OSError:
        return
    finally:
        os.close(fd)
