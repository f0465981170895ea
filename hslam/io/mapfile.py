"""ROS map_server maps: a binary PGM (P5) image plus a YAML description.

Pixel values (``negate: 0``): free 254, occupied 0, unknown 205. A cell is
occupied when ``p > occupied_thresh``, free when ``p < free_thresh``, unknown
otherwise or when no scan observed it. The image's first row is the top of
the map (largest y), so grid rows are flipped; ``origin`` is the world pose of
the lower-left pixel's corner, i.e. the grid's origin, with yaw 0.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .atomic import atomic_write_bytes, atomic_write_text

FREE, OCCUPIED, UNKNOWN = 254, 0, 205
OCCUPIED_THRESH, FREE_THRESH = 0.65, 0.196


@dataclass(frozen=True, eq=False)
class MapServerMap:
    """A map as read from disk. ``image`` is uint8, first row at the top, as in the file."""

    image: np.ndarray
    resolution: float
    origin: np.ndarray          # (3,) x, y, yaw of the lower-left corner
    negate: int = 0
    occupied_thresh: float = OCCUPIED_THRESH
    free_thresh: float = FREE_THRESH

    def occupancy(self) -> np.ndarray:
        """map_server's reading, in grid order ``[iy, ix]``: 100 occupied, 0 free, -1 unknown (int8)."""
        v = self.image[::-1].astype(float)
        occ = v / 255.0 if self.negate else (255.0 - v) / 255.0
        out = np.full(v.shape, -1, dtype=np.int8)
        out[occ > self.occupied_thresh] = 100
        out[occ < self.free_thresh] = 0
        return out


def map_image(grid) -> np.ndarray:
    """The grid as a map_server image (uint8, first row at the top).

    Thresholds are applied to the log-odds (``p < t`` iff ``l < log(t / (1 - t))``),
    so no probability grid is formed: at city scale that is a large float temporary.
    """
    lo = grid.logodds
    img = np.full(lo.shape, UNKNOWN, dtype=np.uint8)
    seen = grid.observed
    img[seen & (lo < np.float32(np.log(FREE_THRESH / (1 - FREE_THRESH))))] = FREE
    img[seen & (lo > np.float32(np.log(OCCUPIED_THRESH / (1 - OCCUPIED_THRESH))))] = OCCUPIED
    return img[::-1]


def write_map_server(grid, dir_or_stem, name: str = "map") -> tuple[Path, Path]:
    """Write ``<dir>/<name>.pgm`` + ``.yaml`` (an existing directory) or ``<stem>.pgm`` + ``.yaml``.

    Returns the two paths. Both files are written atomically.
    """
    base = Path(dir_or_stem)
    stem = base / name if base.is_dir() else base
    pgm, yaml_path = stem.with_name(stem.name + ".pgm"), stem.with_name(stem.name + ".yaml")
    img = map_image(grid)
    header = f"P5\n# hslam occupancy grid, {grid.resolution} m/cell\n{img.shape[1]} {img.shape[0]}\n255\n"
    atomic_write_bytes(pgm, header.encode("ascii") + np.ascontiguousarray(img).tobytes())
    x0, y0 = (float(v) for v in grid.origin)
    atomic_write_text(yaml_path, (
        f"image: {pgm.name}\n"
        f"resolution: {grid.resolution!r}\n"
        f"origin: [{_metres(x0)}, {_metres(y0)}, 0.0]\n"
        f"negate: 0\n"
        f"occupied_thresh: {OCCUPIED_THRESH}\n"
        f"free_thresh: {FREE_THRESH}\n"))
    return pgm, yaml_path


def _metres(v: float) -> str:
    """A coordinate to the nanometre, so a cell multiple reads -22.45, not -22.450000000000003."""
    return repr(round(v, 9) + 0.0)  # + 0.0: no -0.0


def read_pgm(data: bytes, where: str = "<pgm>") -> np.ndarray:
    """Decode a binary PGM (P5, maxval <= 255) into a uint8 array; FormatError when malformed."""
    f = io.BytesIO(data)
    tokens: list[bytes] = []
    while len(tokens) < 4:
        line = f.readline()
        if not line:
            raise FormatError(f"{where}: PGM header ends early (need 'P5 width height maxval')")
        tokens += line.split(b"#", 1)[0].split()
    if tokens[0] != b"P5" or len(tokens) != 4:
        raise FormatError(f"{where}: not a binary PGM: header must be 'P5 width height maxval', got {tokens}")
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise FormatError(f"{where}: PGM width, height and maxval must be integers, got {tokens[1:]}") from None
    if w <= 0 or h <= 0 or not 0 < maxval <= 255:
        raise FormatError(f"{where}: PGM needs positive size and 0 < maxval <= 255, got {w}x{h}, {maxval}")
    pixels = f.read()
    if len(pixels) != w * h:
        raise FormatError(f"{where}: PGM holds {len(pixels)} pixel bytes, {w}x{h} needs {w * h}")
    return np.frombuffer(pixels, dtype=np.uint8).reshape(h, w).copy()


def _number(doc: dict, key: str, where: str) -> float:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise FormatError(f"{where}: '{key}' must be a number, got {v!r}")
    return float(v)


def read_map_server(yaml_path) -> MapServerMap:
    """Read a map_server YAML and its PGM image (path relative to the YAML); FormatError when malformed."""
    import yaml

    yaml_path = Path(yaml_path)
    where = str(yaml_path)
    try:
        doc = yaml.safe_load(yaml_path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        from ..options import yaml_error

        raise FormatError(f"{where}:{yaml_error(e)}") from None
    if not isinstance(doc, dict):
        raise FormatError(f"{where}: a map YAML must be a mapping with image, resolution, origin")
    for key in ("image", "resolution", "origin"):
        if key not in doc:
            raise FormatError(f"{where}: missing required key '{key}'")
    if not isinstance(doc["image"], str):
        raise FormatError(f"{where}: 'image' must be a file name, got {doc['image']!r}")
    origin = doc["origin"]
    if (not isinstance(origin, list) or len(origin) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin)):
        raise FormatError(f"{where}: 'origin' must be [x, y, yaw], got {origin!r}")
    resolution = _number(doc, "resolution", where)
    if resolution <= 0:
        raise FormatError(f"{where}: 'resolution' must be > 0, got {resolution}")
    image_path = yaml_path.parent / doc["image"]
    if not image_path.is_file():
        raise FormatError(f"{where}: image file {image_path} not found")
    negate = doc.get("negate", 0)
    if negate not in (0, 1):
        raise FormatError(f"{where}: 'negate' must be 0 or 1, got {negate!r}")
    return MapServerMap(
        image=read_pgm(image_path.read_bytes(), str(image_path)),
        resolution=resolution,
        origin=np.array(origin, dtype=float),
        negate=int(negate),
        occupied_thresh=_number(doc, "occupied_thresh", where) if "occupied_thresh" in doc else OCCUPIED_THRESH,
        free_thresh=_number(doc, "free_thresh", where) if "free_thresh" in doc else FREE_THRESH,
    )
