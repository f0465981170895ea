"""Freiburg relations files (Kuemmerle et al. 2009): ``t1 t2 x y z roll pitch yaw`` a line.

Each row is the reference pose at ``t2`` in the frame of the pose at ``t1``.
The benchmark is planar, so ``z``, ``roll`` and ``pitch`` are read and dropped.
"""

from __future__ import annotations

from ..errors import FormatError
from ..types import Relations
from .trajectory import read_rows, stream_name

RELATIONS_REQUIRES = "relations rows are 8 numbers 't1 t2 x y z roll pitch yaw'"


def read_relations(path_or_file) -> Relations:
    """Read a relations file (a path or text stream) into :class:`Relations`; a file without
    any relation is a :class:`FormatError`."""
    rows, _ = read_rows(path_or_file, 8, RELATIONS_REQUIRES)
    if len(rows) == 0:
        raise FormatError(f"{stream_name(path_or_file)}: no relations (the file is empty or only comments); "
                          f"{RELATIONS_REQUIRES}")
    return Relations(t1=rows[:, 0].copy(), t2=rows[:, 1].copy(), delta=rows[:, [2, 3, 7]].copy())
