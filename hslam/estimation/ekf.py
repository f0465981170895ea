"""Global EKF whose state is the world poses of the submaps (Wang 2004, sec. 3.5:
"each grid map as a 3-DoF feature").

State ``X = [m_1, ..., m_k]``, ``m_i = T_world_submap_i = (x, y, theta)``,
with full covariance ``P`` (3k x 3k). The filter is hslam's own: filterpy's
``ExtendedKalmanFilter.update`` forms the dense Joseph form (O(n^3)) and its
state has a fixed size; here ``x`` and ``P`` keep spare capacity to grow into,
and an update touches only the blocks of the two submaps it relates (the tests
check it against filterpy's dense update).

* Augmentation: ``m_new = m_parent (+) r`` with ``r = T_parent_new`` measured
  by the local matcher with covariance ``R_r``;
  ``P_nn = J1 P_pp J1^T + J2 R_r J2^T``, ``P_n: = J1 P_p:``.
* Loop measurement ``z = (-) m_i (+) m_j`` with ``H`` nonzero only in the
  blocks of ``i`` and ``j``; the innovation's angle is wrapped; every
  measurement is chi-square gated (3 dof) before it touches the state.
* Retraction: the filter keeps a journal of what it was given (each augmentation, each applied
  loop), so a loop found wrong later is taken out by replaying the journal without it
  (:meth:`SubmapEKF.without`); an EKF cannot subtract an update it has applied.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.special import gammaincinv

from .. import se2


@dataclass(frozen=True)
class GateResult:
    """Outcome of a gated relative-pose update."""

    accepted: bool        # the update was applied
    mahalanobis2: float   # squared Mahalanobis distance of the innovation
    threshold: float      # chi-square bound it was compared against
    innovation: np.ndarray
    broken_ids: tuple = ()  # positions in ``keep`` of the earlier measurements it would have pushed out of
    #                         their gates (then not applied)
    entry: int = -1       # the applied update's journal entry (see SubmapEKF.without)

    @property
    def broken(self) -> int:
        """How many earlier measurements it would have broken."""
        return len(self.broken_ids)


ADD, LOOP = 0, 1  # journal entry kinds


def _blank(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """A state of ``dim`` unused dimensions: zero, unit variance, no correlation."""
    return np.zeros((dim, 1)), np.eye(dim)


def _jacobian_times(blocks, v) -> np.ndarray:
    """``H v`` for ``H`` given by its touched blocks ``[(first state index, 3x3 block), ...]``."""
    return sum(J @ v[k:k + 3] for k, J in blocks)


def _gain_terms(P, blocks, R) -> tuple[np.ndarray, np.ndarray]:
    """``P H^T`` and ``S = H P H^T + R`` from the touched block columns of ``P`` only (O(n))."""
    PHt = sum(P[:, k:k + 3] @ J.T for k, J in blocks)
    return PHt, sum(J @ PHt[k:k + 3, :] for k, J in blocks) + R


@njit(cache=True)
def _joseph_fused(P, K, PHt, KS, tile=64):
    """``P <- sym(P - K PHt^T - PHt K^T + KS K^T)`` in place, ``sym(Q) = (Q + Q^T) * 0.5``, with the
    rank-3 products formed cell by cell (three products and two sums each) inside one pass over ``P``:
    no n x n product is ever stored, so the update reads and writes ``P`` once. The sums are not BLAS's
    (whose own order depends on its thread count), so cells may differ from the NumPy form in the last bit."""
    n = P.shape[0]
    for a0 in range(0, n, tile):
        for b0 in range(a0, n, tile):
            for a in range(a0, min(a0 + tile, n)):
                ka0, ka1, ka2 = K[a, 0], K[a, 1], K[a, 2]
                ha0, ha1, ha2 = PHt[a, 0], PHt[a, 1], PHt[a, 2]
                sa0, sa1, sa2 = KS[a, 0], KS[a, 1], KS[a, 2]
                for b in range(max(b0, a), min(b0 + tile, n)):
                    kab = ka0 * PHt[b, 0] + ka1 * PHt[b, 1] + ka2 * PHt[b, 2]
                    kba = K[b, 0] * ha0 + K[b, 1] * ha1 + K[b, 2] * ha2
                    mab = sa0 * K[b, 0] + sa1 * K[b, 1] + sa2 * K[b, 2]
                    mba = KS[b, 0] * ka0 + KS[b, 1] * ka1 + KS[b, 2] * ka2
                    qab = ((P[a, b] - kab) - kba) + mab
                    qba = ((P[b, a] - kba) - kab) + mba
                    v = (qab + qba) * 0.5
                    P[a, b] = v
                    P[b, a] = v


@functools.lru_cache(maxsize=16)
def chi2_bound(probability: float, dof: int = 3) -> float:
    """The chi-square gate for ``probability`` (cached: every loop check asks for the same few): the
    quantile ``2 P^-1(dof / 2, probability)`` of the regularised lower incomplete gamma function, which is
    ``scipy.stats.chi2.ppf``'s own formula to the bit; scipy.stats itself takes a second to import."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"chi2_bound: probability must lie in (0, 1), got {probability}")
    return float(2.0 * gammaincinv(dof / 2.0, probability))


