"""Checkpoints as data only: a run's state as numpy arrays and JSON scalars, never a pickle.

A checkpoint in ``DIR`` is two files:

* ``state-NNNNNNN.npz`` (``NNNNNNN`` = scans done): every array of the state, each
  stored under its dotted path (``local.submap.grid.logodds``), read with
  ``allow_pickle=False``, so an object array is refused instead of unpickled;
* ``state.json``: the format version, the scan count, the name of that npz and
  the state's scalars (numbers, flags, strings, nulls) in the same tree.

Each is written to a temporary file and renamed into place, the npz first and
``state.json`` last: a kill at any moment leaves the previous checkpoint or the
new one whole. The stateful objects (``LocalSLAM``, ``SubmapEKF``,
``SubmapStore``, ``LoopCloser``, the odometry sources) turn themselves into such
a tree with ``to_state()`` and take it back with ``restore(Fields)``, which
checks every value's type, shape, dtype and finiteness: a malformed or
truncated checkpoint is one :class:`CheckpointError` naming the file and key.
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from pathlib import Path

import numpy as np

from ..errors import HslamError

FORMAT = "hslam-checkpoint"
VERSION = 7
STATE_JSON = "state.json"
OLD_PICKLE = "state.pkl"  # what hslam wrote before version 2: never opened
_NPZ = re.compile(r"state-(\d{7,})\.npz")


class CheckpointError(HslamError):
    """A checkpoint that is not one hslam can resume from."""


def npz_name(scans: int) -> str:
    return f"state-{scans:07d}.npz"


# --- writing ------------------------------------------------------------------------------

def _split(tree, prefix: str, arrays: dict):
    """The tree with its arrays taken out into ``arrays`` (by dotted path)."""
    if isinstance(tree, dict):
        return {str(k): _split(v, f"{prefix}{k}.", arrays) for k, v in tree.items()}
    if isinstance(tree, np.ndarray):
        if tree.dtype == object:
            raise TypeError(f"{prefix[:-1]}: an object array cannot go into a checkpoint")
        arrays[prefix[:-1]] = tree
        return {"$array": prefix[:-1]}
    if isinstance(tree, (list, tuple)):
        return [_split(v, f"{prefix}{i}.", arrays) for i, v in enumerate(tree)]
    if isinstance(tree, (np.integer, np.floating, np.bool_)):
        return tree.item()
    if tree is None or isinstance(tree, (bool, int, float, str)):
        return tree
    raise TypeError(f"{prefix[:-1]}: {type(tree).__name__} cannot go into a checkpoint")


def write(directory: Path, state: dict, scans: int) -> None:
    """Write ``state`` (a tree of dicts, lists, arrays and scalars) as the checkpoint in ``directory``."""
    from ..io.atomic import atomic_open, atomic_write_text

    directory = Path(directory)
    arrays: dict[str, np.ndarray] = {}
    tree = _split(state, "", arrays)
    name = npz_name(scans)
    with atomic_open(directory / name, "wb") as f:
        np.savez(f, **arrays)
    head = {"format": FORMAT, "version": VERSION, "scans": scans, "arrays": name, "state": tree}
    atomic_write_text(directory / STATE_JSON, json.dumps(head, allow_nan=True))
    for old in directory.glob("state-*.npz"):  # the previous checkpoint's arrays
        if old.name != name and _NPZ.fullmatch(old.name):
            old.unlink(missing_ok=True)


_SUBMAP = re.compile(r"\d{5,}\.npz")
_TMP = re.compile(r"\.(state\.json|state-\d{7,}\.npz|job\.json|\d{5,}\.npz)\..+\.tmp")  # atomic_open's


def written_files(directory: Path) -> list[Path]:
    """The files hslam writes into a checkpoint folder ``directory``: the state, ``job.json``, the
    spilled submaps and the temporary files of interrupted atomic writes (whatever else is there is not hslam's)."""
    directory = Path(directory)
    mine = lambda p, *names: p.is_file() and (p.name in names or _NPZ.fullmatch(p.name)  # noqa: E731
                                              or _TMP.fullmatch(p.name))
    out = [p for p in sorted(directory.glob("*")) if mine(p, STATE_JSON, OLD_PICKLE, "job.json")]
    submaps = directory / "submaps"
    if submaps.is_dir() and not submaps.is_symlink():
        out += [p for p in sorted(submaps.glob("*")) if p.is_file() and (_SUBMAP.fullmatch(p.name) or _TMP.fullmatch(p.name))]
    return out


def remove(directory: Path) -> list[Path]:
    """Remove what hslam wrote into the checkpoint folder ``directory``, and the folder (and its
    ``submaps/``) once empty: a user's file in it stays, and so does the folder holding it."""
    directory = Path(directory)
    if not directory.is_dir() or directory.is_symlink():
        return []
    files = written_files(directory)
    for p in files:
        p.unlink(missing_ok=True)
    for d in (directory / "submaps", directory):
        if d.is_dir() and not d.is_symlink() and not any(d.iterdir()):
            d.rmdir()
    return files


# --- reading ------------------------------------------------------------------------------

def read(directory: Path) -> tuple[int, "Fields"]:
    """The scan count and the state of the checkpoint in ``directory``, or one :class:`CheckpointError`."""
    directory = Path(directory)
    path = directory / STATE_JSON
    if not path.exists():
        if (directory / OLD_PICKLE).exists():
            raise CheckpointError(f"{directory / OLD_PICKLE}: checkpoint written by an older hslam (a pickle, "
                                  "which is never loaded); rerun without --resume")
        raise CheckpointError(f"{path}: no checkpoint to resume from")
    try:
        if path.stat().st_size > 256 << 20:
            raise CheckpointError(f"{path}: larger than 256 MiB: not an hslam checkpoint")
        head = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(e).__name__}: {str(e)[:100]})") from None
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an hslam checkpoint")
    if head.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {str(head.get('version'))[:20]}, this hslam "
                              f"reads version {VERSION}; rerun without --resume")
    scans, name = head.get("scans"), head.get("arrays")
    if not (isinstance(scans, int) and not isinstance(scans, bool) and scans > 0):
        raise CheckpointError(f"{path}: 'scans' is not a positive integer")
    if not isinstance(name, str) or _NPZ.fullmatch(name) is None or int(_NPZ.fullmatch(name)[1]) != scans:
        raise CheckpointError(f"{path}: 'arrays' does not name this checkpoint's {npz_name(scans)}")
    arrays = _load_arrays(directory / name)
    tree = _join(head.get("state"), arrays, directory / name)
    if not isinstance(tree, dict):
        raise CheckpointError(f"{path}: 'state' is not an object")
    return scans, Fields(tree, path)


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError("not an npz archive")
        with z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing (the checkpoint's arrays)") from None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zipfile.LargeZipFile) as e:
        if "pickle" in str(e) or "Object arrays" in str(e):
            raise CheckpointError(f"{path}: holds pickled data (a pickle or an object array), which no hslam "
                                  "checkpoint does; refused unread") from None
        raise CheckpointError(f"{path}: unreadable checkpoint arrays ({str(e)[:80]})") from None


def _join(tree, arrays: dict, path: Path, depth: int = 0):
    if depth > 50:
        raise CheckpointError(f"{path}: the state is nested deeper than 50 levels")
    if isinstance(tree, dict):
        if set(tree) == {"$array"}:
            key = tree["$array"]
            if not isinstance(key, str) or key not in arrays:
                raise CheckpointError(f"{path}: no array {str(key)[:80]!r} in it")
            return arrays[key]
        return {k: _join(v, arrays, path, depth + 1) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_join(v, arrays, path, depth + 1) for v in tree]
    return tree


class Fields:
    """Checked access to one object of a checkpoint's state; every failure names the key."""

    def __init__(self, data: dict, path: Path, where: str = ""):
        self._data, self.path, self.where = data, path, where

    def _fail(self, key, what: str):
        raise CheckpointError(f"{self.path}: {self.where}{key}: {what}")

    def _get(self, key):
        if key not in self._data:
            self._fail(key, "missing")
        return self._data[key]

    def has(self, key) -> bool:
        return self._data.get(key) is not None

    def section(self, key) -> "Fields":
        v = self._get(key)
        if not isinstance(v, dict):
            self._fail(key, "not an object")
        return Fields(v, self.path, f"{self.where}{key}.")

    def array(self, key, dtype, shape: tuple, finite: bool = True) -> np.ndarray:
        """The array under ``key`` with ``dtype`` and ``shape`` (``None`` = any length there)."""
        a = self._get(key)
        if not isinstance(a, np.ndarray):
            self._fail(key, "not an array")
        if a.dtype != np.dtype(dtype):
            self._fail(key, f"dtype {a.dtype}, expected {np.dtype(dtype)}")
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
            self._fail(key, f"shape {a.shape}, expected {want}")
        if finite and a.dtype.kind == "f" and not np.isfinite(a).all():
            self._fail(key, "holds NaN or infinite values")
        return a.copy()

    def optional_array(self, key, dtype, shape: tuple, finite: bool = True) -> np.ndarray | None:
        return self.array(key, dtype, shape, finite) if self.has(key) else None

    def number(self, key, finite: bool = True, optional: bool = False) -> float | None:
        v = self._get(key)
        if v is None and optional:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self._fail(key, f"not a number ({str(v)[:40]})")
        if finite and not math.isfinite(v):
            self._fail(key, f"not finite ({v})")
        return float(v)

    def integer(self, key, low: int = 0) -> int:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            self._fail(key, f"not an integer >= {low} ({str(v)[:40]})")
        return v

    def flag(self, key) -> bool:
        v = self._get(key)
        if not isinstance(v, bool):
            self._fail(key, f"not true or false ({str(v)[:40]})")
        return v

    def text(self, key, choices=None) -> str:
        v = self._get(key)
        if not isinstance(v, str) or (choices is not None and v not in choices):
            self._fail(key, f"not one of {sorted(choices)}" if choices else "not a string")
        return v

    def texts(self, key, n: int) -> list[str]:
        v = self._get(key)
        if not isinstance(v, list) or len(v) != n or not all(isinstance(s, str) for s in v):
            self._fail(key, f"not a list of {n} strings")
        return list(v)

    def check(self, ok: bool, key, what: str) -> None:
        """Fail with ``what`` about ``key`` unless ``ok`` (a consistency check across keys)."""
        if not ok:
            self._fail(key, what)


class Checkpoints:
    """Where a run checkpoints: the sink :class:`hslam.pipeline.Pipeline` hands its state to.

    Every ``every`` scans the state goes to ``directory`` (:func:`write`); the finished
    submaps are written once, into ``directory/submaps`` (:attr:`submap_dir`).
    """

    def __init__(self, directory: Path, every: int):
        if every <= 0:
            raise ValueError(f"checkpoint every must be positive, got {every}")
        self.directory, self.every = Path(directory), int(every)

    @property
    def submap_dir(self) -> Path:
        return self.directory / "submaps"

    def write(self, state: dict, scans: int) -> None:
        write(self.directory, state, scans)

    def read(self) -> tuple[int, "Fields"]:
        return read(self.directory)
