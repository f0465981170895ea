"""A run's submap files, ``submaps/NNNN.npz`` (``hslam run`` with ``output.write_submaps``).

One compressed ``.npz`` a finished submap, named by its index: the cropped
``logodds`` (float32, ``(ny, nx)``), the ``observed`` mask (bool), the
``origin`` (corner of cell (0, 0) in the submap frame), the ``resolution``
(m), the corrected and open-loop world poses ``T_world_submap`` and
``T_world_submap_open_loop``, and ``moving`` (float32, the moving-object
layer's evidence) when the run kept one. Writing is atomic.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_open

SUBMAPS_DIR = "submaps"


@dataclass(frozen=True, eq=False)
class SubmapFile:
    """What one submap file holds."""

    logodds: np.ndarray                   # (ny, nx) float32
    observed: np.ndarray                  # (ny, nx) bool
    origin: np.ndarray                    # (2,) corner of cell (0, 0) in the submap frame
    resolution: float                     # m
    T_world_submap: np.ndarray            # (3,) corrected world pose
    T_world_submap_open_loop: np.ndarray  # (3,) open-loop world pose
    moving: np.ndarray | None = None      # (ny, nx) float32 moving-object evidence, when kept


def submap_path(run_dir, k: int) -> Path:
    """Where a run keeps submap ``k``."""
    return Path(run_dir) / SUBMAPS_DIR / f"{k:04d}.npz"


# zlib level of the submap files: level 3 writes a 40 m submap in 16 ms against 44-52 ms at numpy's
# savez_compressed level (6), for a file about a third larger (freiburg-campus: 116 against 85 KiB)
ZIP_LEVEL = 3


def write_submap(path, submap: SubmapFile) -> None:
    """Write ``submap`` to ``path`` (a compressed ``.npz``, as ``np.savez_compressed`` writes one; atomic)."""
    arrays = {"logodds": submap.logodds, "observed": submap.observed, "origin": submap.origin,
              "resolution": np.asarray(submap.resolution), "T_world_submap": submap.T_world_submap,
              "T_world_submap_open_loop": submap.T_world_submap_open_loop}
    if submap.moving is not None:
        arrays["moving"] = submap.moving
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=ZIP_LEVEL) as zf:
        for name, a in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)
    with atomic_open(Path(path), "wb") as f:
        f.write(buf.getvalue())


def read_submap(path) -> SubmapFile:
    """Read one submap file."""
    with np.load(path, allow_pickle=False) as z:
        return SubmapFile(logodds=z["logodds"], observed=z["observed"], origin=z["origin"],
                          resolution=float(z["resolution"]), T_world_submap=z["T_world_submap"],
                          T_world_submap_open_loop=z["T_world_submap_open_loop"],
                          moving=z["moving"] if "moving" in z.files else None)


def read_submaps(run_dir) -> list[SubmapFile]:
    """Every submap file of the run in ``run_dir``, in index order."""
    return [read_submap(p) for p in sorted((Path(run_dir) / SUBMAPS_DIR).glob("*.npz"))]
