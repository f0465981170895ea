"""Scan preprocessing: ranges -> laser-frame hit and miss points.

A reading is sorted into one of three kinds (a no-return is a miss, as in Wang 2004, sec. 3.5):

* **hit** -- ``range_min < r < range_max`` and finite: a real return, whose
  endpoint the map marks occupied and the matcher scores;
* **miss** -- ``r >= range_max`` or ``r == +inf`` (no return, REP 117): the
  beam saw free space, so the map marks it free up to ``free_cap`` and no hit;
* **dropped** -- ``r <= range_min``, negative, ``NaN`` or ``-inf``: the
  reading says nothing trustworthy (REP 117 uses NaN for an erroneous reading).

``range_max`` is the scan's: the log's, at most ``reader.no_return_range`` (the
one key that says where no-returns begin). With ``max_range`` set, returns
beyond it are treated as misses too, and no free space is marked beyond
``max_range`` either, so the cap of every miss is ``min(free_cap, max_range)``.

Nor beyond the laser's **reach**, the longest return of the log so far
(``scan_points``' ``reach``): a no-return says nothing about what lies further
than the laser can see. A 3.5 m laser (a TurtleBot's) whose no-returns were
marked free to ``free_cap`` (10 m) cleared the walls ahead along a corridor
before it saw them, and the path it matched came out 12 % short.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from .errors import ConfigError
from .options import opt
from .se2 import transform_points
from .types import Scan


@dataclass(frozen=True)
class PreprocessConfig:
    """How laser readings become points (section ``preprocess``)."""

    max_range: float | None = opt(None, "crop returns beyond this (m) to misses; null = keep every return")
    free_cap: float = opt(10.0, "how far free space is marked along no-return beams (m)")
    matcher_subsample: float = opt(0.05, "voxel size for thinning the matcher's points (m); 0 = keep all")

    # keys of earlier versions: a config giving one gets this instead of "unknown key"
    RENAMED: ClassVar[dict[str, str]] = {
        "no_return": "merged into reader.no_return_range (readings at or above it are no-return misses)",
    }

    def validate(self) -> None:
        if self.free_cap <= 0:
            raise ConfigError(f"preprocess.free_cap must be > 0, got {self.free_cap}")
        if self.max_range is not None and self.max_range <= 0:
            raise ConfigError(f"preprocess.max_range must be > 0, got {self.max_range}")
        if self.matcher_subsample < 0:
            raise ConfigError(f"preprocess.matcher_subsample must be >= 0, got {self.matcher_subsample}")

    @property
    def miss_cap(self) -> float:
        """Distance to which a miss beam marks free space (m)."""
        return self.free_cap if self.max_range is None else min(self.free_cap, self.max_range)


@dataclass(frozen=True, eq=False)
class ScanPoints:
    """A scan's points in the laser frame: ``hits`` (n, 2) endpoints, ``misses`` (m, 2) cap points."""

    hits: np.ndarray
    misses: np.ndarray
    reach: float = math.inf  # the laser's reach after this scan: the longest return so far (m)


def classify(scan: Scan, cfg: PreprocessConfig) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks ``(hit, miss)`` over the scan's beams (see the module docstring)."""
    r = np.asarray(scan.ranges, dtype=float)
    with np.errstate(invalid="ignore"):
        valid = (r > max(scan.range_min, 0.0)) & ~np.isnan(r)
        miss = valid & (r >= scan.range_max)
        if cfg.max_range is not None:
            miss |= valid & (r > cfg.max_range)
    return valid & ~miss, miss


def scan_points(scan: Scan, cfg: PreprocessConfig, reach: float | None = None) -> ScanPoints:
    """Laser-frame hit endpoints and miss cap points of one scan: ``r (cos a, sin a)`` of the hits,
    ``cap (cos a, sin a)`` of the misses. ``reach``: the longest return of the scans before (None: do not
    cap by it); the cap is then ``min(miss_cap, reach)``, with this scan's returns counted in, and the
    result's ``reach`` is the new one."""
    hit, miss = classify(scan, cfg)
    r = np.asarray(scan.ranges, dtype=float)
    cap = float(cfg.miss_cap)
    if reach is not None:
        reach = float(np.max(r, where=hit, initial=reach))
        cap = min(cap, reach) if reach > 0.0 else cap
    cos_a, sin_a = _beam_directions(np.asarray(scan.angles, dtype=float))
    hits, misses = _endpoints(r, cos_a, sin_a, hit, miss, cap)
    return ScanPoints(hits=hits, misses=misses, reach=math.inf if reach is None else reach)


