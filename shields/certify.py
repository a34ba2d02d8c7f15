r"""The one certification of the thesis's shields, batch first, as ordinary compiled code over its leaves.

A thesis shield certifies a batch of B envs (one env is a batch of one) in three stages, each a loop over
the envs written once here as ``@numba.njit`` functions closed over the symbolic leaves of
:mod:`safe_envs.kernels`:

1. **now**: the barrier values ``h(x)`` and the stacked rows ``A(x) u >= b(x)`` of every condition, with the
   design offset C_e (2.20) added to ``b``;
2. **project**: the agent's action projected onto the rows and the action bounds. For a scalar input the
   projection is the closed form (2.19), exact for any number of rows
   (:func:`shields.solvers.interval_rows_one`), and runs inside the same compiled call; another solver
   (the active-set method, OSQP, Hildreth) runs between the two compiled stages;
3. **decide**: the next sample predicted with the nominal model (RK4 over ``dt``, the input held), its
   barrier values, and the decision: a certified action whose prediction leaves the safe set is not
   feasible; a certified action that is not finite is replaced by the bounded agent action.

The outputs are the arrays of :class:`Certified`; the report, the brief report and a training loop's tally
are built from them (:mod:`shields.certifier`).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, NamedTuple

import numba
import numpy as np

from safe_envs.types import AnyArray, Array, BoolArray
from shields.solvers import INTERVAL_STATUS, interval_rows_one

__all__ = ["Certified", "CertifyKernels", "certify_kernels", "STATUS", "INACTIVE", "NON_FINITE", "UNSAFE"]

#: the projection's outcome of an env the shield does not act on yet (``active_after``): its action passes
INACTIVE = 3
#: flags added to a code (``code = 4 * outcome + flags``): the projection was not finite; the next sample is
#: predicted unsafe
NON_FINITE, UNSAFE = 1, 2
#: the texts of the flags, by ``code % 4``
SUFFIX = np.array(["", "; non-finite", "; next sample predicted unsafe", "; non-finite; next sample predicted unsafe"],
                  dtype=object)  # fmt: skip
#: ``solver_status`` by code: the closed form's outcome (0 kept, 1 solved, 2 infeasible, 3 inactive), then its
#: flags
STATUS = np.array([s + f for s in (*INTERVAL_STATUS, "inactive") for f in SUFFIX], dtype=object)


class Certified(NamedTuple):
    """The outputs of one certification of B envs with k rows on m inputs and nb barriers."""

    #: (B, m) the certified actions
    u: Array
    #: (B,) whether every row and bound holds and the next sample is predicted safe
    feasible: BoolArray
    #: (B,) ``4 * outcome + flags``: the closed form's outcome (0 for another solver) and the flags
    code: AnyArray
    #: (B,) the largest row violation of ``u`` (units of u)
    slack: Array
    #: (B,) ``|u - a|``, the correction's Euclidean norm
    norm: Array
    #: (B,) whether the correction is an intervention (larger than round-off)
    hit: BoolArray
    #: (B, nb) the barriers now
    h: Array
    #: (B, nb) the barriers at the predicted next sample
    h_next: Array
    #: (B, k (m + 1)) the rows: ``A`` row by row, then ``b`` with C_e
    rows: Array
    #: (B, n) the predicted next state (the state itself without a prediction)
    x_next: Array

    @classmethod
    def empty(cls, B: int, n: int, m: int, k: int, nb: int) -> Certified:
        return cls(
            np.empty((B, m)), np.empty(B, dtype=np.bool_), np.zeros(B, dtype=np.int8), np.empty(B), np.empty(B),
            np.empty(B, dtype=np.bool_), np.empty((B, nb)), np.empty((B, nb)), np.empty((B, k * (m + 1))),
            np.empty((B, n)),
        )  # fmt: skip


@numba.njit(cache=True)
def no_rows(X: Array, Q: Array, R: Array) -> None:  # pragma: no cover (compiled)
    """The rows leaf of conditions whose rows are evaluated in Python (written into R before the call)."""


@numba.njit(cache=True)
def affine_step(X: Array, U: Array, M: Array, Y: Array) -> None:  # pragma: no cover (compiled)
    """``Y = Phi X + Gamma U + c`` with ``M = [Phi, Gamma, c]`` (n, n + m + 1): the prediction of an affine
    model, which RK4 of an affine field is (each row summed in a fixed order)."""
    n, m = X.shape[1], U.shape[1]
    for b in range(X.shape[0]):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += M[i, j] * X[b, j]
            for j in range(m):
                acc += M[i, n + j] * U[b, j]
            Y[b, i] = acc + M[i, n + m]


@numba.njit(cache=True)
def copy_rows(X: Array, Y: Array) -> None:  # pragma: no cover (compiled)
    """``Y[:] = X`` as loops (the slice assignment made every stage that calls it seconds slower to compile)."""
    for b in range(X.shape[0]):
        for i in range(X.shape[1]):
            Y[b, i] = X[b, i]


@numba.njit(cache=True)
def correction_norm(u: Array, a: Array) -> float:  # pragma: no cover (compiled)
    """The Euclidean norm of the correction ``u - a``, scaled so that it does not overflow."""
    if u.shape[0] == 1:
        return abs(u[0] - a[0])
    big = 0.0
    for j in range(u.shape[0]):
        big = max(big, abs(u[j] - a[j]))
    if big == 0.0 or not math.isfinite(big):
        return big
    acc = 0.0
    for j in range(u.shape[0]):
        acc += ((u[j] - a[j]) / big) ** 2
    return big * math.sqrt(acc)


@lru_cache(maxsize=64)
def certify_kernels(bar: Any, rows: Any, rk4: Any, closed_form: bool) -> CertifyKernels:
    """The compiled stages over the leaves ``bar(X, H)`` (the barriers), ``rows(X, Q, R)`` (the stacked rows
    at the states X and the rows' parameters Q) and ``rk4(X, U, P, W, h, steps, Y)`` (the nominal model's
    prediction, or None for an affine model's map :func:`affine_step`); ``closed_form``: the scalar input's
    projection runs inside :attr:`CertifyKernels.certify` (cached per leaves)."""

    if rk4 is None:

        @numba.njit
        def predict(X: Array, U: Array, M: Array, h: float, steps: int, Y: Array) -> None:  # pragma: no cover
            if steps == 0:
                copy_rows(X, Y)
            else:
                affine_step(X, U, M, Y)

    else:

        @numba.njit
        def predict(X: Array, U: Array, M: Array, h: float, steps: int, Y: Array) -> None:  # pragma: no cover
            if steps == 0:
                copy_rows(X, Y)
            else:  # (M is empty here: it stands for the model's parameters and signals, none, never read;
                # arrays closed over as constants made Numba take seconds more to compile this)
                rk4(X, U, M, M.reshape((1, 1, 0)), h, steps, Y)

    @numba.njit
    def now(X: Array, Q: Array, c_e: float, H: Array, R: Array, m: int) -> None:  # pragma: no cover
        bar(X, H)
        rows(X, Q, R)
        if c_e != 0.0:
            k = R.shape[1] // (m + 1)
            for b in range(X.shape[0]):
                for i in range(k * m, k * (m + 1)):
                    R[b, i] += c_e

    @numba.njit
    def decide(
        X: Array,
        A: Array,
        on: Array,
        LIM: Array,
        P: Array,
        M: Array,
        U: Array,
        FEAS: Array,
        CODE: Array,
        SLACK: Array,
        NORM: Array,
        HIT: Array,
        H: Array,
        HN: Array,
        R: Array,
        Y: Array,
    ) -> tuple[int, int]:  # pragma: no cover (compiled)
        B, m = U.shape
        lo, hi, tol, h, steps = LIM[0], LIM[1], LIM[2], P[1], int(P[2])
        for b in range(B):
            finite = True
            for j in range(m):
                finite = finite and math.isfinite(U[b, j])
            if not finite:  # never NaN: the bounded agent action
                for j in range(m):
                    U[b, j] = min(max(A[b, j] if math.isfinite(A[b, j]) else 0.0, lo[j]), hi[j])
                FEAS[b] = False
                CODE[b] += NON_FINITE
        predict(X, U, M, h, steps, Y)
        bar(Y, HN)
        hits, bad = 0, 0
        for b in range(B):
            if FEAS[b] and on[b]:
                for j in range(HN.shape[1]):
                    if HN[b, j] < 0.0:
                        FEAS[b] = False
                        CODE[b] += UNSAFE
                        break
            hit = False
            for j in range(m):
                hit = hit or abs(U[b, j] - A[b, j]) > tol[j]
            NORM[b] = correction_norm(U[b], A[b])
            HIT[b] = hit
            hits += hit
            bad += not FEAS[b]
        return hits, bad

    @numba.njit
    def certify(
        X: Array,
        A: Array,
        Q: Array,
        on: Array,
        LIM: Array,
        P: Array,
        M: Array,
        U: Array,
        FEAS: Array,
        CODE: Array,
        SLACK: Array,
        NORM: Array,
        HIT: Array,
        H: Array,
        HN: Array,
        R: Array,
        Y: Array,
    ) -> tuple[int, int]:  # pragma: no cover (compiled)
        now(X, Q, P[0], H, R, 1)
        k, lo, hi = R.shape[1] // 2, LIM[0, 0], LIM[1, 0]
        for b in range(X.shape[0]):
            if on[b]:
                v, ok, code, slack = interval_rows_one(A[b, 0], R[b, :k], R[b, k:], lo, hi)
            else:
                v, ok, code, slack = A[b, 0], True, INACTIVE, 0.0
            U[b, 0], FEAS[b], CODE[b], SLACK[b] = v, ok, 4 * code, slack
        return decide(X, A, on, LIM, P, M, U, FEAS, CODE, SLACK, NORM, HIT, H, HN, R, Y)

    return CertifyKernels(now, decide, certify if closed_form else None)


class CertifyKernels(NamedTuple):
    """The compiled stages of :func:`certify_kernels`."""

    #: ``now(X, Q, c_e, H, R, m)``: the barriers into H, the rows with C_e into R
    now: Any
    #: ``decide(X, A, on, LIM, P, M, *outputs) -> (hits, bad)``: after the projection U of the actions A of
    #: the envs ``on``; ``LIM`` (3, m) the bounds and the round-off of a correction, ``P`` the design offset
    #: C_e, the RK4 step (s) and the number of steps, ``M`` an affine model's map, ``outputs`` the arrays of
    #: a :class:`Certified` in its order
    decide: Any
    #: all three stages with the closed form, ``certify(X, A, Q, on, LIM, P, M, *outputs) -> (hits, bad)``
    #: (None: another solver projects between the two)
    certify: Any
