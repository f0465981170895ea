"""How fine is a reference? Lattice quantisation in relations files.

A relations file made by correcting odometry with a grid scan matcher that
has no sub-cell step carries that matcher's lattice: each relation equals the
odometry's relative pose plus a whole number of cells. Against such a
reference even a perfect estimator scores a translational error of the order
of a cell, because the reference itself is rounded. This module measures the
signature and estimates that floor, so a local-accuracy figure can be read
against what the reference can resolve.

Signature: ``e_k = |t_odom(k) - t_ref(k)|`` for each relation. On a
``cell``-lattice reference every ``e_k`` is ``cell * sqrt(a^2 + b^2)`` for
integers ``a, b`` (the difference vector has integer cell components in the
lattice's frame, and its length does not depend on that frame), and a large
share of them is exactly 0 (no correction between the two stamps).

Floor (a model, stated as such): the correction the reference applied to the
odometry is taken as a 2-D random walk with per-relation std ``s`` per axis,
rounded to the lattice. ``s`` is fitted so that the share of exact zeros
matches the reference; the floor is then the mean ``|rounded step - true
step|`` over a long simulated walk: what an estimator that knew the true
motion would score. Fixed seed: same inputs, same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..types import Relations, Trajectory
from .metrics import pair_relations


@dataclass(frozen=True)
class LatticeReport:
    """The lattice signature of a reference against odometry, and the floor it implies."""

    n: int                     # relations compared
    cell: float                # lattice cell tested (m)
    exact_zero: float          # share of relations equal to odometry's translation (< zero_tol)
    on_lattice: float          # share (zeros included) within lattice_tol of a lattice length
    quantised: bool            # on_lattice >= 0.9 and exact_zero >= 0.1
    step_sigma: float | None   # fitted per-relation std of the correction (m per axis); None unless quantised
    floor: float | None        # mean translational error of a perfect estimator (m); None unless quantised

    def to_json(self) -> dict:
        return dict(self.__dict__)


def lattice_lengths(cell: float, max_cells: int = 6) -> np.ndarray:
    """Sorted distinct lengths ``cell * sqrt(a^2 + b^2)`` for ``0 <= a, b <= max_cells``."""
    a = np.arange(max_cells + 1)
    return cell * np.unique(np.sqrt(a[:, None] ** 2 + a[None, :] ** 2))


def odometry_residuals(odometry: Trajectory, relations: Relations, max_span: float | None = None,
                       tolerance: float = 0.1) -> np.ndarray:
    """``|t_odom - t_ref|`` per relation (``max_span`` as in the relations metric), in metres."""
    kept, ok, est = pair_relations(odometry, relations, tolerance, max_span)
    return np.hypot(*(est[:, :2] - kept.delta[ok, :2]).T)


def rounding_walk(step_sigma: float, cell: float, steps: int = 100_000, seed: int = 0) -> tuple[float, float]:
    """``(share of zero steps, mean |rounded step - true step|)`` of a rounded 2-D random walk."""
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0.0, step_sigma, (steps + 1, 2)), axis=0)
    rounded = np.round(walk / cell) * cell
    jump, true = np.diff(rounded, axis=0), np.diff(walk, axis=0)
    zero = float(np.mean(np.all(jump == 0.0, axis=1)))
    return zero, float(np.mean(np.hypot(*(jump - true).T)))


def fit_floor(exact_zero: float, cell: float) -> tuple[float, float]:
    """``(step_sigma, floor)``: the walk whose share of zero steps is ``exact_zero`` (bisection)."""
    lo, hi = 1e-4 * cell, 5.0 * cell   # zero share falls monotonically from ~1 to ~0 over this range
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        zero, _ = rounding_walk(mid, cell, steps=20_000)
        lo, hi = (mid, hi) if zero > exact_zero else (lo, mid)
    sigma = 0.5 * (lo + hi)
    return sigma, rounding_walk(sigma, cell)[1]


def lattice_report(residuals, cell: float = 0.05, zero_tol: float = 1e-4, lattice_tol: float = 1e-3) -> LatticeReport:
    """The signature of ``residuals`` (from :func:`odometry_residuals`) on a ``cell`` lattice."""
    e = np.asarray(residuals, dtype=float).reshape(-1)
    if e.size == 0:
        raise ValueError("no relation could be compared with the odometry")
    lengths = lattice_lengths(cell, max_cells=int(np.ceil(e.max() / cell)) + 1)
    nearest = np.abs(e[:, None] - lengths[None, :]).min(axis=1)
    zero = float(np.mean(e < zero_tol))
    on = float(np.mean(nearest < lattice_tol))
    quantised = on >= 0.9 and zero >= 0.1
    sigma, floor = fit_floor(zero, cell) if quantised else (None, None)
    return LatticeReport(int(e.size), cell, zero, on, quantised, sigma, floor)
