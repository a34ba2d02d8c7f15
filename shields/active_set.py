r"""An exact QP solver for small dense problems: Goldfarb and Idnani's dual active-set method, compiled.

.. math::

    \min_z \tfrac12 z^TPz + q^Tz \quad \text{s.t.} \quad Az \ge b,\; lo \le z \le hi

with :math:`P` symmetric positive definite (Goldfarb & Idnani, "A numerically
stable dual method for solving strictly convex quadratic programs", Math.
Programming 27, 1983). The method starts at the unconstrained optimum and adds
the most violated row at each step, dropping rows whose multiplier would turn
negative, so every iterate is the optimum of the rows in its working set; it
ends at the optimum in finitely many steps, or proves the rows and bounds
infeasible (no step direction and no row to drop).

The shields' problems have a few inputs and a few rows, thousands at a time:
:func:`solve_qp_batch` solves them in one compiled loop (problem by problem,
each as :func:`solve_qp` solves it alone). Numerics: the problem is solved in
the coordinates :math:`y = L^Tz` (:math:`P = LL^T`) where the objective is
:math:`\tfrac12\|y\|^2`; rows are normalized there, and the projections onto
the working set use a Gram-Schmidt basis recomputed (with reorthogonalization)
at every step, which keeps the method stable for the restoration problem's
:math:`10^6` weights.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from safe_envs.types import Array, IntArray

__all__ = ["STATUS", "solve_qp", "solve_qp_batch", "restore_qp_batch", "solve_one", "restore_one", "max_iter_bound"]


#: status codes of the solver: 0 solved, 1 infeasible (certified), 2 out of iterations
STATUS = ("solved", "infeasible", "max iterations")
#: a row is violated when it misses by more than this (normalized rows, y coordinates) times 1 + |b|
VIOLATION_TOL = 1e-11
#: a new row is dependent on the working set when its squared distance to their span is below this
DEPENDENT_TOL = 1e-24


@numba.njit(cache=True)
def _dot(a: Array, b: Array) -> float:
    """sum_c a[c] b[c], summed in order (as ``np.sum(a * b)``, without the temporary array)."""
    s = 0.0
    for c in range(a.shape[0]):
        s += a[c] * b[c]
    return s


@numba.njit(cache=True)
def _cholesky(P: Array, L: Array) -> bool:
    """Lower-triangular L with P = L L^T into ``L``; False when P is not positive definite."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = P[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@numba.njit(cache=True)
def _forward(L: Array, v: Array, out: Array) -> None:
    """out = L^-1 v (L lower triangular)."""
    n = L.shape[0]
    for i in range(n):
        s = v[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]