_DIRECTIONS: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # id(angles) -> (angles, cos, sin)


def _beam_directions(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cos, sin`` of a scan's beam angles. A read-only array (the readers share one per beam layout,
    ``io.base.AngleCache``) is looked up by identity, the array itself kept so its id stays its own;
    any other is computed afresh. The same values either way: NumPy's cos of the whole array, of which
    each beam's entry is the cos of that beam's angle."""
    if angles.flags.writeable:
        return np.cos(angles), np.sin(angles)
    kept = _DIRECTIONS.get(id(angles))
    if kept is not None and kept[0] is angles:
        return kept[1], kept[2]
    if len(_DIRECTIONS) >= 64:  # a log has a few layouts; bound it all the same
        _DIRECTIONS.clear()
    kept = _DIRECTIONS[id(angles)] = (angles, np.cos(angles), np.sin(angles))
    return kept[1], kept[2]


@njit(cache=True)
def _endpoints(r, cos_a, sin_a, hit, miss, cap):
    """``(hits, misses)``, ``(n, 2)`` each in beam order: ``r * (cos, sin)`` of the ``hit`` beams and
    ``cap * (cos, sin)`` of the ``miss`` beams (one product per coordinate, as the NumPy form)."""
    n_hit = 0
    n_miss = 0
    for i in range(r.shape[0]):
        n_hit += hit[i]
        n_miss += miss[i]
    hits = np.empty((n_hit, 2))
    misses = np.empty((n_miss, 2))
    j = 0
    k = 0
    for i in range(r.shape[0]):
        if hit[i]:
            hits[j, 0] = r[i] * cos_a[i]
            hits[j, 1] = r[i] * sin_a[i]
            j += 1
        if miss[i]:
            misses[k, 0] = cap * cos_a[i]
            misses[k, 1] = cap * sin_a[i]
            k += 1
    return hits, misses


def fill_gaps(hits: np.ndarray, max_gap: float, spacing: float, max_turn: float = math.pi,
              min_incidence: float = 0.0) -> np.ndarray:
    """``hits`` (n, 2, in beam order, as :func:`scan_points` gives them), then points every ``spacing`` metres
    on the segment between each two consecutive ones less than ``max_gap`` apart whose direction turns by at
    most ``max_turn`` (rad) from the segment before or the one after (a surface's returns line up; the two
    sides of a depth edge do not), and that the beams see at ``min_incidence`` (rad) or more from its normal
    (its length at least the beams' arc there over the cosine: only a grazing surface is sampled more
    sparsely than the beams are spaced). A surface seen at a grazing angle is a dotted line in the map otherwise
    (beams 1 deg apart hit a wall 1.5 m to the side every 0.8 m at 8 m along it), and a scan taken anywhere
    along that wall puts its own returns on the same dots, so a map of one or a few scans holds the robot
    still in a corridor."""
    hits = np.ascontiguousarray(np.asarray(hits, dtype=np.float64).reshape(-1, 2))
    return _filled(hits, float(max_gap), float(spacing), math.cos(min(max(max_turn, 0.0), math.pi)),
                   math.cos(min(max(min_incidence, 0.0), 0.5 * math.pi)))


@njit(cache=True)
def _lined_up(hits, i, j, cos_turn):
    """Whether segments ``(i, i + 1)`` and ``(j, j + 1)`` point within the turn whose cosine is ``cos_turn``."""
    ax, ay = hits[i + 1, 0] - hits[i, 0], hits[i + 1, 1] - hits[i, 1]
    bx, by = hits[j + 1, 0] - hits[j, 0], hits[j + 1, 1] - hits[j, 1]
    na, nb = math.hypot(ax, ay), math.hypot(bx, by)
    return na > 0 and nb > 0 and ax * bx + ay * by >= cos_turn * na * nb


@njit(cache=True)
def _arc(hits, i):
    """The arc between the beams of hits ``i`` and ``i + 1`` at the nearer one's range (m)."""
    ri, rj = math.hypot(hits[i, 0], hits[i, 1]), math.hypot(hits[i + 1, 0], hits[i + 1, 1])
    cross = hits[i, 0] * hits[i + 1, 1] - hits[i, 1] * hits[i + 1, 0]
    dot = hits[i, 0] * hits[i + 1, 0] + hits[i, 1] * hits[i + 1, 1]
    return min(ri, rj) * abs(math.atan2(cross, dot))


