"""g2o SE(2) pose graphs."""

from __future__ import annotations

import io

import numpy as np
import pytest

from hslam.errors import FormatError
from hslam.io.g2o import read_g2o, write_g2o


def _graph(seed=0, k=6):
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.normal(0, 10, (k, 2)), rng.uniform(-np.pi, np.pi, k)])
    edges = []
    for i, j in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0)]:
        a = rng.normal(size=(3, 3))
        edges.append((i, j, rng.normal(size=3), a @ a.T + np.eye(3)))
    return poses, edges


def test_round_trip(tmp_path):
    poses, edges = _graph()
    write_g2o(tmp_path / "g.g2o", poses, edges)
    p, e = read_g2o(tmp_path / "g.g2o")
    np.testing.assert_allclose(p, poses, rtol=1e-8)
    assert [(i, j) for i, j, _, _ in e] == [(i, j) for i, j, _, _ in edges]
    for (_, _, z, info), (_, _, z0, info0) in zip(e, edges):
        np.testing.assert_allclose(z, z0, rtol=1e-8)
        np.testing.assert_allclose(info, info0, rtol=1e-8)


def test_line_layout():
    buf = io.StringIO()
    info = np.array([[11.0, 12, 13], [12, 22, 23], [13, 23, 33]])
    write_g2o(buf, [[1, 2, 0.5]], [(0, 0, [0.1, 0.2, 0.3], info)])
    assert buf.getvalue().splitlines() == ["VERTEX_SE2 0 1 2 0.5", "EDGE_SE2 0 0 0.1 0.2 0.3 11 12 13 22 23 33"]


@pytest.mark.parametrize("text, match", [
    ("VERTEX_SE2 0 1 2\n", r":1: 3 values; VERTEX_SE2 rows are 'VERTEX_SE2 id x y th'"),
    ("VERTEX_SE2 0 1 2 3\nEDGE_SE2 0 0 1 2 3 1 0 0 1 0\n", r":2: 10 values; EDGE_SE2 rows are"),
    ("VERTEX_SE2 0 1 2 q\n", r":1: not a number"),
    ("VERTEX_SE2 1 1 2 3\n", r"vertex ids must be 0..k-1"),
    ("VERTEX_SE2 0 1 2 3\nEDGE_SE2 0 4 1 2 3 1 0 0 1 0 1\n", r"edge \(0, 4\) names a vertex"),
])
def test_malformed(text, match):
    with pytest.raises(FormatError, match=match):
        read_g2o(io.StringIO(text))
