"""The backup rollout of a discrete-time model, written as ordinary (Numba-compiled) code.

The same check and decision as :mod:`shields.rollout`, for a model that is a
step :math:`x_{k+1} = F(x_k, u_k)` (:class:`safe_envs.discrete.DiscreteModel`)
instead of an ODE. For each row ``b`` of a batch, from the state ``X[b]``:

1. the candidate action ``U[b]`` for one period: :math:`x_1 = F(x_0, u)`;
2. the backup law :math:`\\pi_B` until the state lies in the backup set
   :math:`\\{s_i(x) \\ge \\text{thr}_s\\}`, at most ``horizon`` periods.

The candidate passes when every state after each period has every barrier
:math:`h_i \\ge \\text{thr}_h` and the rollout ends in the backup set (NaN
fails). The decision (:func:`kernels`' ``decide``) is
:class:`shields.BackupShield`'s: the agent's action, else the backup action
and the bisection of the blend factor.

The four leaves (``step``, ``law``, ``barriers``, ``terminal``: each a
function of one state, and the step of a state and an input, returning an
array) are arguments of :func:`kernels`, which closes the loops over them.
When every leaf is compiled, so are the loops (rows on Numba's threads from
:data:`shields.rollout.PARALLEL_ROWS` rows); otherwise the same functions run
as Python.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any, NamedTuple

import numba
import numpy as np
import numpy.typing as npt

from safe_envs.backup import BackupLaw
from safe_envs.discrete import DiscreteModel, StateBarriers
from safe_envs.errors import ParameterError
from safe_envs.types import Array
from shields.rollout import (
    CODE_BACKUP,
    CODE_BLENDED,
    CODE_CERTIFIED,
    CODE_OUTSIDE,
    PARALLEL_ROWS,
)
from shields.threads import threads

__all__ = ["StepRollout", "kernels", "backup_rollout"]


class Kernels(NamedTuple):
    """The batch functions of one rollout: ``check``, ``decide`` and their forms on Numba's threads."""

    check: Callable[..., None]
    decide: Callable[..., None]
    check_parallel: Callable[..., None]
    decide_parallel: Callable[..., None]


def kernels(step: Any, law: Any, barriers: Any, terminal: Any, compiled: bool) -> Kernels:
    """The rollout's batch functions closed over its leaves (see the module docstring); ``compiled``: every
    leaf is a Numba function, and the loops are compiled too."""
    jit = numba.njit(cache=False) if compiled else _python

    @jit
    def safe(y: Array, thr_h: float, w: float) -> tuple[bool, float]:  # pragma: no cover (compiled)
        """Whether every barrier at ``y`` is >= thr_h, and the smallest value met so far."""
        good = True
        for v in barriers(y):
            if v < w:
                w = v
            if not v >= thr_h:
                good = False
        return good, w

    @jit
    def inside(y: Array, thr_s: float) -> bool:  # pragma: no cover (compiled)
        for v in terminal(y):
            if not v >= thr_s:
                return False
        return True

    @jit
    def one(x: Array, u: Array, horizon: int, thr_h: float, thr_s: float) -> tuple[bool, float]:  # pragma: no cover
        """One candidate ``u`` at the state ``x``: whether it passes, and the smallest barrier value met."""
        y = step(x, u)
        good, w = safe(y, thr_h, np.inf)
        if not good:
            return False, w
        for j in range(horizon + 1):
            if inside(y, thr_s):
                return True, w
            if j == horizon:
                break
            y = step(y, law(y))
            good, w = safe(y, thr_h, w)
            if not good:
                return False, w
        return False, w

    @jit
    def mix(ua: Array, ub: Array, lam: float, low: Array, high: Array, i: int) -> float:  # pragma: no cover
        """Input ``i`` of the blend (1 - lam) ua + lam ub, clipped to the bounds."""
        return min(max((1.0 - lam) * ua[i] + lam * ub[i], low[i]), high[i])

    @jit
    def blend(x, ua, ub, horizon, thr_h, thr_s, iterations, per_input, low, high, best, u):  # type: ignore[no-untyped-def]  # pragma: no cover
        """The bisection on the blend factor of :class:`shields.BackupShield`; ``u`` receives the accepted
        candidate; returns (the largest factor kept, the smallest barrier value along its rollout)."""
        m = ua.shape[0]
        cand = np.empty(m)
        lo, hi = 0.0, 1.0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if mid == lo or mid == hi:  # (the interval stops changing: no further candidate)
                break
            for i in range(m):
                cand[i] = mix(ua, ub, mid, low, high, i)
            good, w = one(x, cand, horizon, thr_h, thr_s)
            if good:
                hi, best = mid, w
            else:
                lo = mid
        for i in range(m):  # (the accepted candidate: the backup action itself for 1)
            cand[i] = ub[i] if hi == 1.0 else mix(ua, ub, hi, low, high, i)
        top = 0.0
        for i in range(m):  # then each input's own factor, the others held
            lo_i, hi_i = 0.0, hi
            if per_input and hi > 0.0 and m > 1:
                for _ in range(iterations):
                    mid = 0.5 * (lo_i + hi_i)
                    if mid == lo_i or mid == hi_i:
                        break
                    keep = cand[i]
                    cand[i] = mix(ua, ub, mid, low, high, i)
                    good, w = one(x, cand, horizon, thr_h, thr_s)
                    if good:
                        hi_i, best = mid, w
                    else:
                        lo_i = mid
                        cand[i] = keep
            top = max(top, hi_i)
            u[i] = cand[i]
        return top, best

    def check(X, U, horizon, thr_h, thr_s, ok, worst):  # type: ignore[no-untyped-def]  # pragma: no cover
        for b in numba.prange(X.shape[0]):
            ok[b], worst[b] = one(X[b], U[b], horizon, thr_h, thr_s)

    def decide(X, A, horizon, margin, tol, iterations, per_input, low, high, U, lam, feasible, worst, code):  # type: ignore[no-untyped-def]  # pragma: no cover
        for b in numba.prange(X.shape[0]):
            x = X[b]
            good, w = one(x, A[b], horizon, margin + tol, tol)
            if good:
                U[b, :] = A[b]
                lam[b], feasible[b], worst[b], code[b] = 0.0, True, w - margin, CODE_CERTIFIED
                continue
            ub = law(x)
            good, w = one(x, ub, horizon, margin, 0.0)
            U[b, :] = ub
            lam[b], feasible[b], worst[b] = 1.0, good, w - margin
            code[b] = CODE_BACKUP if good else CODE_OUTSIDE
            if good and iterations:
                top, best = blend(x, A[b], ub, horizon, margin + tol, tol, iterations, per_input, low, high, w, U[b])
                lam[b], worst[b] = top, best - margin
                if top < 1.0:
                    code[b] = CODE_BLENDED

    if not compiled:
        return Kernels(check, decide, check, decide)
    parallel = numba.njit(cache=False, parallel=True)
    return Kernels(jit(check), jit(decide), parallel(check), parallel(decide))