@njit(cache=True)
def _filled(hits, max_gap, spacing, cos_turn, cos_incidence):
    n = hits.shape[0]
    extra = np.zeros(max(n - 1, 0), np.int64)
    for i in range(n - 1):
        g = math.hypot(hits[i + 1, 0] - hits[i, 0], hits[i + 1, 1] - hits[i, 1])
        if (g <= max_gap and g > spacing and g * cos_incidence >= _arc(hits, i)
                and (cos_turn <= -1.0 or (i > 0 and _lined_up(hits, i - 1, i, cos_turn))
                     or (i + 2 < n and _lined_up(hits, i, i + 1, cos_turn)))):
            extra[i] = int(math.ceil(g / spacing)) - 1
    out = np.empty((n + extra.sum(), 2))
    out[:n] = hits
    j = n
    for i in range(n - 1):
        m = extra[i]
        for k in range(1, m + 1):
            t = k / (m + 1)
            out[j, 0] = hits[i, 0] + t * (hits[i + 1, 0] - hits[i, 0])
            out[j, 1] = hits[i, 1] + t * (hits[i + 1, 1] - hits[i, 1])
            j += 1
    return out


def subsample(points: np.ndarray, cell: float) -> np.ndarray:
    """Keep the first point of each ``cell`` x ``cell`` voxel, in input order (``cell <= 0``: all)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if cell <= 0 or points.shape[0] == 0:
        return points
    return points[_first_per_voxel(np.ascontiguousarray(points), float(cell))]


@njit(cache=True)
def _first_per_voxel(points, cell):
    """Indices (ascending) of the first point of each voxel: :func:`subsample_reference`'s voxel keys,
    one int64 per voxel row-major over the cloud's bounding box, each looked up in an open-addressing
    hash set as the points come in order (O(n); a stable sort of the keys was 5x slower per scan)."""
    n = points.shape[0]
    kx = np.empty(n, np.int64)
    ky = np.empty(n, np.int64)
    for i in range(n):
        kx[i] = math.floor(points[i, 0] / cell)
        ky[i] = math.floor(points[i, 1] / cell)
    kx -= kx.min()
    ky -= ky.min()
    flat = kx * (ky.max() + 1) + ky
    bits = 1
    while (1 << bits) < 2 * n:  # load factor at most 1/2
        bits += 1
    mask = (1 << bits) - 1
    used = np.zeros(1 << bits, np.bool_)
    slot_key = np.empty(1 << bits, np.int64)
    keep = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        h = _voxel_hash(flat[i], bits)
        while used[h] and slot_key[h] != flat[i]:
            h = (h + 1) & mask
        if not used[h]:
            used[h] = True
            slot_key[h] = flat[i]
            keep[m] = i
            m += 1
    return keep[:m]


@njit(cache=True)
def _voxel_hash(key, bits):
    """Slot of ``key`` in a table of ``2^bits``: Fibonacci hashing (Knuth), the top ``bits`` of
    ``key * 2^64 / phi`` modulo 2^64, so that neighbouring voxels spread over the table."""
    return np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))


def subsample_reference(points: np.ndarray, cell: float) -> np.ndarray:
    """Plain-NumPy twin of :func:`subsample` (for tests)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if cell <= 0 or points.shape[0] == 0:
        return points
    keys = np.floor(points / cell).astype(np.int64)
    keys -= keys.min(axis=0)
    # one int64 per voxel (row-major over the cloud's bounding box): a 1-D unique is a plain sort,
    # several times faster than a lexicographic unique over rows
    flat = keys[:, 0] * (int(keys[:, 1].max()) + 1) + keys[:, 1]
    _, first = np.unique(flat, return_index=True)
    return points[np.sort(first)]


def matcher_points(scan: Scan, cfg: PreprocessConfig) -> np.ndarray:
    """The laser-frame hit endpoints the scan matcher scores, thinned by ``matcher_subsample``."""
    return subsample(scan_points(scan, cfg).hits, cfg.matcher_subsample)


def to_frame(T_frame_laser, points: np.ndarray) -> np.ndarray:
    """Laser-frame points expressed in the frame of pose ``T_frame_laser``."""
    return transform_points(T_frame_laser, np.asarray(points, dtype=float).reshape(-1, 2))
