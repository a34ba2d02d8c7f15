r"""Hildreth's procedure (Hildreth 1957), compiled: the solver the thesis embeds for its QPs (2.18), (3.9),
(6.23) and those of sections 6.3.2 and 6.4 (the thesis cites the procedure without stating it).

.. math::

    \min_z \tfrac12 z^TPz + q^Tz \quad \text{s.t.} \quad Mz \le \gamma

Dual coordinate ascent on :math:`\lambda \ge 0`: with :math:`H = MP^{-1}M^T`,
:math:`d = \gamma + MP^{-1}q`, each sweep sets
:math:`\lambda_i = \max(0, -(d_i + \sum_{j\ne i} H_{ij}\lambda_j)/H_{ii})`;
then :math:`z = -P^{-1}(q + M^T\lambda)`.

Three layers, each problem by problem in compiled loops:

* :func:`hildreth`: the sweeps alone, on any batch (the procedure as Hildreth states it);
* :func:`_qp_one`: the shield's QP in the form ``A z >= b``, ``lo <= z <= hi``: a row that
  no point of the bounds satisfies certifies infeasibility without a sweep; otherwise the first
  sweeps, then, for a problem they do not settle, the exact dual active-set solve
  (:mod:`shields.active_set`): the optimum, or a certificate of infeasibility (where the
  multipliers would diverge); the sweeps go on only when that solve runs out of steps;
* :func:`project_batch`: the whole projection of :class:`shields.solvers.HildrethSolver`
  (the agent's action kept when it holds, the scaling of the actions by their bounds and
  of the rows by their norms, the QP, the restoration of an infeasible problem, the row
  violations), one call for one problem or thousands, so that a problem's answer does not
  depend on its batch.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from safe_envs.types import Array, BoolArray, IntArray
from shields.active_set import max_iter_bound, restore_one, solve_one
from shields.problem import feasible, held, out_of_reach, row_violations, scaled

__all__ = ["hildreth", "project_batch", "qp", "QP_STATUS", "PROJECT_STATUS"]


#: the statuses of :func:`_qp_one`'s codes
QP_STATUS = (
    "solved (no active row)",
    "solved",
    "infeasible",
    "infeasible (certified after the first sweeps)",
    "solved (max sweeps)",
    "infeasible (a row cannot hold within the bounds)",
)
_RESTORED = ("", "; restored (restoration (solved))", "; restored (restoration (failed))")
#: the statuses of :func:`project_batch`'s codes: ``3 * qp code + restoration`` (0 none, 1 solved, 2 failed)
PROJECT_STATUS = np.array([s + r for s in QP_STATUS for r in _RESTORED], dtype=object)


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
def _qp_one(
    P: Array, Pinv: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array,
    first: int, max_iter: int, tol: float, feas_tol: float, z: Array,
) -> tuple[int, int]:  # fmt: skip
    r""":math:`\min \tfrac12 z^TPz + q^Tz` s.t. :math:`Az \ge b`, :math:`lo \le z \le hi` (module docstring),
    clipped to the bounds into ``z``; returns (code of :data:`QP_STATUS` (1 to 5), sweeps).

    A row that cannot hold anywhere within the bounds (:func:`shields.problem.out_of_reach`) certifies
    infeasibility at once (code 5, the unconstrained optimum clipped, no sweep). Otherwise the rows
    and the finite bounds as ``M z <= g``; ``first`` sweeps, then the exact solve of a
    problem they do not settle; its code 1 certifies infeasibility, its code 2 (out of steps) lets
    the sweeps go on up to ``max_iter``.
    """
    k, n = A.shape
    if out_of_reach(A, b, lo, hi, feas_tol):  # certified without a sweep
        for r in range(n):
            acc = 0.0
            for c in range(n):
                acc -= Pinv[r, c] * q[c]
            z[r] = min(max(acc, lo[r]), hi[r])
        return 5, 0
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
    conv, sweeps = _sweep_one(Pinv, q, M, g, lam, z, min(first, max_iter), tol)
    code = 1
    if conv:
        code = 1 if feasible(z, A, b, lo, hi, feas_tol) else 2
    else:
        z_ex = np.empty(n)
        exact, _ = solve_one(P, q, A, b, lo, hi, z_ex, max_iter_bound(n, k))
        if exact == 1:  # the multipliers of an infeasible problem diverge: certified, no more sweeps
            code = 3
        elif exact == 0:
            z[:] = z_ex
            code = 1 if feasible(z, A, b, lo, hi, feas_tol) else 2
        else:  # the exact method ran out of steps: sweep on
            if max_iter - sweeps > 0:
                conv, more = _sweep_one(Pinv, q, M, g, lam, z, max_iter - sweeps, tol)
                sweeps += more
            ok = feasible(z, A, b, lo, hi, feas_tol)
            code = (1 if conv else 4) if ok else 2
    for j in range(n):
        z[j] = min(max(z[j], lo[j]), hi[j])
    return code, sweeps


def qp(
    P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array,
    first: int, max_iter: int, tol: float, feas_tol: float,
) -> tuple[Array, str, bool, int]:  # fmt: skip
    """:func:`_qp_one` on one problem: ``(z, status, solved, sweeps)``."""
    f = np.ascontiguousarray
    P = f(P, dtype=np.float64)
    z = np.empty(q.shape[0])
    code, sweeps = _qp_one(
        P, f(np.linalg.inv(P)), f(q), f(A), f(b), f(lo), f(hi), int(first), int(max_iter), float(tol),
        float(feas_tol), z,
    )  # fmt: skip
    return z, QP_STATUS[code], code in (1, 4), int(sweeps)


@numba.njit(cache=True)
def _project_one(
    u_ref: Array, A: Array, b: Array, lo: Array, hi: Array, c: Array, s: Array, P: Array, Pinv: Array,
    zlo: Array, zhi: Array, first: int, max_iter: int, tol: float, feas_tol: float, eps: float, free_tol: float,
    rho: float, u: Array, slack: Array,
) -> tuple[int, bool, int]:  # fmt: skip
    """One projection (see :func:`project_batch`) into ``u`` and ``slack``; returns (status code, feasible,
    sweeps)."""
    m = u_ref.shape[0]
    if held(u_ref, A, b, lo, hi):
        u[:] = u_ref
        slack[:] = 0.0
        return 0, True, 0
    q, An, bn, impossible = scaled(u_ref, A, b, c, s, P, eps, free_tol, zlo, zhi)
    z = np.empty(m)
    for j in range(m):  # the unconstrained optimum -P^-1 q (P diagonal)
        z[j] = -q[j] / P[j, j]
    if feasible(z, An, bn, zlo, zhi, feas_tol):
        code, sweeps = 0, 0
    else:
        code, sweeps = _qp_one(P, Pinv, q, An, bn, zlo, zhi, first, max_iter, tol, feas_tol, z)
    certified = (code == 1 or code == 4 or code == 0) and not impossible
    restored = 0
    if not certified:
        st, _ = restore_one(P, q, An, bn, zlo, zhi, rho, z, max_iter_bound(m + An.shape[0], An.shape[0]))
        for j in range(m):
            z[j] = min(max(z[j], zlo[j]), zhi[j])
        restored = 1 if st == 0 and np.all(np.isfinite(z)) else 2
    for j in range(m):
        u[j] = min(max(c[j] + s[j] * z[j], lo[j]), hi[j])
    row_violations(u, A, b, eps, slack)
    return 3 * code + restored, certified, sweeps


@numba.njit(cache=True)
def _project_many(
    u_ref: Array, A: Array, b: Array, lo: Array, hi: Array, c: Array, s: Array, P: Array, Pinv: Array,
    zlo: Array, zhi: Array, first: int, max_iter: int, tol: float, feas_tol: float, eps: float, free_tol: float,
    rho: float,
) -> tuple[Array, BoolArray, IntArray, Array, IntArray]:  # fmt: skip
    B, k, m = A.shape
    u = np.empty((B, m))
    slack = np.empty((B, k))
    code = np.empty(B, dtype=np.int64)
    feasible = np.empty(B, dtype=np.bool_)
    sweeps = np.empty(B, dtype=np.int64)
    for i in range(B):
        code[i], feasible[i], sweeps[i] = _project_one(
            u_ref[i], A[i], b[i], lo, hi, c, s, P, Pinv, zlo, zhi, first, max_iter, tol, feas_tol, eps,
            free_tol, rho, u[i], slack[i],
        )  # fmt: skip
    return u, feasible, code, slack, sweeps


def project_batch(
    u_ref: Array, A: Array, b: Array, lo: Array, hi: Array, scaling: Any,
    first: int, max_iter: int, tol: float, feas_tol: float, eps: float, free_tol: float, rho: float,
) -> tuple[Array, BoolArray, IntArray, Array, IntArray]:  # fmt: skip
    """The projections of B agent actions ``u_ref`` (B, m) onto ``A u >= b`` (B, k, m), ``lo <= u <= hi``
    with Hildreth's QP, one compiled loop: ``(u (B, m), feasible (B,), status code (B,) of
    :data:`PROJECT_STATUS`, slack (B, k) the row violations (units of u), sweeps (B,))``.

    ``scaling`` is the bounds' scaling of :mod:`shields.solvers` (``c``, ``s``, the diagonal ``P``, the
    scaled bounds); the tolerances and the restoration weight ``rho`` are those of that module.
    """
    f = np.ascontiguousarray
    return _project_many(
        f(u_ref, dtype=np.float64), f(A, dtype=np.float64), f(b, dtype=np.float64), f(lo), f(hi),
        scaling.c, scaling.s, scaling.P, scaling.Pinv, scaling.zlo, scaling.zhi,
        int(first), int(max_iter), float(tol), float(feas_tol), float(eps), float(free_tol), float(rho),
    )  # fmt: skip
