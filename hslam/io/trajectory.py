"""Trajectory files: TUM (``t x y z qx qy qz qw``) and KITTI (12 numbers a line).

Each format is a ``read_x`` / ``write_x`` pair on :class:`hslam.types.Trajectory`
(2D poses ``(x, y, theta)``). Writers embed the pose in the x-y plane (z = 0,
yaw-only rotation) so 3D tools such as ``evo`` read the files unchanged; readers
keep the yaw and drop the rest. Readers and writers take a path or an open text
stream (``io.StringIO`` works); writing to a path is atomic. Rows are kept in
file order, and stamps that go backwards are an error rather than silently
sorted away, since they usually mean two logs were concatenated. A malformed row
raises :class:`hslam.errors.FormatError` naming the file, line and what the
format requires; so do a binary file (not UTF-8, NUL bytes, a line over
``MAX_LINE``), a FIFO or device, and a file without any row.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..se2 import quaternion_from_yaw, yaw_from_quaternion
from ..types import Trajectory
from .atomic import atomic_open

TUM_COLUMNS = 8
KITTI_COLUMNS = 12
TUM_REQUIRES = "TUM rows are 8 numbers 't x y z qx qy qz qw'"
KITTI_REQUIRES = "KITTI rows are 12 numbers, the 3x4 row-major matrix [R|t]"


def stream_name(path_or_file) -> str:
    """The name to put in error messages: the path, the stream's ``name``, or ``<stream>``."""
    return str(getattr(path_or_file, "name", None) or ("<stream>" if hasattr(path_or_file, "read") else path_or_file))


MAX_LINE = 1 << 20  # characters of one row: a trajectory row is ~100; more is no text file


def check_text_file(path) -> None:
    """``FormatError`` unless ``path`` is a regular file: a FIFO would block the read, a device never end."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(2, "No such file or directory", str(path)) from None
    if stat.S_ISDIR(mode):
        raise FormatError(f"{path}: a folder, not a file")
    if not stat.S_ISREG(mode):
        raise FormatError(f"{path}: not a regular file (a FIFO or device?); give a text file")


@contextlib.contextmanager
def reading(path_or_file):
    """A text stream for reading: ``path_or_file`` itself if it is one, else the opened path
    (a regular file only)."""
    if hasattr(path_or_file, "read"):
        yield path_or_file
    else:
        check_text_file(path_or_file)
        with open(path_or_file, encoding="utf-8") as f:
            yield f


def text_lines(f, name: str):
    """``(line number, line)`` of text stream ``f``; ``FormatError`` for bytes that are no UTF-8
    text (a binary file) or a line longer than ``MAX_LINE``."""
    lineno = 0
    while True:
        try:
            line = f.readline(MAX_LINE + 1)
        except UnicodeDecodeError:
            raise FormatError(f"{name}:{lineno + 1}: not UTF-8 text (a binary file?)") from None
        if not line:
            return
        lineno += 1
        if len(line) > MAX_LINE:
            raise FormatError(f"{name}:{lineno}: a line longer than {MAX_LINE >> 20} MiB (not a text file?)")
        if "\0" in line:
            raise FormatError(f"{name}:{lineno}: NUL bytes (a binary file?)")
        yield lineno, line


@contextlib.contextmanager
def writing(path_or_file):
    """A text stream for writing: ``path_or_file`` itself, or an atomic file at the path."""
    if hasattr(path_or_file, "write"):
        yield path_or_file
    else:
        with atomic_open(Path(path_or_file), "w", encoding="utf-8") as f:
            yield f


def read_rows(path_or_file, ncols: int, requires: str) -> tuple[np.ndarray, np.ndarray]:
    """Numeric rows of a whitespace-separated file, skipping blank and ``#`` lines.

    Returns ``(rows (n, ncols), line_numbers (n,))``; any row with another
    number of fields or a non-finite number is a :class:`FormatError`.
    """
    name = stream_name(path_or_file)
    rows, lines = [], []
    with reading(path_or_file) as f:
        for lineno, line in text_lines(f, name):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = text.replace(",", " ").split()
            if len(fields) != ncols:
                raise FormatError(f"{name}:{lineno}: {len(fields)} fields; {requires}")
            try:
                values = [float(v) for v in fields]
            except ValueError:
                raise FormatError(f"{name}:{lineno}: not a number in {text[:60]!r}; {requires}") from None
            if not np.all(np.isfinite(values)):
                raise FormatError(f"{name}:{lineno}: non-finite value; {requires}")
            rows.append(values)
            lines.append(lineno)
    return np.array(rows, dtype=float).reshape(-1, ncols), np.array(lines, dtype=int)


def check_stamps(name: str, stamps: np.ndarray, lines: np.ndarray) -> None:
    """Raise :class:`FormatError` at the first stamp smaller than its predecessor."""
    back = np.flatnonzero(np.diff(stamps) < 0)
    if back.size:
        i = back[0] + 1
        raise FormatError(f"{name}:{lines[i]}: stamp {stamps[i]:.6f} is before the previous "
                          f"{stamps[i - 1]:.6f}; stamps must be non-decreasing (rows are not re-sorted)")


def read_tum(path_or_file) -> Trajectory:
    """Read a TUM trajectory; keeps x, y and the yaw of the quaternion."""
    rows, lines = read_rows(path_or_file, TUM_COLUMNS, TUM_REQUIRES)
    check_stamps(stream_name(path_or_file), rows[:, 0], lines)
    theta = yaw_from_quaternion(rows[:, 4], rows[:, 5], rows[:, 6], rows[:, 7])
    return Trajectory(stamps=rows[:, 0].copy(), poses=np.column_stack([rows[:, 1], rows[:, 2], theta]))


def _tum_row(t, x, y, qx, qy, qz, qw) -> str:
    """One TUM row: the stamp ``%.6f``, z = 0, the rest ``%.9g``."""
    return f"{t:.6f} {x:.9g} {y:.9g} 0 {qx:.9g} {qy:.9g} {qz:.9g} {qw:.9g}\n"


def write_tum(path_or_file, traj: Trajectory) -> None:
    """Write ``traj`` as TUM rows: stamps ``%.6f``, z = 0 and a yaw-only quaternion."""
    qx, qy, qz, qw = quaternion_from_yaw(traj.poses[:, 2])
    with writing(path_or_file) as f:
        for t, (x, y, _), a, b, c, d in zip(traj.stamps, traj.poses, qx, qy, qz, qw):
            f.write(_tum_row(t, x, y, a, b, c, d))


class TumWriter:
    """TUM rows written one pose at a time to text stream ``f`` (the simulator streams its truth),
    in :func:`write_tum`'s row format."""

    def __init__(self, f):
        self.f = f

    def write(self, stamp: float, pose) -> None:
        x, y, th = pose
        self.f.write(_tum_row(stamp, x, y, *(float(q) for q in quaternion_from_yaw(th))))