@numba.njit(cache=True)
def _backward_t(L: Array, v: Array, out: Array) -> None:
    """out = L^-T v (L lower triangular)."""
    n = L.shape[0]
    for i in range(n - 1, -1, -1):
        s = v[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@numba.njit(cache=True)
def _project_out(C: Array, W: Array, nw: int, start: int, a: Array, Q: Array, R: Array, d: Array, r: Array) -> None:
    """Split ``a`` against the rows ``C[W[:nw]]``: ``d`` its part orthogonal to their span, ``r`` its
    coefficients on them (a = d + sum r_i C[W[i]]). Gram-Schmidt basis Q (nw, n), R upper triangular.

    Row ``i`` of Q and column ``i`` of R depend on ``W[:i + 1]`` alone: those of the rows before
    ``start`` are kept from the last call (their working set is the same), the others computed."""
    n = a.shape[0]
    for i in range(start, nw):
        for c in range(n):
            Q[i, c] = C[W[i], c]
        for j in range(i):
            R[j, i] = 0.0
        for _sweep in range(2):  # modified Gram-Schmidt, reorthogonalized
            for j in range(i):
                s = 0.0
                for c in range(n):
                    s += Q[j, c] * Q[i, c]
                R[j, i] += s
                for c in range(n):
                    Q[i, c] -= s * Q[j, c]
        nrm = 0.0
        for c in range(n):
            nrm += Q[i, c] * Q[i, c]
        nrm = np.sqrt(nrm)
        R[i, i] = nrm
        for c in range(n):
            Q[i, c] /= nrm
    for c in range(n):
        d[c] = a[c]
    v = np.zeros(nw)
    for _sweep in range(2):
        for j in range(nw):
            s = 0.0
            for c in range(n):
                s += Q[j, c] * d[c]
            v[j] += s
            for c in range(n):
                d[c] -= s * Q[j, c]
    for i in range(nw - 1, -1, -1):  # R r = v
        s = v[i]
        for k in range(i + 1, nw):
            s -= R[i, k] * r[k]
        r[i] = s / R[i, i]


@numba.njit(cache=True)
def solve_one(P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array, z: Array, max_iter: int) -> tuple[int, int]:
    """One problem (see the module docstring) into ``z``; returns (status code, steps)."""
    n, k = q.shape[0], A.shape[0]
    L = np.zeros((n, n))
    if not _cholesky(P, L):
        for c in range(n):
            z[c] = np.nan
        return 1, 0
    # every constraint as a row c^T z >= e: A, then the finite lower and upper bounds
    K = k
    for c in range(n):
        K += np.isfinite(lo[c]) + np.isfinite(hi[c])
    C = np.zeros((K, n))
    e = np.zeros(K)
    for j in range(k):
        for c in range(n):
            C[j, c] = A[j, c]
        e[j] = b[j]
    j = k
    for c in range(n):
        if np.isfinite(lo[c]):
            C[j, c], e[j] = 1.0, lo[c]
            j += 1
        if np.isfinite(hi[c]):
            C[j, c], e[j] = -1.0, -hi[c]
            j += 1
    # y = L^T z: rows c^T L^-T y >= e, normalized; objective 1/2 |y|^2 + (L^-1 q)^T y
    Ct = np.zeros((K, n))
    live = np.ones(K, dtype=np.bool_)
    impossible = False
    for j in range(K):  # (element loops: row views cost more than the arithmetic here)
        nrm = 0.0
        for i in range(n):  # row j of C L^-T, and its squared norm summed in order
            s = C[j, i]
            for c in range(i):
                s -= L[i, c] * Ct[j, c]
            Ct[j, i] = s / L[i, i]
            nrm += Ct[j, i] * Ct[j, i]
        nrm = np.sqrt(nrm)
        if nrm > 0.0:
            for c in range(n):
                Ct[j, c] /= nrm
            e[j] /= nrm
        else:  # an input-free row 0 >= e
            live[j] = False
            impossible = impossible or e[j] > VIOLATION_TOL
    y = np.zeros(n)
    _forward(L, q, y)
    y = -y
    W = np.zeros(n, dtype=np.int64)  # the working set (independent rows: at most n)
    lam = np.zeros(n)
    inw = np.zeros(K, dtype=np.bool_)
    Q, R = np.zeros((n, n)), np.zeros((n, n))
    d, r = np.zeros(n), np.zeros(n)
    nw, nq, steps, status = 0, 0, 0, 0  # nq: the rows of Q, R still those of W[:nq]
    while True:
        p, worst = -1, 0.0
        for j in range(K):  # the most violated row
            if live[j] and not inw[j]:
                s = _dot(Ct[j], y) - e[j]
                if s < -VIOLATION_TOL * (1.0 + abs(e[j])) and s < worst:
                    p, worst = j, s
        if p < 0:
            break
        lam_p, s_p = 0.0, worst
        added = False
        while not added:
            if steps >= max_iter:
                status = 2
                break
            steps += 1
            _project_out(Ct, W, nw, nq, Ct[p], Q, R, d, r)
            nq = nw
            dd = _dot(d, d)
            t1 = -s_p / dd if dd > DEPENDENT_TOL else np.inf  # step to satisfy row p
            t2, drop = np.inf, -1
            for i in range(nw):  # step until a multiplier reaches zero
                if r[i] > 0.0 and lam[i] / r[i] < t2:
                    t2, drop = lam[i] / r[i], i
            if t1 == np.inf and t2 == np.inf:
                status = 1  # row p cannot hold with the working set: the problem is infeasible
                break
            t = min(t1, t2)
            if t1 < np.inf:
                for c in range(n):
                    y[c] += t * d[c]
            for i in range(nw):
                lam[i] -= t * r[i]
            lam_p += t
            if t1 <= t2:
                W[nw], lam[nw], inw[p] = p, lam_p, True
                nw += 1
                added = True
            else:
                inw[W[drop]] = False
                nq = min(nq, drop)
                for i in range(drop, nw - 1):
                    W[i], lam[i] = W[i + 1], lam[i + 1]
                nw -= 1
                s_p = _dot(Ct[p], y) - e[p]
        if status:
            break
    _backward_t(L, y, z)
    if impossible and status == 0:
        status = 1
    return status, steps


@numba.njit(cache=True)
def _solve_many(
    P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array, max_iter: int
) -> tuple[Array, IntArray, IntArray]:
    B, n = q.shape
    z = np.empty((B, n))
    status = np.empty(B, dtype=np.int64)
    steps = np.empty(B, dtype=np.int64)
    for i in range(B):
        status[i], steps[i] = solve_one(P[i], q[i], A[i], b[i], lo[i], hi[i], z[i], max_iter)
    return z, status, steps


@numba.njit(cache=True)
def restore_one(
    P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array, rho: float, z: Array, max_iter: int
) -> tuple[int, int]:
    """The restoration QP of one problem in [z, sigma] (see :func:`restore_batch`), z into ``z``."""
    k, m = A.shape
    H = np.zeros((m + k, m + k))
    f = np.zeros(m + k)
    C = np.zeros((k, m + k))
    low = np.zeros(m + k)
    high = np.full(m + k, np.inf)
    for i in range(m):
        for c in range(m):
            H[i, c] = P[i, c]
        f[i], low[i], high[i] = q[i], lo[i], hi[i]
    for j in range(k):
        for c in range(m):
            C[j, c] = A[j, c]
        H[m + j, m + j] = 2.0 * rho
        C[j, m + j] = 1.0
    w = np.empty(m + k)
    status, steps = solve_one(H, f, C, b, low, high, w, max_iter)
    for i in range(m):
        z[i] = w[i]
    return status, steps


@numba.njit(cache=True)
def _restore_many(
    P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array, rho: float, max_iter: int
) -> tuple[Array, IntArray, IntArray]:
    B, m = q.shape
    z = np.empty((B, m))
    status = np.empty(B, dtype=np.int64)
    steps = np.empty(B, dtype=np.int64)
    for i in range(B):
        status[i], steps[i] = restore_one(P, q[i], A[i], b[i], lo[i], hi[i], rho, z[i], max_iter)
    return z, status, steps


@numba.njit(cache=True)
def max_iter_bound(n: int, k: int) -> int:
    """The step budget of a problem with n variables and k rows (and up to 2 n bounds)."""
    return 10 * (n + k + 2 * n) + 50


def _f64(v: npt.ArrayLike) -> Array:
    return np.ascontiguousarray(v, dtype=np.float64)


def _per_problem(v: npt.ArrayLike, *shape: int) -> Array:
    """``v`` for every problem of a batch: broadcast to ``shape`` (leading axis B), contiguous."""
    return _f64(np.broadcast_to(np.asarray(v, dtype=np.float64), shape))


def solve_qp(
    P: npt.ArrayLike, q: npt.ArrayLike, A: npt.ArrayLike, b: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike
) -> tuple[Array, int, int]:
    """One QP (module docstring): P (n, n), q (n,), A (k, n), b (k,), lo, hi (n,) (infinite: no bound).

    Returns ``(z, status, steps)`` with ``status`` a code of :data:`STATUS`; when infeasible, ``z``
    is the last iterate (it satisfies the working set, not every row).
    """
    q = _f64(q)
    n = q.shape[0]
    A = _f64(A).reshape(-1, n)
    z = np.empty(n)
    status, steps = solve_one(_f64(P), q, A, _f64(b), _f64(lo), _f64(hi), z, max_iter_bound(n, A.shape[0]))
    return z, int(status), int(steps)


def solve_qp_batch(
    P: npt.ArrayLike, q: npt.ArrayLike, A: npt.ArrayLike, b: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike
) -> tuple[Array, Array, Array]:
    """B QPs in one compiled loop: P (B, n, n) or (n, n), q (B, n), A (B, k, n), b (B, k), lo, hi (B, n) or (n,).

    Returns ``(z (B, n), status (B,), steps (B,))``, each problem as :func:`solve_qp` solves it.
    """
    q = _f64(q)
    B, n = q.shape
    A = _f64(A).reshape(B, -1, n)
    k = A.shape[1]
    return _solve_many(
        _per_problem(P, B, n, n), q, A, _per_problem(b, B, k), _per_problem(lo, B, n), _per_problem(hi, B, n),
        max_iter_bound(n, k),
    )  # fmt: skip


def restore_qp_batch(
    P: npt.ArrayLike, q: npt.ArrayLike, A: npt.ArrayLike, b: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike,
    rho: float,
) -> tuple[Array, Array, Array]:  # fmt: skip
    r"""B restoration QPs in one compiled loop, shared ``P`` (m, m), bounds (m,) or (B, m):

    :math:`\min_{z,\sigma} \tfrac12 z^TPz + q^Tz + \rho\|\sigma\|^2` s.t.
    :math:`Az + \sigma \ge b`, :math:`\sigma \ge 0`, :math:`lo \le z \le hi` (always feasible when the
    bounds are). Returns ``(z (B, m), status (B,), steps (B,))``.
    """
    q = _f64(q)
    B, m = q.shape
    A = _f64(A).reshape(B, -1, m)
    k = A.shape[1]
    return _restore_many(
        _f64(P), q, A, _per_problem(b, B, k), _per_problem(lo, B, m), _per_problem(hi, B, m), float(rho),
        max_iter_bound(m + k, k),
    )  # fmt: skip
