r"""Every solver's projection of an agent's action, in compiled steps around the one step that differs.

:class:`shields.solvers.Solver` projects an action in three steps:

1. :func:`prepare` clips the action to the bounds, keeps it when it already holds, scales the problem
   (:func:`shields.problem.scaled`) and keeps its unconstrained optimum when that holds; otherwise it leaves
   the scaled QP in a buffer (:func:`layout`), and for OSQP its form of the problem (:func:`osqp_data`).
2. The solver solves the QP with its own method, and its answer is the one kept: the exact dual active-set
   method (:func:`exact_qp`, :mod:`shields.active_set`), Hildreth's sweeps (:func:`shields.hildreth.qp_one`)
   or OSQP (outside the compiled code; :func:`osqp_answer` reads its answer).
3. :func:`finish` restores a problem that is not certified (the restoration QP, solved exactly:
   :func:`shields.active_set.restore_one`), maps the answer back to the action's units and snaps it onto the
   rows it misses by round-off (:func:`shields.problem.snap`).

The compiled solvers run the three steps in one call (:func:`project_one`, :func:`project_many`); OSQP runs
them as one compiled call before its update and solve and one after.

The stages :func:`prepare` tells apart (:data:`HELD`, :data:`UNCONSTRAINED`, :data:`BY_SOLVER`,
:data:`REFUSED`) are what a solver's status words: ``"solved (no active row)"`` for the first two, the
solver's own status for the third, :data:`shields.solvers.OSQP_REFUSED` for the last (OSQP's only).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from safe_envs.types import Array, BoolArray, IntArray
from shields.active_set import max_iter_bound, restore_one, solve_one
from shields.hildreth import qp_one as hildreth_qp_one
from shields.problem import feasible, held, row_violations, scaled, snap

__all__ = [
    "HELD",
    "UNCONSTRAINED",
    "BY_SOLVER",
    "REFUSED",
    "EXACT",
    "HILDRETH",
    "EXACT_STATUS",
    "OSQP_INFINITY",
    "osqp_data",
    "layout",
    "prepare",
    "exact_qp",
    "osqp_answer",
    "finish",
    "osqp_finish",
    "project_one",
    "project_many",
]

#: the clipped agent action holds every row and bound: kept
HELD = 0
#: the unconstrained optimum of the scaled problem holds (to the feasibility tolerance): OSQP is not called
UNCONSTRAINED = 1
#: the solver solves the scaled QP
BY_SOLVER = 2
#: OSQP would refuse the problem's data (:func:`osqp_data`)
REFUSED = 3

#: the QP methods of :func:`project_one`: the dual active-set method, Hildreth's sweeps
EXACT, HILDRETH = 0, 1

#: the statuses of :func:`exact_qp`'s codes (0: no QP was solved)
EXACT_STATUS = (
    "solved (no active row)",
    "solved",
    "infeasible",
    "not solved (max iterations)",
    "not solved (its answer misses a row)",
)

#: OSQP's infinity: a bound beyond it is infinite, and a lower bound beyond it is refused
OSQP_INFINITY = 1e30


@numba.njit(cache=True)
def osqp_data(P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, Array, Array, bool]:
    """OSQP's form ``lower <= C z <= upper`` of ``A z >= b``, ``lo <= z <= hi``: ``C = [A; I]`` as its
    entries column by column (every entry stored: the pattern of :meth:`OSQPSolver._dense_csc`), the bounds
    clipped to :data:`OSQP_INFINITY` (as OSQP's interface clips them), and whether OSQP takes the problem:
    finite P, q and A, bounds not NaN, no lower bound at or beyond OSQP's infinity and no upper bound at or
    below its negative. (OSQP raises at set-up on such data, and an update it refuses leaves the last
    problem's data in place.) One loop, for the solve of every step."""
    k, n = A.shape
    rows = k + n
    Cx, lower, upper = np.zeros(n * rows), np.empty(rows), np.empty(rows)
    ok = True
    for j in range(n):
        for i in range(k):
            Cx[j * rows + i] = A[i, j]
            ok = ok and math.isfinite(A[i, j])
        Cx[j * rows + k + j] = 1.0
        ok = ok and math.isfinite(q[j])
        for i in range(n):
            ok = ok and math.isfinite(P[i, j])
    for i in range(rows):
        low, up = (b[i], math.inf) if i < k else (lo[i - k], hi[i - k])
        ok = ok and low < OSQP_INFINITY and up > -OSQP_INFINITY  # (False for NaN as well)
        lower[i], upper[i] = max(low, -OSQP_INFINITY), min(up, OSQP_INFINITY)
    return Cx, lower, upper, ok


@numba.njit(cache=True)
def _clip(v: float, lo: float, hi: float) -> float:
    """``np.clip(v, lo, hi)`` of one number, to the bit: NaN stays NaN, and ``max`` then ``min`` as NumPy's
    clip takes them (``a > b ? a : b``, so that ``-0.0`` clipped below at ``0.0`` is ``0.0``)."""
    if v != v:
        return v
    t = v if v > lo else lo
    return t if t < hi else hi


@numba.njit(cache=True)
def layout(m: int, k: int) -> tuple[int, int, int, int, int, int, int, int]:
    """Where :func:`prepare` writes a problem of ``m`` inputs and ``k`` kept rows in its buffer ``D``: the
    offsets of ``q`` (m), ``A_n`` (k x m), ``b_n`` (k), ``z`` (m), ``Cx`` (m (k + m)), ``lower`` and
    ``upper`` (k + m each), and the length they take."""
    An = m
    bn = An + k * m
    z = bn + k
    Cx = z + m
    lower = Cx + m * (k + m)
    upper = lower + k + m
    return 0, An, bn, z, Cx, lower, upper, upper + k + m


#: the parts of :func:`layout`, by their index in it
_Q, _AN, _BN, _Z, _CX, _LOWER, _UPPER = range(7)


@numba.njit(cache=True)
def prepare(
    u_ref: Array, A: Array, b: Array, S: Array, P: Array, T: Array, D: Array, clipped: Array, osqp: bool
) -> tuple[int, int, bool, bool]:
    """Everything before the QP for the agent action ``u_ref`` (m,) and the rows ``A u >= b`` (k, m):
    ``(stage, kept, outside, impossible)``, the arrays written into ``clipped`` (m,) and the buffer ``D``
    (at least :func:`layout`'s length for k rows).

    ``S`` holds the bounds and their scaling as rows ``lo, hi, c, s, zlo, zhi`` (m each), ``T`` the
    tolerances ``eps, free_tol, tol`` of :mod:`shields.solvers` (then the two :func:`finish` reads).
    ``clipped`` is the action clipped to the bounds (:func:`shields.solvers.in_bounds`) and ``outside``
    whether it was outside; ``stage`` :data:`HELD` when it holds (:func:`shields.problem.held`; nothing else
    is written). Otherwise ``D`` holds, at the offsets of :func:`layout` for the ``kept`` rows, the scaled
    problem ``q, A_n, b_n`` (:func:`shields.problem.scaled`, which also says ``impossible``) and its
    unconstrained optimum ``z = -q / diag(P)``; ``stage`` is :data:`UNCONSTRAINED` when ``z`` holds within
    ``tol``, else :data:`BY_SOLVER`. For ``osqp``, ``D`` then also holds OSQP's data ``Cx, lower, upper``
    (:func:`osqp_data`), and the stage is :data:`REFUSED` when OSQP would not take them."""
    m = u_ref.shape[0]
    lo, hi = S[0], S[1]
    outside = False
    for j in range(m):  # (the loop of shields.solvers._clip_rows)
        v = u_ref[j]
        if v < lo[j]:
            v, outside = lo[j], True
        elif v > hi[j]:
            v, outside = hi[j], True
        clipped[j] = v
    if held(clipped, A, b, lo, hi):
        return HELD, 0, outside, False
    q, An, bn, impossible = scaled(clipped, A, b, S[2], S[3], P, T[0], T[1], S[4], S[5])
    k = An.shape[0]
    o = layout(m, k)
    D[o[_Q] : o[_Q] + m] = q
    D[o[_AN] : o[_AN] + k * m] = An.reshape(-1)
    D[o[_BN] : o[_BN] + k] = bn
    z = D[o[_Z] : o[_Z] + m]
    for j in range(m):  # (P is the bounds' diagonal)
        z[j] = -q[j] / P[j, j]
    if feasible(z, An, bn, S[4], S[5], T[2]):
        return UNCONSTRAINED, k, outside, impossible
    if not osqp:
        return BY_SOLVER, k, outside, impossible
    Cx, lower, upper, ok = osqp_data(P, q, An, bn, S[4], S[5])
    D[o[_CX] : o[_CX] + Cx.shape[0]] = Cx
    D[o[_LOWER] : o[_LOWER] + k + m] = lower
    D[o[_UPPER] : o[_UPPER] + k + m] = upper
    return BY_SOLVER if ok else REFUSED, k, outside, impossible


@numba.njit(cache=True)
def exact_qp(P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array, tol: float, z: Array) -> tuple[int, int]:
    r""":math:`\min \tfrac12 z^TPz + q^Tz` s.t. :math:`Az \ge b`, :math:`lo \le z \le hi` by the dual
    active-set method (:func:`shields.active_set.solve_one`), clipped to the bounds into ``z``: ``(code,
    steps)``, the code of :data:`EXACT_STATUS` (1 solved, 2 certified infeasible, 3 out of steps, 4 solved
    but missing a row by more than ``tol``)."""
    n = q.shape[0]
    status, steps = solve_one(P, q, A, b, lo, hi, z, max_iter_bound(n, A.shape[0]))
    for j in range(n):
        z[j] = _clip(z[j], lo[j], hi[j])
    if status != 0:
        return 1 + status, steps
    return (1 if feasible(z, A, b, lo, hi, tol) else 4), steps


@numba.njit(cache=True)
def osqp_answer(x: Array, infeasible: bool, A: Array, b: Array, lo: Array, hi: Array, tol: float) -> tuple[Array, bool]:
    """What the solver takes from OSQP's answer ``x`` to the scaled QP: ``(z, solved)``.

    OSQP reports the problem infeasible (``infeasible``): its iterate with NaN as 0 and infinities as the
    largest floats, clipped to the bounds, not solved. An answer that is not finite: 0 clipped to the bounds,
    not solved. Otherwise ``x`` clipped to the bounds, solved when it holds every row within ``tol``
    (OSQP's polished answer, within its tolerances)."""
    n = x.shape[0]
    z = np.empty(n)
    if infeasible:
        for j in range(n):
            v = x[j]
            if v != v:
                v = 0.0
            elif v == math.inf:
                v = np.finfo(np.float64).max
            elif v == -math.inf:
                v = -np.finfo(np.float64).max
            z[j] = _clip(v, lo[j], hi[j])
        return z, False
    for j in range(n):
        if not math.isfinite(x[j]):
            for i in range(n):
                z[i] = _clip(0.0, lo[i], hi[i])
            return z, False
    for j in range(n):
        z[j] = _clip(x[j], lo[j], hi[j])
    return z, feasible(z, A, b, lo, hi, tol)


@numba.njit(cache=True)
def scaled_problem(D: Array, m: int, k: int) -> tuple[Array, Array, Array]:
    """The scaled QP ``q`` (m,), ``A_n`` (k, m), ``b_n`` (k,) that :func:`prepare` left in ``D`` (views)."""
    o = layout(m, k)
    return D[o[_Q] : o[_Q] + m], D[o[_AN] : o[_AN] + k * m].reshape(k, m), D[o[_BN] : o[_BN] + k]


@numba.njit(cache=True)
def finish(
    stage: int, z: Array, solved: bool, A: Array, b: Array, S: Array, P: Array, T: Array, D: Array,
    k: int, impossible: bool, u: Array,
) -> tuple[bool, int, float]:  # fmt: skip
    """Everything after the QP, for a problem that :func:`prepare` did not keep (``stage`` not :data:`HELD`;
    ``S``, ``P``, ``T``, its buffer ``D`` of ``k`` kept rows and ``impossible`` as it left them; ``z`` the
    solver's scaled answer and ``solved`` whether the solver solved it, both read at stage
    :data:`BY_SOLVER` only): the action into ``u`` (m,), and ``(feasible, restored, slack)``.

    The scaled answer: the unconstrained optimum (:data:`UNCONSTRAINED`), 0 clipped to the bounds
    (:data:`REFUSED`, not solved), or the solver's. A problem not solved, or ``impossible``, is restored (the
    restoration QP with the weight ``T[3]``, :func:`shields.active_set.restore_one`; ``restored`` 1 when that
    solved, 2 when it failed, 0 when not restored). ``u`` is the answer in the action's units, clipped to the
    bounds, snapped onto its rows (:func:`shields.problem.snap` with the tolerance ``T[4]``) when the solver
    solved it; ``slack`` its largest row violation (units of u, input-free rows below ``T[0]``), ``feasible``
    whether it is certified."""
    m = u.shape[0]
    lo, hi, c, s, zlo, zhi = S[0], S[1], S[2], S[3], S[4], S[5]
    q, An, bn = scaled_problem(D, m, k)
    o = layout(m, k)
    if stage == UNCONSTRAINED:
        z, solved = D[o[_Z] : o[_Z] + m].copy(), True
    elif stage == REFUSED:
        z, solved = np.empty(m), False
        for j in range(m):
            z[j] = _clip(0.0, zlo[j], zhi[j])
    else:
        z = z.copy()
    certified = solved and not impossible
    restored = 0
    if not certified:
        status, _ = restore_one(P, q, An, bn, zlo, zhi, T[3], z, max_iter_bound(m + k, k))
        ok = status == 0
        for j in range(m):
            z[j] = _clip(z[j], zlo[j], zhi[j])
            ok = ok and math.isfinite(z[j])
        restored = 1 if ok else 2
    for j in range(m):
        u[j] = _clip(c[j] + s[j] * z[j], lo[j], hi[j])
    slacks = np.empty(b.shape[0])
    row_violations(u, A, b, T[0], slacks)
    slack = 0.0
    for i in range(slacks.shape[0]):  # (NumPy's max with initial 0: NaN wins)
        if slacks[i] > slack or slacks[i] != slacks[i]:
            slack = slacks[i]
    if certified and stage == BY_SOLVER:
        moved, snapped = snap(u, A, b, lo, hi, T[4], T[0])
        if moved:
            slack = snapped
    return certified, restored, slack


@numba.njit(cache=True)
def osqp_finish(
    stage: int, x: Array, infeasible: bool, A: Array, b: Array, S: Array, P: Array, T: Array, D: Array,
    k: int, impossible: bool, u: Array,
) -> tuple[bool, int, float]:  # fmt: skip
    """:func:`finish` of OSQP's answer ``x`` (``infeasible``: whether OSQP called the problem infeasible),
    read by :func:`osqp_answer` at stage :data:`BY_SOLVER`: one compiled call after OSQP's."""
    m = u.shape[0]
    z, solved = u, True
    if stage == BY_SOLVER:
        _, An, bn = scaled_problem(D, m, k)
        z, solved = osqp_answer(x, infeasible, An, bn, S[4], S[5], T[2])
    return finish(stage, z, solved, A, b, S, P, T, D, k, impossible, u)


#: :func:`project_one`'s code of a clipped action that holds (a bound was active): ``"solved"``
CLIPPED = -1


@numba.njit(cache=True)
def project_one(
    u_ref: Array, A: Array, b: Array, S: Array, P: Array, T: Array, D: Array,
    method: int, max_iter: int, tol: float, u: Array,
) -> tuple[int, int, bool, float, int]:  # fmt: skip
    """The whole projection of the agent action ``u_ref`` (m,) onto ``A u >= b`` (k, m) and the bounds by a
    compiled method (:data:`EXACT`, or :data:`HILDRETH` with ``max_iter`` sweeps and the tolerance ``tol``)
    into ``u``: ``(code, restored, feasible, slack, iterations)``.

    ``code`` is the method's (:data:`EXACT_STATUS`, :data:`shields.hildreth.QP_STATUS`; 0 when no QP was
    solved), or :data:`CLIPPED`; ``restored`` as :func:`finish` says. ``S``, ``P``, ``T`` and the buffer
    ``D`` as :func:`prepare` takes them."""
    m = u_ref.shape[0]
    stage, k, outside, impossible = prepare(u_ref, A, b, S, P, T, D, u, False)
    if stage == HELD:
        return (CLIPPED if outside else 0), 0, True, 0.0, 0
    code, iterations, solved = 0, 0, True
    z = np.empty(m)
    if stage == BY_SOLVER:
        q, An, bn = scaled_problem(D, m, k)
        if method == EXACT:
            code, iterations = exact_qp(P, q, An, bn, S[4], S[5], T[2], z)
            solved = code == 1
        else:
            code, iterations = hildreth_qp_one(P, q, An, bn, S[4], S[5], max_iter, tol, T[2], z)
            solved = code == 1 or code == 3
    feasible_, restored, slack = finish(stage, z, solved, A, b, S, P, T, D, k, impossible, u)
    if code == 0 and restored == 0 and outside:
        code = CLIPPED
    return code, restored, feasible_, slack, iterations


@numba.njit(cache=True)
def project_many(
    u_ref: Array, A: Array, b: Array, S: Array, P: Array, T: Array, method: int, max_iter: int, tol: float
) -> tuple[Array, BoolArray, IntArray, IntArray, Array, IntArray]:
    """:func:`project_one` problem by problem: ``u_ref`` (B, m), ``A`` (B, k, m), ``b`` (B, k); returns
    ``(u (B, m), feasible (B,), code (B,), restored (B,), slack (B,), iterations (B,))``, each problem's as
    it would be alone."""
    B, k, m = A.shape
    D = np.empty(layout(m, k)[-1])
    u = np.empty((B, m))
    feasible_ = np.empty(B, dtype=np.bool_)
    code = np.empty(B, dtype=np.int64)
    restored = np.empty(B, dtype=np.int64)
    slack = np.empty(B)
    iterations = np.empty(B, dtype=np.int64)
    for i in range(B):
        code[i], restored[i], feasible_[i], slack[i], iterations[i] = project_one(
            u_ref[i], A[i], b[i], S, P, T, D, method, max_iter, tol, u[i]
        )
    return u, feasible_, code, restored, slack, iterations
