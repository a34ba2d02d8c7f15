r"""The shield problem's compiled pieces, shared by the solvers of :mod:`shields.solvers`.

The problem :math:`\min \|u - u_{agent}\|^2` s.t. :math:`Au \ge b`, :math:`lo \le u \le hi`
is solved in scaled actions :math:`z = (u - c)/s` (finite bounds to [-1, 1]) with rows of
unit norm (:func:`scaled`); its answer is judged by the row violations in the units of
:math:`u` (:func:`row_violations`). Each is one compiled function of one problem, so
that every solver, on one problem or a batch, does the same arithmetic.
"""

from __future__ import annotations

import numba
import numpy as np

from safe_envs.types import Array, BoolArray

__all__ = ["held", "held_batch", "scaled", "feasible", "out_of_reach", "row_violations", "row_violations_batch", "snap"]


@numba.njit(cache=True)
def held(u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> bool:
    """Whether the agent's action already satisfies every bound and row (exactly: it is then kept as is); a row
    that is not finite (a diverged state) does not hold."""
    for j in range(u_ref.shape[0]):
        if not (lo[j] <= u_ref[j] <= hi[j]):
            return False
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(u_ref.shape[0]):
            acc += A[i, j] * u_ref[j]
        if not (acc >= b[i] and np.isfinite(acc) and np.isfinite(b[i])):
            return False
    return True


#: how far beyond its reach (scaled units: the bounds' half-widths) a row's b_n is kept (see scaled)
REACH_MARGIN = 1.0e3


@numba.njit(cache=True)
def scaled(
    u_ref: Array, A: Array, b: Array, c: Array, s: Array, P: Array, eps: float, free_tol: float, zlo: Array, zhi: Array
) -> tuple[Array, Array, Array, bool]:
    """The problem in scaled actions: ``(q, A_n, b_n, impossible)``.

    Degenerate rows, one rule for every solver: a unit row whose :math:`b_n` exceeds its reach over the
    scaled bounds :math:`[z_{lo}, z_{hi}]` by more than :data:`REACH_MARGIN` cannot hold, and its
    :math:`b_n` is lowered to reach + :data:`REACH_MARGIN`. The least-violation action is the same (the
    row still cannot hold, and pulls the action to its end of the box), while the restoration QP no
    longer meets numbers like 1e12 (a row with :math:`|L_g L_f h|` = 1e-10), which cost osqp and
    Hildreth 3e-4 of the closed form's answer.

    The objective is :math:`\\tfrac12 z^TPz + q^Tz` with ``P`` diagonal (the bounds' weights) and
    :math:`q = -P z_{ref}`; the rows are :math:`A_n z \\ge b_n`, each of unit norm; a row whose
    scaled norm is below ``eps`` has no input in it and is dropped, and ``impossible`` says whether
    such a row fails (:math:`0 \\ge b` with :math:`b` above ``free_tol``). A row that is not finite
    (a diverged state) is dropped too and makes the problem impossible: it cannot be certified.
    """
    k, m = A.shape
    q = np.empty(m)
    for j in range(m):
        q[j] = -P[j, j] * ((u_ref[j] - c[j]) / s[j])
    As = np.empty((k, m))
    bb = np.empty(k)
    kept = np.zeros(k, dtype=np.bool_)
    impossible = False
    for i in range(k):
        acc, nrm = 0.0, 0.0
        for j in range(m):
            As[i, j] = A[i, j] * s[j]
            acc += A[i, j] * c[j]
            nrm += As[i, j] * As[i, j]
        nrm = np.sqrt(nrm)
        bb[i] = b[i] - acc
        finite = np.isfinite(nrm) and np.isfinite(bb[i])
        kept[i] = finite and nrm >= eps
        impossible = impossible or not finite or (not kept[i] and bb[i] > free_tol)
        if kept[i]:
            reach = 0.0
            for j in range(m):
                As[i, j] /= nrm
                reach += max(As[i, j] * zlo[j], As[i, j] * zhi[j])
            bb[i] = min(bb[i] / nrm, reach + REACH_MARGIN)  # (reach is inf for an unbounded input)
    return q, As[kept], bb[kept], impossible


@numba.njit(cache=True)
def feasible(z: Array, A: Array, b: Array, lo: Array, hi: Array, tol: float) -> bool:
    """Every row ``A z >= b`` and bound holds within ``tol`` (a NaN row does not)."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(z.shape[0]):
            acc += A[i, j] * z[j]
        if not b[i] - acc <= tol:
            return False
    for j in range(z.shape[0]):
        if not (z[j] >= lo[j] - tol and z[j] <= hi[j] + tol):
            return False
    return True


@numba.njit(cache=True)
def out_of_reach(A: Array, b: Array, lo: Array, hi: Array, tol: float) -> bool:
    r"""Whether some row ``A_i z >= b_i`` fails by more than ``tol`` at its best point of the bounds
    (:math:`\max_{lo \le z \le hi} A_i z = \sum_j \max(A_{ij} lo_j, A_{ij} hi_j)`), so that no
    point that :func:`feasible` accepts with ``tol`` exists: a certificate of infeasibility.

    The best point may sit ``tol`` outside the bounds, where the row gains up to
    :math:`tol \sum_j |A_{ij}|`; the test allows for it. An infinite bound on an input of the row
    makes the row reachable.
    """
    for i in range(A.shape[0]):
        best, spread = 0.0, 0.0
        for j in range(A.shape[1]):
            a = A[i, j]
            if a != 0.0:
                best += a * hi[j] if a > 0.0 else a * lo[j]
                spread += abs(a)
        if best < b[i] - tol * (1.0 + spread):
            return True
    return False


@numba.njit(cache=True)
def row_violations(u: Array, A: Array, b: Array, eps: float, out: Array) -> None:
    """``max(0, b_i - A_i u) / ||A_i||`` per row into ``out`` (units of u); an input-free row
    (norm below ``eps``) gives ``max(0, b_i)``."""
    for i in range(A.shape[0]):
        acc, nrm = 0.0, 0.0
        for j in range(u.shape[0]):
            acc += A[i, j] * u[j]
            nrm += A[i, j] * A[i, j]
        nrm = np.sqrt(nrm)
        v = max(b[i] - acc, 0.0)
        out[i] = v / nrm if nrm > eps else v


@numba.njit(cache=True)
def row_violations_batch(u: Array, A: Array, b: Array, eps: float) -> Array:
    """:func:`row_violations` problem by problem: u (B, m), A (B, k, m), b (B, k) -> (B, k)."""
    out = np.empty(b.shape)
    for i in range(u.shape[0]):
        row_violations(u[i], A[i], b[i], eps, out[i])
    return out


@numba.njit(cache=True)
def held_batch(u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> BoolArray:
    """:func:`held` problem by problem: u_ref (B, m), A (B, k, m), b (B, k), shared bounds -> (B,)."""
    out = np.empty(u_ref.shape[0], dtype=np.bool_)
    for i in range(u_ref.shape[0]):
        out[i] = held(u_ref[i], A[i], b[i], lo, hi)
    return out


@numba.njit(cache=True)
def snap(u: Array, A: Array, b: Array, lo: Array, hi: Array, tol: float, eps: float) -> tuple[bool, float]:
    r"""One solved action ``u`` (m,) moved in place onto its rows ``A u >= b`` (k, m) that it misses by at most
    ``tol`` of their scale (:math:`|b| + \|a\| \|u\| + 1`: round-off of the scaled coordinates), each by the
    closed form's step :math:`u \leftarrow u + \max(0, b - a u)/\|a\|^2 a^T`, then the bounds (see
    :func:`shields.solvers.snap_to_rows`). Returns whether it moved and then its largest row violation
    (:func:`row_violations`' units; rows of norm below ``eps`` count ``max(0, b)``), else 0."""
    k, m = A.shape
    moved = False
    for i in range(k):
        au, nrm2, uu = 0.0, 0.0, 0.0
        for j in range(m):
            au += A[i, j] * u[j]
            nrm2 += A[i, j] * A[i, j]
            uu += u[j] * u[j]
        gap = b[i] - au
        if gap > 0.0 and nrm2 > 0.0 and gap <= tol * (abs(b[i]) + np.sqrt(nrm2) * np.sqrt(uu) + 1.0):
            for j in range(m):
                u[j] = min(max(u[j] + gap / nrm2 * A[i, j], lo[j]), hi[j])
            moved = True
    slack = 0.0
    if moved:
        for i in range(k):
            au, nrm2 = 0.0, 0.0
            for j in range(m):
                au += A[i, j] * u[j]
                nrm2 += A[i, j] * A[i, j]
            nrm = np.sqrt(nrm2)
            v = max(0.0, b[i] - au) / nrm if nrm >= eps else max(0.0, b[i])
            slack = max(slack, v)
    return moved, slack
