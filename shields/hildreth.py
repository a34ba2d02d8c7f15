r"""Hildreth's procedure (Hildreth 1957), compiled: the solver the thesis embeds for its QPs (2.18), (3.9),
(6.23) and those of sections 6.3.2 and 6.4 (the thesis cites the procedure without stating it).

.. math::

    \min_z \tfrac12 z^TPz + q^Tz \quad \text{s.t.} \quad Mz \le \gamma

Dual coordinate ascent on :math:`\lambda \ge 0`: with :math:`H = MP^{-1}M^T`,
:math:`d = \gamma + MP^{-1}q`, each sweep sets
:math:`\lambda_i = \max(0, -(d_i + \sum_{j\ne i} H_{ij}\lambda_j)/H_{ii})`;
then :math:`z = -P^{-1}(q + M^T\lambda)`.

Two layers, each problem by problem in compiled loops:

* :func:`hildreth`: the sweeps alone, on any batch (the procedure as Hildreth states it);
* :func:`qp_one`: the shield's QP in the form ``A z >= b``, ``lo <= z <= hi``: a row that no point of
  the bounds satisfies certifies infeasibility without a sweep; otherwise the sweeps, until they settle
  or run out. Its answer is the solver's: the projection around it (the agent's action kept when it
  holds, the scaling, the restoration of an infeasible problem) is every solver's
  (:mod:`shields.projection`).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from safe_envs.types import Array, BoolArray, IntArray
from shields.problem import feasible, out_of_reach

__all__ = ["hildreth", "qp_one", "qp", "QP_STATUS"]


#: the statuses of :func:`_qp_one`'s codes
QP_STATUS = (
    "solved (no active row)",
    "solved",
    "infeasible",
    "solved (max sweeps)",
    "infeasible (a row cannot hold within the bounds)",
)


def hildreth(
    P: Array, q: Array, M: Array, gamma: Array, max_iter: int = 2000, tol: float = 1e-12, lam0: Array | None = None
) -> tuple[Array, Array, Array, Any]:
    r"""Hildreth's procedure (module docstring) for :math:`\min \tfrac12 z^TPz + q^Tz` s.t. :math:`Mz \le \gamma`.

    Shapes: ``P`` (…, n, n), ``q`` (…, n), ``M`` (…, k, n), ``gamma`` (…, k), any
    leading batch axes; ``lam0`` warm-starts the multipliers. Each problem sweeps
    until it has converged or made ``max_iter`` sweeps. Returns ``(z, lam, converged,
    sweeps)``, ``sweeps`` per problem (an int for a single problem).
    """
    P, q, M, gamma = (np.asarray(v, dtype=np.float64) for v in (P, q, M, gamma))
    lead = q.shape[:-1]
    n, k = q.shape[-1], gamma.shape[-1]
    Pinv = np.linalg.inv(P)
    lam = np.zeros(lead + (k,)) if lam0 is None else np.array(lam0, dtype=np.float64)

    def rows(v: npt.ArrayLike, *shape: int) -> Array:
        return np.ascontiguousarray(np.broadcast_to(v, lead + shape).reshape((-1,) + shape))

    z, lam, converged, sweeps = _hildreth_sweeps(
        rows(Pinv, n, n), rows(q, n), rows(M, k, n), rows(gamma, k), rows(lam, k), int(max_iter), float(tol)
    )
    if not lead:
        return z[0], lam[0], converged[0], int(sweeps[0])
    return z.reshape(lead + (n,)), lam.reshape(lead + (k,)), converged.reshape(lead), sweeps.reshape(lead)


@numba.njit(cache=True)
def _primal(Pinv: Array, q: Array, M: Array, lam: Array, out: Array) -> None:
    """z = -P^-1 (q + M^T lam) of one problem, into ``out``."""
    n, k = q.shape[0], lam.shape[0]
    mt = np.empty(n)  # q + M^T lam
    for c in range(n):
        acc = q[c]
        for i in range(k):
            acc += M[i, c] * lam[i]
        mt[c] = acc
    for r in range(n):
        acc = 0.0
        for c in range(n):
            acc += Pinv[r, c] * mt[c]
        out[r] = -acc


@numba.njit(cache=True)
def _dual(Pinv: Array, q: Array, M: Array, gamma: Array) -> tuple[Array, Array]:
    """H = M P^-1 M^T and d = gamma + M P^-1 q of one problem."""
    k, n = M.shape
    MPi = np.zeros((k, n))
    for i in range(k):
        for c in range(n):
            acc = 0.0
            for j in range(n):
                acc += M[i, j] * Pinv[j, c]
            MPi[i, c] = acc
    H = np.empty((k, k))
    d = np.empty(k)
    for i in range(k):
        acc = gamma[i]
        for c in range(n):
            acc += MPi[i, c] * q[c]
        d[i] = acc
        for j in range(k):
            acc = 0.0
            for c in range(n):
                acc += MPi[i, c] * M[j, c]
            H[i, j] = acc
    return H, d


@numba.njit(cache=True)
def _sweep_one(
    Pinv: Array, q: Array, M: Array, gamma: Array, lam: Array, z: Array, max_iter: int, tol: float
) -> tuple[bool, int]:
    """Sweeps of one problem from the multipliers ``lam`` (updated in place), the primal iterate into ``z``;
    returns (converged, sweeps).

    A problem stops when its primal iterate is feasible (1e-10), has settled (relative ``tol``) and
    satisfies complementary slackness (1e-12): with parallel rows (a scalar input and its bounds)
    the dual is singular and its multipliers may keep trading weight forever.
    """
    k, n = M.shape
    H, d = _dual(Pinv, q, M, gamma)
    z_new = np.empty(n)
    _primal(Pinv, q, M, lam, z)
    sweeps, converged = 0, False
    while sweeps < max_iter and not converged:
        sweeps += 1
        for i in range(k):
            acc = d[i]
            for j in range(k):
                acc += H[i, j] * lam[j]
            w = -(acc - H[i, i] * lam[i])
            lam[i] = max(0.0, w / H[i, i]) if H[i, i] > 0.0 else 0.0
        _primal(Pinv, q, M, lam, z_new)
        step, size = 0.0, 0.0
        for r in range(n):
            step = max(step, abs(z_new[r] - z[r]))
            size = max(size, abs(z_new[r]))
        worst_gap, worst_slack = -np.inf, 0.0
        for i in range(k):
            gap = -gamma[i]
            for c in range(n):
                gap += M[i, c] * z_new[c]
            worst_gap = max(worst_gap, gap)
            worst_slack = max(worst_slack, abs(lam[i] * gap))
        converged = step <= tol * (1.0 + size) and worst_slack <= 1e-12 and worst_gap <= 1e-10
        z[:] = z_new
    return converged, sweeps


@numba.njit(cache=True)
def _hildreth_sweeps(
    Pinv: Array, q: Array, M: Array, gamma: Array, lam0: Array, max_iter: int, tol: float
) -> tuple[Array, Array, BoolArray, IntArray]:
    """:func:`_sweep_one` problem by problem: (B, ...) arrays in, (z, lam, converged, sweeps) out."""
    B, k, n = M.shape
    z = np.empty((B, n))
    lam = lam0.copy()
    converged = np.zeros(B, dtype=np.bool_)
    sweeps = np.zeros(B, dtype=np.int64)
    for b in range(B):
        converged[b], sweeps[b] = _sweep_one(Pinv[b], q[b], M[b], gamma[b], lam[b], z[b], max_iter, tol)
    return z, lam, converged, sweeps


@numba.njit(cache=True)
def qp_one(
    P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array, max_iter: int, tol: float, feas_tol: float,
    z: Array,
) -> tuple[int, int]:  # fmt: skip
    r""":math:`\min \tfrac12 z^TPz + q^Tz` s.t. :math:`Az \ge b`, :math:`lo \le z \le hi` (module docstring),
    clipped to the bounds into ``z``; returns (code of :data:`QP_STATUS` (1 to 4), sweeps).

    A row that cannot hold anywhere within the bounds (:func:`shields.problem.out_of_reach`) certifies
    infeasibility at once (code 4, the unconstrained optimum clipped, no sweep). Otherwise the rows and the
    finite bounds as ``M z <= g``, swept until they settle or ``max_iter`` sweeps: code 1 when the answer
    holds within ``feas_tol`` and settled, 3 when it holds but the sweeps ran out, 2 when it does not hold
    (the multipliers of an infeasible problem diverge, and the sweeps run out).
    """
    k, n = A.shape
    Pinv = np.linalg.inv(P)
    if out_of_reach(A, b, lo, hi, feas_tol):  # certified without a sweep
        for r in range(n):
            acc = 0.0
            for c in range(n):
                acc -= Pinv[r, c] * q[c]
            z[r] = min(max(acc, lo[r]), hi[r])
        return 4, 0
    n_up = 0
    for j in range(n):
        n_up += (1 if np.isfinite(hi[j]) else 0) + (1 if np.isfinite(lo[j]) else 0)
    M = np.zeros((k + n_up, n))
    g = np.empty(k + n_up)
    for i in range(k):
        for j in range(n):
            M[i, j] = -A[i, j]
        g[i] = -b[i]
    r = k
    for j in range(n):  # upper bounds, then lower bounds
        if np.isfinite(hi[j]):
            M[r, j], g[r] = 1.0, hi[j]
            r += 1
    for j in range(n):
        if np.isfinite(lo[j]):
            M[r, j], g[r] = -1.0, -lo[j]
            r += 1
    lam = np.zeros(k + n_up)
    conv, sweeps = _sweep_one(Pinv, q, M, g, lam, z, max_iter, tol)
    for j in range(n):
        z[j] = min(max(z[j], lo[j]), hi[j])
    if not feasible(z, A, b, lo, hi, feas_tol):
        return 2, sweeps
    return (1 if conv else 3), sweeps


def qp(
    P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array, max_iter: int, tol: float, feas_tol: float
) -> tuple[Array, str, bool, int]:
    """:func:`qp_one` on one problem: ``(z, status, solved, sweeps)``."""
    f = np.ascontiguousarray
    z = np.empty(q.shape[0])
    code, sweeps = qp_one(
        f(P, dtype=np.float64), f(q), f(A), f(b), f(lo), f(hi), int(max_iter), float(tol), float(feas_tol), z
    )
    return z, QP_STATUS[code], code in (1, 3), int(sweeps)