def _residual(z, hx):
    y = z - hx
    y[2, 0] = se2.wrap(y[2, 0])
    return y


class SubmapEKF:
    """EKF over submap world poses. Submap 0 is anchored at ``origin``.

    ``x`` and ``P`` are held with room for more submaps than there are (the capacity
    grows by half when full), so a new submap usually costs one block write instead of a
    copy of ``P``, which dominates at city scale. Unused state is zero with unit variance
    and no correlation, so no update ever touches it.
    """

    def __init__(self, origin=(0.0, 0.0, 0.0), origin_sigma=(1e-3, 1e-3, 1e-4), capacity: int = 16):
        self._n = 3  # state dimensions in use; the rest of _x, _P is spare capacity
        self._x, self._P = _blank(3 * max(capacity, 1))  # (N, 1) and (N, N)
        self._x[:3, 0] = np.asarray(origin, float)
        self._P[:3, :3] = np.diag(np.square(np.asarray(origin_sigma, float)))
        self._start = (self._x[:3, 0].copy(), self._P[:3, :3].copy(), self._x.shape[0] // 3)
        # what the filter was given, in order: (kind, a, b, v, R, live); kind ADD: submap b from parent a
        # at v; kind LOOP: z = v of T_a_b applied; live False: retracted (see without)
        self._journal: list[list] = []

    def _grow(self) -> None:
        x, P, n = self._x, self._P, self._n
        self._x, self._P = _blank(3 * ((x.shape[0] // 3) * 3 // 2 + 1))
        self._x[:n] = x[:n]
        self._P[:n, :n] = P[:n, :n]

    # --- state access -------------------------------------------------
    @property
    def n_submaps(self) -> int:
        return self._n // 3

    @property
    def x(self) -> np.ndarray:
        return self._x[:self._n, 0].copy()

    @property
    def P(self) -> np.ndarray:
        return self._P[:self._n, :self._n].copy()

    @property
    def covariance_nbytes(self) -> int:
        """Memory held by the covariance, spare capacity included."""
        return int(self._P.nbytes)

    def pose(self, i: int) -> np.ndarray:
        return self._x[3 * i:3 * i + 3, 0].copy()

    def poses(self) -> np.ndarray:
        return self._x[:self._n, 0].reshape(-1, 3).copy()

    def covariance(self, i: int, j: int | None = None) -> np.ndarray:
        j = i if j is None else j
        return self._P[3 * i:3 * i + 3, 3 * j:3 * j + 3].copy()

    # --- augmentation ---------------------------------------------------
    def add_submap(self, parent: int, T_parent_new, R) -> int:
        """Append ``m_new = m_parent (+) T_parent_new``; return its index."""
        r = np.asarray(T_parent_new, float)
        R = np.asarray(R, float)
        m_p = self.pose(parent)
        J1, J2 = se2.compose_jacobians(m_p, r)
        n = self._n
        if n + 3 > self._x.shape[0]:
            self._grow()
        P = self._P
        cross = J1 @ P[3 * parent:3 * parent + 3, :n]
        P[n:n + 3, :n] = cross
        P[:n, n:n + 3] = cross.T
        new = J1 @ self.covariance(parent) @ J1.T + J2 @ R @ J2.T
        P[n:n + 3, n:n + 3] = 0.5 * (new + new.T)
        self._x[n:n + 3, 0] = se2.compose(m_p, r)
        self._n = n + 3
        self._journal.append([ADD, int(parent), self.n_submaps - 1, r.copy(), R.copy(), True])
        return self.n_submaps - 1

    # --- relative measurements -------------------------------------------
    def predict_relative(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Predicted ``T_i_j = (-) m_i (+) m_j`` and its covariance ``H P H^T``, from the
        four 3x3 blocks of ``P`` that ``H`` touches (no dense 3 x 3k Jacobian)."""
        mi, mj = self.pose(i), self.pose(j)
        Ji, Jj = se2.between_jacobians(mi, mj)
        Pij = self.covariance(i, j)
        S = Ji @ self.covariance(i) @ Ji.T + Jj @ self.covariance(j) @ Jj.T
        S += Ji @ Pij @ Jj.T + Jj @ Pij.T @ Ji.T
        return se2.between(mi, mj), S

    def predict_relative_many(self, idx, j: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict_relative` for every submap in ``idx`` against ``j`` at once:
        ``(k, 3)`` predicted poses and ``(k, 3, 3)`` covariances (loop candidate screening)."""
        idx = np.asarray(idx, dtype=np.int64)
        return self._predict_pairs(idx, np.full(idx.shape, j, dtype=np.int64))

    def _predict_pairs(self, i: np.ndarray, j: np.ndarray, x=None, minus=None) -> tuple[np.ndarray, np.ndarray]:
        """Predicted ``T_i_j`` ``(k, 3)`` and ``H P H^T`` ``(k, 3, 3)`` for the pairs ``(i[n], j[n])``,
        from the four 3x3 blocks of ``P`` each pair touches (vectorised :meth:`predict_relative`).
        ``x`` (flat) and ``minus = (U, SI)`` evaluate them at a posterior not written yet: the state
        ``x`` with covariance ``P - U SI U^T`` (a Kalman update's, ``U = P H^T``, ``SI = S^-1``)."""
        P = self._P
        x = self._x[:, 0] if x is None else x
        mi, mj = x.reshape(-1, 3)[i], x.reshape(-1, 3)[j]
        c, s = np.cos(mi[:, 2]), np.sin(mi[:, 2])
        dx, dy = mj[:, 0] - mi[:, 0], mj[:, 1] - mi[:, 1]
        k = i.size
        Ji = np.zeros((k, 3, 3))
        Ji[:, 0, 0], Ji[:, 0, 1], Ji[:, 0, 2] = -c, -s, -s * dx + c * dy
        Ji[:, 1, 0], Ji[:, 1, 1], Ji[:, 1, 2] = s, -c, -c * dx - s * dy
        Ji[:, 2, 2] = -1.0
        Jj = np.zeros((k, 3, 3))
        Jj[:, 0, 0], Jj[:, 0, 1], Jj[:, 1, 0], Jj[:, 1, 1], Jj[:, 2, 2] = c, s, -s, c, 1.0
        ri, rj = 3 * i[:, None] + np.arange(3), 3 * j[:, None] + np.arange(3)
        Pii = P[ri[:, :, None], ri[:, None, :]]
        Pjj = P[rj[:, :, None], rj[:, None, :]]
        Pij = P[ri[:, :, None], rj[:, None, :]]
        if minus is not None:
            U, SI = minus
            Ui, Uj = U[ri], U[rj]
            Pii, Pjj = Pii - Ui @ SI @ Ui.transpose(0, 2, 1), Pjj - Uj @ SI @ Uj.transpose(0, 2, 1)
            Pij = Pij - Ui @ SI @ Uj.transpose(0, 2, 1)
        cross = Ji @ Pij @ Jj.transpose(0, 2, 1)
        S = Ji @ Pii @ Ji.transpose(0, 2, 1) + Jj @ Pjj @ Jj.transpose(0, 2, 1) + cross + cross.transpose(0, 2, 1)
        z = np.stack([c * dx + s * dy, -s * dx + c * dy, se2.wrap(mj[:, 2] - mi[:, 2])], axis=1)
        return z, S

    def gate_many(self, i, j, z, R, probability: float = 0.999, x=None, minus=None) -> np.ndarray:
        """:meth:`gate` for many measurements at once: ``i``, ``j`` ``(k,)``, ``z`` ``(k, 3)``,
        ``R`` ``(k, 3, 3)``; whether each passes (re-checking every accepted loop after an update);
        ``x``, ``minus``: at a posterior not written yet (:meth:`_predict_pairs`)."""
        i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
        if i.size == 0:
            return np.zeros(0, dtype=bool)
        z_hat, S = self._predict_pairs(i, j, x, minus)
        y = np.asarray(z, float) - z_hat
        y[:, 2] = se2.wrap(y[:, 2])
        d2 = np.einsum("ni,ni->n", y, np.linalg.solve(S + np.asarray(R, float), y[:, :, None])[:, :, 0])
        return d2 <= chi2_bound(probability)

    def gate(self, i: int, j: int, z, R, probability: float = 0.999) -> GateResult:
        """Chi-square test (3 dof) of measurement ``z`` of ``T_i_j`` with covariance ``R``."""
        z_hat, S0 = self.predict_relative(i, j)
        y = np.asarray(z, float) - z_hat
        y[2] = se2.wrap(y[2])
        S = S0 + np.asarray(R, float)
        d2 = float(y @ np.linalg.solve(S, y))
        thr = chi2_bound(probability)
        return GateResult(d2 <= thr, d2, thr, y)

    def update_relative(self, i: int, j: int, z, R, probability: float = 0.999,
                        iterations: int = 10, tolerance: float = 1e-6, keep=None, gated: bool = True) -> GateResult:
        """Gate, then (if accepted) apply the iterated EKF update (Bell & Cathey 1993) for ``z = T_i_j``.

        One linearised update with a heading error of several degrees bends the submap chain
        instead of rotating it; the IEKF relinearises ``h`` at each iterate
        ``x_{k+1} = x0 + K_k (z (-) h(x_k) - H_k (x0 - x_k))`` until the step is below
        ``tolerance`` (m and rad), then takes ``P`` from the last linearisation. A small
        correction converges in one step: the plain EKF update.

        ``keep = (i, j, z, R)`` arrays of measurements applied before: the update is applied only if
        none of those that pass their gate now would fail it at the posterior (``broken`` counts them
        otherwise), checked on the posterior's 3x3 blocks before anything is written, so a refused
        update costs no copy of ``P``. ``gated=False`` applies ``z`` whatever its own gate says (the
        earlier measurements are still checked).
        """
        g = self.gate(i, j, z, R, probability)
        if not gated:
            g = dataclasses.replace(g, accepted=True)
        if not g.accepted:
            return g
        n = self._n
        zc = np.asarray(z, float).reshape(3, 1)
        R = np.asarray(R, float)
        x0 = self._x[:n].copy()
        xi = x0.copy()  # the linearisation point; the update below is taken at the last one
        for _ in range(max(iterations, 1) - 1):
            blocks, hx = self._linearise(xi, i, j)
            new = x0 + self._gain_step(zc, hx, blocks, R, x0 - xi)
            if float(np.max(np.abs(new - xi))) < tolerance:
                break
            xi = new
        blocks, hx = self._linearise(xi, i, j)
        if keep is not None and len(keep[0]):
            broken = self._broken(keep, probability, zc, hx, blocks, R, x0 - xi)
            if broken.size:
                return dataclasses.replace(g, accepted=False, broken_ids=tuple(int(b) for b in broken))
        self._update(zc, hx, blocks, R, x0 - xi)
        self._wrap_headings()
        self._journal.append([LOOP, int(i), int(j), zc[:, 0].copy(), R.copy(), True])
        return dataclasses.replace(g, entry=len(self._journal) - 1)

    def without(self, entries) -> "SubmapEKF":
        """A new filter: this one's journal replayed from the start without the loop updates
        ``entries`` (journal entries, :attr:`GateResult.entry`), which it keeps, marked retracted, so
        every other entry keeps its number. Each loop is applied again as it was (the iterated update,
        no gate): O(loops x n^2), for the rare loop found wrong after the fact."""
        drop = {int(e) for e in entries}
        if any(not (0 <= e < len(self._journal)) or self._journal[e][0] != LOOP for e in drop):
            raise ValueError(f"not loop entries of the journal: {sorted(drop)}")
        x0, P0, capacity = self._start
        new = SubmapEKF(capacity=capacity)
        new._x[:3, 0], new._P[:3, :3] = x0, P0
        for k, (kind, a, b, v, R, live) in enumerate(self._journal):
            if kind == ADD:
                new.add_submap(a, v, R)
            elif live and k not in drop:
                new.update_relative(a, b, v, R, gated=False)
            else:  # a place holder, so that entry numbers stay
                new._journal.append([LOOP, a, b, v, R, False])
        return new

    def adopt(self, other: "SubmapEKF") -> None:
        """Become ``other`` (a filter from :meth:`without`, updated further): the objects holding this
        filter see the new state."""
        self.__dict__.update(other.__dict__)

    def _gain_step(self, z, hx, blocks, R, dx) -> np.ndarray:
        """One Gauss-Newton step of the iterated update: ``K_i (y_i - H_i dx)`` at the iterate
        ``x_i`` (``hx`` and ``blocks`` taken there, ``dx = x_prior - x_i``); ``P`` is not changed."""
        n = self._n
        PHt, S = _gain_terms(self._P[:n, :n], blocks, R)
        y = _residual(z, hx) - _jacobian_times(blocks, dx)
        return PHt @ np.linalg.solve(S, y)

    def _update(self, z, hx, blocks, R, dx) -> None:
        """The update linearised at ``x_i`` (``hx``, ``blocks`` and ``dx`` as in :meth:`_gain_step`):
        ``x <- x_prior + K (y - H dx)`` and the Joseph form ``(I - KH) P (I - KH)^T + K R K^T``.

        Expanded with ``PHt = P H^T`` and ``S = H P H^T + R`` the Joseph form is
        ``P - K PHt^T - PHt K^T + K S K^T``, O(n^2) with ``PHt`` built from the touched block
        columns only, in one pass over ``P`` (:func:`_joseph_fused`); the dense form is O(n^3)."""
        n = self._n
        P = self._P[:n, :n]
        PHt, S = _gain_terms(P, blocks, R)
        K = PHt @ np.linalg.inv(S)
        y = _residual(z, hx) - _jacobian_times(blocks, dx)
        self._x[:n] += K @ y
        _joseph_fused(P, K, PHt, K @ S)

    def _broken(self, keep, probability, zc, hx, blocks, R, dx) -> np.ndarray:
        """Which of ``keep`` (positions) pass their gates now and would fail them after this update."""
        n = self._n
        U, S = _gain_terms(self._P[:n, :n], blocks, R)
        SI = np.linalg.inv(S)
        y = _residual(zc, hx) - _jacobian_times(blocks, dx)
        x = self._x[:, 0].copy()
        x[:n] += (U @ SI @ y)[:, 0]
        x[2:n:3] = se2.wrap(x[2:n:3])
        after = self.gate_many(*keep, probability, x=x, minus=(U, SI))
        failing = np.flatnonzero(~after)  # usually none: only these need their gate before the update
        before = self.gate_many(*(a[failing] for a in keep), probability)
        return failing[before]

    @staticmethod
    def _linearise(x, i: int, j: int):
        mi, mj = x[3 * i:3 * i + 3, 0], x[3 * j:3 * j + 3, 0]
        Ji, Jj = se2.between_jacobians(mi, mj)
        return [(3 * i, Ji), (3 * j, Jj)], se2.between(mi, mj).reshape(3, 1)

    def _wrap_headings(self) -> None:
        self._x[2:self._n:3, 0] = se2.wrap(self._x[2:self._n:3, 0])

    # --- checkpoints (hslam.runner.checkpoint) ---------------------------------------------------
    def to_state(self) -> dict:
        """The state and covariance, spare capacity included (so a resumed filter grows as this one would)."""
        J = self._journal
        return {"n": self._n, "x": self._x, "P": self._P,
                "start": {"x": self._start[0], "P": self._start[1], "capacity": int(self._start[2])},
                "journal": {"kind": np.array([e[0] for e in J], dtype=np.int64),
                            "a": np.array([e[1] for e in J], dtype=np.int64),
                            "b": np.array([e[2] for e in J], dtype=np.int64),
                            "v": np.array([e[3] for e in J], dtype=np.float64).reshape(-1, 3),
                            "R": np.array([e[4] for e in J], dtype=np.float64).reshape(-1, 3, 3),
                            "live": np.array([e[5] for e in J], dtype=bool)}}

    def restore(self, f) -> None:
        x = f.array("x", np.float64, (None, 1))
        n = f.integer("n", low=3)
        f.check(n % 3 == 0 and n <= x.shape[0] and x.shape[0] % 3 == 0, "n", f"{n} does not fit a state of {x.shape[0]}")
        P = f.array("P", np.float64, (x.shape[0], x.shape[0]))
        f.check(np.allclose(P, P.T) and (np.diag(P) > 0).all(), "P", "not a symmetric covariance")
        self._x, self._P = x, P  # copies of the checkpoint's arrays
        self._n = n
        s = f.section("start")
        self._start = (s.array("x", np.float64, (3,)), s.array("P", np.float64, (3, 3)), int(s.integer("capacity", low=1)))
        j = f.section("journal")
        kind = j.array("kind", np.int64, (None,))
        m = len(kind)
        a, b = j.array("a", np.int64, (m,)), j.array("b", np.int64, (m,))
        v, R, live = j.array("v", np.float64, (m, 3)), j.array("R", np.float64, (m, 3, 3)), j.array("live", bool, (m,))
        j.check(np.isin(kind, (ADD, LOOP)).all() and ((a >= 0) & (a < n // 3) & (b >= 0) & (b < n // 3)).all()
                and int((kind == ADD).sum()) == n // 3 - 1, "kind", "not a journal of this filter's submaps")
        self._journal = [[int(kind[k]), int(a[k]), int(b[k]), v[k], R[k], bool(live[k])] for k in range(m)]

