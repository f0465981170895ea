"""Freiburg relations files."""

from __future__ import annotations

import io

import numpy as np
import pytest

from hslam.errors import FormatError
from hslam.io.relations import read_relations


def test_reads_columns_and_drops_z_roll_pitch():
    r = read_relations(io.StringIO("1134864645.90321 1134864646.32420 0.31293 0.02935 0.5  0.1 0.2 0.24198\n"
                                   "10 11 -1 2 0 0 0 -3\n"))
    assert len(r) == 2
    np.testing.assert_array_equal(r.t1, [1134864645.90321, 10])
    np.testing.assert_array_equal(r.t2, [1134864646.32420, 11])
    np.testing.assert_array_equal(r.delta, [[0.31293, 0.02935, 0.24198], [-1, 2, -3]])


@pytest.mark.parametrize("line, match", [
    ("1 2 0 0 0 0 0", r":2: 7 fields; relations rows are 8 numbers 't1 t2 x y z roll pitch yaw'"),
    ("1 2 0 0 0 0 0 x", r":2: not a number"),
    ("1 2 0 0 0 0 0 inf", r":2: non-finite"),
])
def test_malformed_rows_name_the_line(line, match):
    with pytest.raises(FormatError, match=match):
        read_relations(io.StringIO("1 2 0 0 0 0 0 0\n" + line + "\n"))


def test_real_file(datasets):
    r = read_relations(datasets / "freiburg" / "mit-csail.relations")
    assert len(r) == 1172 and r.delta.shape == (1172, 3)
