"""map_server PGM + YAML: values, row flip, round trip, malformed input."""

import numpy as np
import pytest

from hslam.errors import FormatError
from hslam.io.mapfile import FREE, OCCUPIED, UNKNOWN, read_map_server, read_pgm, write_map_server
from hslam.mapping.grid import GridConfig, OccupancyGrid


def _grid():
    rng = np.random.default_rng(5)
    g = OccupancyGrid(GridConfig(resolution=0.05), (-1.25, 3.5), (7, 11))
    g.logodds[:] = rng.uniform(-2.0, 3.5, g.shape)
    g.last_scan[:] = rng.random(g.shape) < 0.8
    return g


def test_round_trip_values_flip_and_yaml(tmp_path):
    g = _grid()
    pgm, yml = write_map_server(g, tmp_path)
    assert (pgm.name, yml.name) == ("map.pgm", "map.yaml")
    m = read_map_server(yml)
    assert m.resolution == 0.05 and m.origin.tolist() == [-1.25, 3.5, 0.0]
    assert m.image.shape == (7, 11) and set(np.unique(m.image)) <= {FREE, OCCUPIED, UNKNOWN}
    p = g.probability()
    expect = np.full(g.shape, -1, dtype=np.int8)
    expect[g.observed & (p > 0.65)] = 100
    expect[g.observed & (p < 0.196)] = 0
    assert np.array_equal(m.occupancy(), expect)
    assert (expect == 100).any() and (expect == 0).any() and (expect == -1).any()
    # first image row is the top (largest y) of the grid
    assert np.array_equal(m.image[0] == OCCUPIED, (g.observed & (p > 0.65))[-1])
    assert list(tmp_path.iterdir()) and not [f for f in tmp_path.iterdir() if f.name.endswith(".tmp")]


def test_write_to_stem(tmp_path):
    pgm, yml = write_map_server(_grid(), tmp_path / "floor2")
    assert pgm == tmp_path / "floor2.pgm" and yml == tmp_path / "floor2.yaml"
    assert "image: floor2.pgm" in yml.read_text()


def test_pgm_header_with_comment_and_malformed_pgm():
    img = read_pgm(b"P5\n# c\n3 2\n255\n" + bytes(range(6)))
    assert img.tolist() == [[0, 1, 2], [3, 4, 5]]
    for bad, msg in [(b"P2\n3 2\n255\n" + bytes(6), "binary PGM"), (b"P5\n3 2\n255\n" + bytes(5), "pixel bytes"),
                     (b"P5\n3", "ends early"), (b"P5\n3 x\n255\n", "integers"), (b"P5\n3 2\n65535\n" + bytes(12), "maxval")]:
        with pytest.raises(FormatError, match=msg):
            read_pgm(bad)


@pytest.mark.parametrize("text, msg", [
    ("image: map.pgm\nresolution: 0.05\n", "origin"),
    ("resolution: 0.05\norigin: [0, 0, 0]\n", "image"),
    ("image: map.pgm\nresolution: -1\norigin: [0, 0, 0]\n", "resolution"),
    ("image: map.pgm\nresolution: fine\norigin: [0, 0, 0]\n", "resolution"),
    ("image: map.pgm\nresolution: 0.05\norigin: [0, 0]\n", "origin"),
    ("image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "not found"),
    ("image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 2\n", "negate"),
    ("- just\n- a list\n", "mapping"),
    ("image: [unclosed\n", "YAML"),
])
def test_malformed_yaml(tmp_path, text, msg):
    write_map_server(_grid(), tmp_path)
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(FormatError, match=msg):
        read_map_server(tmp_path / "bad.yaml")


def test_truncated_image_is_format_error(tmp_path):
    pgm, yml = write_map_server(_grid(), tmp_path)
    pgm.write_bytes(pgm.read_bytes()[:-3])
    with pytest.raises(FormatError, match="pixel bytes"):
        read_map_server(yml)


def test_the_origin_is_written_without_float_noise(tmp_path):
    """A cell multiple computed in floats (-449 * 0.05 = -22.450000000000003) reads as a person would write it."""
    g = OccupancyGrid(GridConfig(resolution=0.05), (-689 * 0.05, -449 * 0.05), (3, 3))
    _, yml = write_map_server(g, tmp_path)
    assert "origin: [-34.45, -22.45, 0.0]\n" in yml.read_text()
    assert read_map_server(yml).origin.tolist() == pytest.approx([-34.45, -22.45, 0.0], abs=1e-12)