def read_stamps(path_or_file) -> np.ndarray:
    """One stamp a line (KITTI's ``times.txt``), non-decreasing."""
    rows, lines = read_rows(path_or_file, 1, "a stamps file has one number a line")
    check_stamps(stream_name(path_or_file), rows[:, 0], lines)
    return rows[:, 0].copy()


def read_kitti(path_or_file, stamps=None) -> Trajectory:
    """Read a KITTI pose file: ``theta = atan2(R10, R00)``, position ``(t0, t1)``.

    KITTI has no stamps: pass ``stamps`` (a stamps file or an array of one stamp
    per row); without it the stamps are the row indices 0, 1, 2, ...
    """
    rows, _ = read_rows(path_or_file, KITTI_COLUMNS, KITTI_REQUIRES)
    poses = np.column_stack([rows[:, 3], rows[:, 7], np.arctan2(rows[:, 4], rows[:, 0])])
    if stamps is None:
        t = np.arange(len(rows), dtype=float)
    elif isinstance(stamps, np.ndarray):
        t = np.asarray(stamps, dtype=float)
    else:
        t = read_stamps(stamps)
    if t.shape != (len(rows),):
        raise FormatError(f"{stream_name(path_or_file)}: {len(rows)} poses but {t.size} stamps; "
                          "a KITTI stamps file needs one stamp per pose")
    return Trajectory(stamps=t, poses=poses)


def write_kitti(path_or_file, traj) -> None:
    """Write poses (a :class:`Trajectory` or an ``(n, 3)`` array) as KITTI ``[R|t]`` rows, z = 0."""
    poses = traj.poses if isinstance(traj, Trajectory) else np.asarray(traj, dtype=float).reshape(-1, 3)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    with writing(path_or_file) as f:
        for (x, y, _), ci, si in zip(poses, c, s):
            m = (ci, -si, 0.0, x, si, ci, 0.0, y, 0.0, 0.0, 1.0, 0.0)
            f.write(" ".join(f"{v:.9g}" for v in m) + "\n")


def trajectory_format(path) -> str:
    """``"tum"`` or ``"kitti"``, by the column count of the file's first data row."""
    name = str(path)
    with reading(path) as f:
        first = next((ln for _, ln in text_lines(f, name) if ln.strip() and not ln.lstrip().startswith("#")), None)
    if first is None:
        raise FormatError(f"{name}: no poses (the file is empty or only comments)")
    ncols = len(first.replace(",", " ").split())
    if ncols == TUM_COLUMNS:
        return "tum"
    if ncols == KITTI_COLUMNS:
        return "kitti"
    raise FormatError(f"{name}: first row has {ncols} fields; a trajectory is TUM (8 numbers "
                      "'t x y z qx qy qz qw') or KITTI (12 numbers [R|t])")


def read_trajectory(path, stamps=None) -> Trajectory:
    """Read a TUM or KITTI file (:func:`trajectory_format`); KITTI's stamps are ``stamps`` or its row indices."""
    return read_tum(path) if trajectory_format(path) == "tum" else read_kitti(path, stamps=stamps)
