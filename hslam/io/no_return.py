"""A laser's no-return value, found in the log when it lies below ``reader.no_return_range``.

Loggers mark a beam without a return in different ways: at or above the laser's
maximum range (SICK's 81.91 m, a bag's ``range_max``: read as misses already),
``+inf`` (REP 117), or a fixed value below the usual limits. The last kind reads
as a real return: an arc of phantom obstacles at that range around every pose,
in every open direction. Radish's edmonton log puts 5.5 % of its readings at
51.09-51.16 m, and 2 readings in the 2 m below them.

Such a value shows as a spike at the top of the readings: at least
``MIN_FRACTION`` of the valid readings within ``BAND_M`` of the largest, at
least ``MIN_DENSITY_RATIO`` times denser (per metre) than the readings in the
``BELOW_M`` under the band, and on at least ``MIN_BEAMS`` different beams (a
robot standing still before one far wall repeats one beam's reading, a spike of
one beam). Real far returns thin out towards the largest range, with no step.
Measured on the suite's logs: edmonton's band holds 5.5 % of its readings at a
density ratio of 16,800; every other log's holds at most 0.01 %, ratio <= 20.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..preprocess import PreprocessConfig, classify

BAND_M = 0.2               # width of the band at the top of the readings (m)
BELOW_M = 2.0              # the stretch under the band its density is compared with (m)
MIN_FRACTION = 0.01        # least share of the valid readings in the band
MIN_DENSITY_RATIO = 50.0   # least density (per metre) of the band over the stretch below
MIN_BEAMS = 10             # least number of different beams with a reading in the band


@dataclass(frozen=True)
class NoReturnSpike:
    """The readings at ``start`` .. ``top`` metres look like a no-return marker."""

    start: float     # smallest reading in the band: readings at or above it become no-returns
    top: float       # the largest reading
    fraction: float  # share of the valid readings in the band
    ratio: float     # the band's density per metre over the stretch below's
    beams: int       # different beams with a reading in the band

    def describe(self, seconds: float) -> str:
        return (f"in its first {seconds:g} s, {100 * self.fraction:.1f} % of the readings lie at "
                f"{self.start:.2f}-{self.top:.2f} m, {self.ratio:,.0f} times denser than in the {BELOW_M:g} m below "
                f"and on {self.beams} beams: "
                "the laser's no-return value, not returns")


def find_spike(readings: np.ndarray, beams: np.ndarray) -> NoReturnSpike | None:
    """The no-return spike of ``readings`` (valid ranges, m) taken by beam indices ``beams``, or None."""
    r = np.asarray(readings, dtype=float)
    if r.size == 0:
        return None
    top = float(r.max())
    band = r >= top - BAND_M
    below = np.count_nonzero((r >= top - BAND_M - BELOW_M) & ~band)
    n_band = int(np.count_nonzero(band))
    fraction = n_band / r.size
    ratio = (n_band / BAND_M) / (max(below, 1) / BELOW_M)
    n_beams = int(np.unique(np.asarray(beams)[band]).size)
    if fraction < MIN_FRACTION or ratio < MIN_DENSITY_RATIO or n_beams < MIN_BEAMS:
        return None
    return NoReturnSpike(float(r[band].min()), top, fraction, ratio, n_beams)


def probe(reader, seconds: float) -> NoReturnSpike | None:
    """Read the first ``seconds`` of ``reader``'s scans (quietly: the run's own pass warns about bad
    records) and look for a no-return spike among the scans' returns (``hslam.preprocess.classify``'s hits:
    the readings below each scan's ``range_max``)."""
    reader.quiet = True
    plain = PreprocessConfig()
    chunks, beams, t0 = [], [], None
    for scan in reader.scans():
        t0 = scan.stamp if t0 is None else t0
        if scan.stamp - t0 > seconds:
            break
        hit, _ = classify(scan, plain)
        chunks.append(np.asarray(scan.ranges, dtype=float)[hit])
        beams.append(np.flatnonzero(hit))
    if not chunks:
        return None
    return find_spike(np.concatenate(chunks), np.concatenate(beams))
