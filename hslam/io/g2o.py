"""g2o pose graphs in 2D: ``VERTEX_SE2 id x y th`` and
``EDGE_SE2 i j dx dy dth I11 I12 I13 I22 I23 I33`` (upper triangle of the information matrix).

An edge's measurement is the pose of vertex ``j`` in the frame of vertex ``i``.
"""

from __future__ import annotations

import numpy as np

from ..errors import FormatError
from .trajectory import reading, stream_name, writing

_UPPER = np.triu_indices(3)
VERTEX_REQUIRES = "VERTEX_SE2 rows are 'VERTEX_SE2 id x y th'"
EDGE_REQUIRES = "EDGE_SE2 rows are 'EDGE_SE2 i j dx dy dth I11 I12 I13 I22 I23 I33'"


def write_g2o(path_or_file, poses, edges) -> None:
    """Write vertices ``0..k-1`` at ``poses (k, 3)`` and ``edges``: ``(i, j, z (3,), information (3, 3))``."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    with writing(path_or_file) as f:
        for i, (x, y, th) in enumerate(poses):
            f.write(f"VERTEX_SE2 {i} {x:.9g} {y:.9g} {th:.9g}\n")
        for i, j, z, info in edges:
            z = np.asarray(z, dtype=float)
            upper = np.asarray(info, dtype=float)[_UPPER]
            f.write(f"EDGE_SE2 {int(i)} {int(j)} " + " ".join(f"{v:.9g}" for v in (*z, *upper)) + "\n")


def _numbers(name, lineno, fields, requires):
    try:
        return [float(v) for v in fields]
    except ValueError:
        raise FormatError(f"{name}:{lineno}: not a number; {requires}") from None


def read_g2o(path_or_file) -> tuple[np.ndarray, list]:
    """Read a 2D g2o file: ``(poses (k, 3), edges)`` with vertex ids ``0..k-1`` in any order.

    Other record types (e.g. ``FIX``) are skipped; edges come back as in
    :func:`write_g2o` with the symmetric information matrix rebuilt.
    """
    name = stream_name(path_or_file)
    vertices, edges = {}, []
    with reading(path_or_file) as f:
        for lineno, line in enumerate(f, start=1):
            fields = line.split()
            if not fields or fields[0] not in ("VERTEX_SE2", "EDGE_SE2"):
                continue
            if fields[0] == "VERTEX_SE2":
                if len(fields) != 5:
                    raise FormatError(f"{name}:{lineno}: {len(fields) - 1} values; {VERTEX_REQUIRES}")
                v = _numbers(name, lineno, fields[1:], VERTEX_REQUIRES)
                vertices[int(v[0])] = v[1:]
                continue
            if len(fields) != 12:
                raise FormatError(f"{name}:{lineno}: {len(fields) - 1} values; {EDGE_REQUIRES}")
            v = _numbers(name, lineno, fields[1:], EDGE_REQUIRES)
            info = np.zeros((3, 3))
            info[_UPPER] = v[5:]
            info = info + np.triu(info, 1).T
            edges.append((int(v[0]), int(v[1]), np.array(v[2:5]), info))
    if sorted(vertices) != list(range(len(vertices))):
        raise FormatError(f"{name}: vertex ids must be 0..k-1 without gaps")
    poses = np.array([vertices[i] for i in range(len(vertices))], dtype=float).reshape(-1, 3)
    unknown = [(i, j) for i, j, _, _ in edges if not (0 <= i < len(poses) and 0 <= j < len(poses))]
    if unknown:
        raise FormatError(f"{name}: edge {unknown[0]} names a vertex that the file does not define")
    return poses, edges