def _python(fn: Any) -> Any:
    return fn


class StepRollout:
    """The backup rollout of one shield on a discrete-time model, with :class:`shields.rollout.RolloutCheck`'s
    ``check`` and ``decide`` (their parameter rows, pending inputs, RK4 step and substeps do not apply to a
    step function and are ignored).

    ``step(x, u)``, ``law(x)``, ``barriers(x)``, ``terminal(x)``: the leaves (see the module docstring);
    ``compiled``: all of them are Numba functions.
    """

    def __init__(self, step: Any, law: Any, barriers: Any, terminal: Any, n: int, m: int, compiled: bool) -> None:
        self.n, self.m, self.compiled = n, m, compiled
        self._kernels = kernels(step, law, barriers, terminal, compiled)
        self._warm = False

    def _pick(self, rows: int, which: int) -> Callable[..., None]:
        if not self._warm and self.compiled:  # (compiled once, on empty batches: no episode pauses later)
            self._warm = True
            X, U = np.empty((0, self.n)), np.empty((0, self.m))
            self.check(X, U, None, None, 1.0, 1, 1, 0.0, 0.0)
            self.decide(X, U, None, None, 1.0, 1, 1, 0.0, 0.0, 1, False, np.zeros(self.m), np.zeros(self.m))
        parallel = self.compiled and rows >= PARALLEL_ROWS and threads() > 1
        return self._kernels[which + 2 * parallel]

    def _rows(self, X: Array, U: Array, what: str) -> None:
        ok = all(type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous for a in (X, U))
        if not ok or X.ndim != 2 or X.shape[1] != self.n or U.shape != (X.shape[0], self.m):
            raise ParameterError(
                f"the rollout needs C-contiguous float64 states (B, {self.n}) and {what} (B, {self.m}); got "
                f"{getattr(X, 'shape', X)}, {getattr(U, 'shape', U)}"
            )

    def check(
        self, X: Array, U: Array, P: Any, PRE: Any, h: float, substeps: int, horizon: int, thr_h: float, thr_s: float
    ) -> tuple[npt.NDArray[np.bool_], Array]:
        """``(ok, worst)`` of the candidates ``U`` (B, m) at the states ``X`` (B, n)."""
        self._rows(X, U, "candidates")
        ok, worst = np.empty(X.shape[0], dtype=np.bool_), np.empty(X.shape[0])
        self._pick(X.shape[0], 0)(X, U, int(horizon), float(thr_h), float(thr_s), ok, worst)
        return ok, worst

    def decide(
        self,
        X: Array,
        A: Array,
        P: Any,
        PRE: Any,
        h: float,
        substeps: int,
        horizon: int,
        margin: float,
        tol: float,
        iterations: int,
        per_input: bool,
        low: Array,
        high: Array,
    ) -> tuple[Array, Array, npt.NDArray[np.bool_], Array, npt.NDArray[np.int8]]:
        """:meth:`shields.rollout.RolloutCheck.decide` on the step function (no parameter box)."""
        self._rows(X, A, "actions")
        B = X.shape[0]
        U, lam, worst = np.empty_like(A), np.empty(B), np.empty(B)
        feasible, code = np.empty(B, dtype=np.bool_), np.empty(B, dtype=np.int8)
        low, high = np.ascontiguousarray(low, dtype=np.float64), np.ascontiguousarray(high, dtype=np.float64)
        self._pick(B, 1)(
            X, A, int(horizon), float(margin), float(tol), int(iterations), bool(per_input), low, high, U, lam,
            feasible, worst, code,
        )  # fmt: skip
        return U, lam, feasible, worst, code


