"""How well trajectories explain their log's scans: a check of a reference where the reference itself is
in doubt (issue 11: the Radish corrected paths edmonton and csail, whose targets hslam misses even with
the reference path as its odometry).

Each scan's returns are placed by a trajectory and compared with the returns of other scans placed by the
same trajectory: the *fit* of a scan is the share of its returns within ``tol`` of the others'. Two sets of
others are compared, the same for every trajectory so that no trajectory chooses its own:

* *neighbours*: the ``neighbours`` scans before and after it in the log (local consistency: what scan
  matching sees);
* *revisits*: the scans at least ``revisit_gap`` scans away that any of the trajectories puts within
  ``revisit_radius`` of it (global consistency: what loop closing sees).

A trajectory whose scans fit better at both scales is the more consistent with the laser. Core code: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .. import se2


@dataclass(frozen=True)
class ScanFit:
    neighbours: float         # mean fit against the neighbours
    revisits: float           # mean fit against the revisits (nan without any)
    scans: int                # scans judged against their neighbours
    revisit_scans: int        # ... and against revisits

    def to_json(self) -> dict:
        return dict(self.__dict__)


def _fits(world, others_of, tol: float) -> np.ndarray:
    out = []
    for k, others in enumerate(others_of):
        if len(world[k]) == 0 or not len(others):
            continue
        d, _ = cKDTree(np.vstack([world[j] for j in others])).query(world[k], distance_upper_bound=tol)
        out.append(float(np.mean(d < tol)))
    return np.array(out)


def scan_fit(hits, laser_poses_by_trajectory, neighbours: int = 5, revisit_gap: int = 50,
             revisit_radius: float = 3.0, tol: float = 0.05) -> list[ScanFit]:
    """:class:`ScanFit` of each trajectory. ``hits``: each scan's returns ``(n, 2)`` in its laser frame;
    ``laser_poses_by_trajectory``: per trajectory, the laser pose ``(x, y, theta)`` of every scan."""
    sets = [np.asarray(p, dtype=float).reshape(-1, 3) for p in laser_poses_by_trajectory]
    n = len(hits)
    if any(len(p) != n for p in sets):
        raise ValueError(f"{n} scans but trajectories of {[len(p) for p in sets]} poses")
    near = [set() for _ in range(n)]
    for p in sets:
        tree = cKDTree(p[:, :2])
        for k, js in enumerate(tree.query_ball_point(p[:, :2], revisit_radius)):
            near[k].update(j for j in js if abs(j - k) >= revisit_gap)
    local = [[j for j in range(max(0, k - neighbours), min(n, k + neighbours + 1)) if j != k] for k in range(n)]
    revisit = [sorted(s) for s in near]
    out = []
    for p in sets:
        world = [se2.transform_points(p[k], h) if len(h) else np.zeros((0, 2)) for k, h in enumerate(hits)]
        a, b = _fits(world, local, tol), _fits(world, revisit, tol)
        out.append(ScanFit(float(a.mean()) if len(a) else float("nan"), float(b.mean()) if len(b) else float("nan"),
                           len(a), len(b)))
    return out


def pair_fits(hits_a, hits_b, relatives, tol: float = 0.1) -> np.ndarray:
    """How well relative poses explain pairs of scans: for each pair ``k`` and each candidate ``T_a_b``
    (``relatives``: ``(pairs, candidates, 3)``, scan ``b``'s laser pose in scan ``a``'s laser frame), the share
    of ``b``'s returns within ``tol`` of ``a``'s; ``(pairs, candidates)``, nan where a scan has no return.
    A relations file's own relative poses are one candidate: a true relation explains the laser about as well
    as a good trajectory's (Freiburg intel, fr079, mit-csail: the same median share), one the laser
    contradicts scores far under it (``tools/relations_fit.py``)."""
    relatives = np.asarray(relatives, dtype=float).reshape(len(hits_a), -1, 3)
    out = np.full(relatives.shape[:2], np.nan)
    for k, (a, b) in enumerate(zip(hits_a, hits_b)):
        if len(a) == 0 or len(b) == 0:
            continue
        tree = cKDTree(np.asarray(a, dtype=float).reshape(-1, 2))
        for c, T in enumerate(relatives[k]):
            d, _ = tree.query(se2.transform_points(T, b), distance_upper_bound=tol)
            out[k, c] = float(np.mean(d < tol))
    return out