def backup_rollout(
    model: DiscreteModel, barriers: StateBarriers, law: BackupLaw, P: Array, c: float, low: Array, high: Array
) -> StepRollout:
    """The rollout of ``law`` (linear, clipped to [low, high]) to its level set ``(x - x_eq)' P (x - x_eq) <= c``
    on the discrete ``model`` under ``barriers``; built once per process for each such problem."""
    if law.gain is None:
        raise ParameterError("a backup rollout on a discrete model needs a linear backup law (a gain)")
    compiled = model.compiled and barriers.compiled
    key = (model.step, barriers.values, law.x_eq, law.u_eq, law.gain, *map(float, low), *map(float, high))
    P_bytes = np.ascontiguousarray(P, dtype=np.float64).tobytes()
    return _backup_rollout(key, P_bytes, float(c), model.n, model.m, compiled)


@lru_cache(maxsize=32)
def _backup_rollout(key: tuple[Any, ...], P_bytes: bytes, c: float, n: int, m: int, compiled: bool) -> StepRollout:
    step, values, x_eq, u_eq, gain = key[:5]
    low, high = np.array(key[5 : 5 + m]), np.array(key[5 + m :])
    Pm = np.frombuffer(P_bytes).reshape(n, n)
    law = linear_law(np.array(x_eq), np.array(u_eq), np.array(gain), low, high, compiled)
    return StepRollout(step, law, values, level_set(np.array(x_eq), Pm, c, compiled), n, m, compiled)


def linear_law(x_eq: Array, u_eq: Array, K: Array, low: Array, high: Array, compiled: bool) -> Any:
    """:math:`\\pi_B(x) = \\mathrm{clip}(u_{eq} - K (x - x_{eq}), low, high)` as a leaf (one state -> (m,))."""
    x_eq, u_eq, K = (np.ascontiguousarray(a, dtype=np.float64) for a in (x_eq, u_eq, K))
    low, high = (np.ascontiguousarray(a, dtype=np.float64) for a in (low, high))
    m, n = K.shape

    def law(x: Array) -> Array:  # pragma: no cover (compiled)
        u = np.empty(m)
        for i in range(m):
            v = u_eq[i]
            for j in range(n):
                v -= K[i, j] * (x[j] - x_eq[j])
            u[i] = min(max(v, low[i]), high[i])
        return u

    return numba.njit(cache=False)(law) if compiled else law


def level_set(x_eq: Array, P: Array, c: float, compiled: bool) -> Any:
    """The backup set :math:`1 - (x - x_{eq})^T P (x - x_{eq}) / c \\ge 0` as a leaf (one state -> (1,))."""
    x_eq, P = np.ascontiguousarray(x_eq, dtype=np.float64), np.ascontiguousarray(P, dtype=np.float64)
    n, inv_c = x_eq.shape[0], 1.0 / float(c)

    def terminal(x: Array) -> Array:  # pragma: no cover (compiled)
        v = 0.0
        for i in range(n):
            for j in range(n):
                v += (x[i] - x_eq[i]) * P[i, j] * (x[j] - x_eq[j])
        out = np.empty(1)
        out[0] = 1.0 - v * inv_c
        return out

    return numba.njit(cache=False)(terminal) if compiled else terminal
