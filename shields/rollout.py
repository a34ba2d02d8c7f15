"""The backup rollout, compiled: does a candidate action keep the plant recoverable?

One implementation for every backup shield, written as ordinary Numba code
closed over four leaves, each a function of one state that writes its values
into an output array:

- the period :math:`x^+ = F(x, u, p)`, in place: RK4 of the model's
  derivative (``substeps`` steps of ``h`` per control period, the input held)
  for an ODE model (:func:`ode_rollout`), the user's step for a discrete one
  (:func:`discrete_rollout`);
- the backup law :math:`\\pi_B(x)`;
- the barriers :math:`h_i(x)`;
- the terminal test :math:`s_i(x)` (the backup set is :math:`\\{s_i \\ge 0\\}`),
  and optionally the proved cells (:mod:`shields.proved_set`).

For each row ``b`` of a batch, from the state ``X[b]``, at each parameter row
``P[v]`` (the vertices of a robust shield's box; one row otherwise):

1. the commands already sent and not yet applied, ``PRE[b, j]`` (an input
   delay), one period each;
2. the candidate action ``U[b]`` for one period;
3. the backup law until the state lies in the backup set
   :math:`\\{s_i(x) \\ge \\text{thr}_s\\}` or in a proved cell whose periods fit
   the horizon, at most ``horizon`` periods.

The candidate passes when every state after each period has every barrier
:math:`h_i \\ge \\text{thr}_h` and the rollout ends in the backup set (NaN
fails), at every parameter row (a failure at one ends the check).
``worst[b]`` is the smallest barrier value met. The backup shield's whole
decision (the agent's action, else the backup action and the bisection of the
blend factor) runs in the same compiled code (:meth:`Rollout.decide`). A batch
of :data:`PARALLEL_ROWS` rows or more runs its rows on Numba's threads, as many
as :mod:`shields.threads` gives. When a leaf cannot be compiled (a user's step
that Numba refuses), the same functions run as Python.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import Any, NamedTuple

import numba
import numpy as np
import numpy.typing as npt
import sympy as sp
from numba.np.unsafe.ndarray import to_fixed_tuple

from safe_envs.backup import BackupLaw
from safe_envs.discrete import DiscreteModel, StateBarriers
from safe_envs.errors import ParameterError
from safe_envs.kernels import array_leaf, derivative_leaves, rk4_step
from safe_envs.types import Array
from shields.threads import threads

__all__ = [
    "Rollout",
    "ode_rollout",
    "discrete_rollout",
    "PARALLEL_ROWS",
    "CODE_CERTIFIED",
    "CODE_INACTIVE",
    "CODE_BACKUP",
    "CODE_OUTSIDE",
    "CODE_BLENDED",
    "CODE_SOME_VERTICES",
]

#: :meth:`Rollout.decide`'s ``code`` of a row: the agent's action certified, the shield not active yet (set by the
#: caller), the backup action, the backup action outside the certified set, a blend, the backup action whose
#: plan passes at some vertices of a parameter box but not all (see :meth:`Rollout.decide`)
CODE_CERTIFIED, CODE_INACTIVE, CODE_BACKUP, CODE_OUTSIDE, CODE_BLENDED, CODE_SOME_VERTICES = range(6)

#: batches of at least this many rows are checked on Numba's threads (each row's rollout is independent, so
#: the results are the same bit for bit); smaller ones, where starting the threads costs more, in one loop
PARALLEL_ROWS = 64


def _parallel(rows: int) -> bool:
    """Whether a batch of ``rows`` rows runs on Numba's threads (at least :data:`PARALLEL_ROWS` and more than
    one thread: :func:`shields.threads.threads`)."""
    return rows >= PARALLEL_ROWS and threads() > 1


def _python(fn: Any) -> Any:
    return fn


def _jit(compiled: bool, inline: bool = False) -> Callable[[Any], Any]:
    """Numba's compiler (``inline``: into each caller, at Numba's level), or the function as Python."""
    if not compiled:
        return _python
    return numba.njit(cache=False, inline="always") if inline else numba.njit(cache=False)


class Kernels(NamedTuple):
    """The batch functions of one rollout: ``check``, ``decide`` and their forms on Numba's threads."""

    check: Callable[..., None]
    decide: Callable[..., None]
    check_parallel: Callable[..., None]
    decide_parallel: Callable[..., None]


def rk4_period(step: Any) -> Any:
    """The period leaf of an ODE: ``period(y, u, p, hs, substeps)`` advances ``y`` in place by ``substeps``
    steps of :func:`safe_envs.kernels.rk4_step` (no signals) of ``h`` (s; ``hs = (h, h / 2, h / 6)``, computed
    once per rollout), the input ``u`` held."""

    @numba.njit(cache=False, inline="always")
    def period(y: Array, u: Any, p: Any, hs: tuple[float, float, float], substeps: int) -> None:  # pragma: no cover
        h, h2, h6 = hs
        step(y, u, p, (), (), (), h, h2, h6)  # (the first step outside the loop: one step is straight-line code)
        for _ in range(substeps - 1):
            step(y, u, p, (), (), (), h, h2, h6)

    return period


def kernels(
    period: Any, law: Any, barriers: Any, terminal: Any, sizes: tuple[int, int, int], compiled: bool
) -> Kernels:
    """The rollout's batch functions closed over its leaves (see the module docstring): ``period(y, u, p, hs,
    substeps)`` in place, ``law(x)``, ``barriers(x)`` and ``terminal(x)`` each an array or a tuple of values.
    ``sizes``: the widths of a state, an input and a parameter row; ``compiled``: every leaf is a Numba
    function, and so are the loops."""
    n, m, n_p = sizes
    jit, small = _jit(compiled), _jit(compiled, inline=True)
    if compiled:

        @small
        def fixed(a: Array) -> Any:  # pragma: no cover (compiled)
            """A parameter row or an input as a tuple: values the compiler keeps in registers."""
            return to_fixed_tuple(a, n_p)

    else:
        fixed = tuple

    @small
    def safe(y: Array, thr_h: float, w: float) -> tuple[bool, float]:  # pragma: no cover (compiled)
        """Whether every barrier at ``y`` is >= thr_h, and the smallest value met so far."""
        good = True
        for v in barriers(y):
            if v < w:
                w = v
            if not v >= thr_h:
                good = False
        return good, w

    @small
    def inside(y: Array, thr_s: float) -> bool:  # pragma: no cover (compiled)
        for v in terminal(y):
            if not v >= thr_s:
                return False
        return True

    @small
    def cell(y, vertex, cR, cx, clo, cinv, ccount, cstride, csteps, cbound):  # type: ignore[no-untyped-def]  # pragma: no cover
        """The proof of the cell that holds ``y`` at the parameter row ``vertex``: (periods, bound); periods -1
        where ``y`` is in no proved cell (NaN is in none)."""
        idx = 0
        for i in range(cR.shape[0]):
            xi = 0.0
            for j in range(n):
                xi += cR[i, j] * (y[j] - cx[j])
            t = (xi - clo[i]) * cinv[i]
            if not (t >= 0.0 and t < ccount[i]):
                return -1, 0.0
            idx += int(t) * cstride[i]
        return csteps[vertex, idx], cbound[vertex, idx]

    @jit
    def one(x, u, P, pre, h, substeps, horizon, thr_h, thr_s, y, cR, cx, clo, cinv, ccount, cstride, csteps, cbound):  # type: ignore[no-untyped-def]  # pragma: no cover
        """One candidate ``u`` at the state ``x``, parameter row after row: whether it passes, and the smallest
        barrier value met; ``y`` (n,) is scratch (the state rolled out)."""
        hs = (h, h / 2, h / 6)
        w = np.inf
        for vertex in range(P.shape[0]):
            p = fixed(P[vertex])
            for i in range(n):
                y[i] = x[i]
            good = True
            for j in range(pre.shape[0]):
                period(y, pre[j], p, hs, substeps)
                good, w = safe(y, thr_h, w)
                if not good:
                    break
            if good:
                period(y, u, p, hs, substeps)
                good, w = safe(y, thr_h, w)
            done = False
            if good:
                for j in range(horizon + 1):
                    done = inside(y, thr_s)
                    if not done and csteps.shape[1]:  # (a proved cell ends the rollout: shields.proved_set)
                        n_cell, w_cell = cell(y, vertex, cR, cx, clo, cinv, ccount, cstride, csteps, cbound)
                        if n_cell >= 0 and j + n_cell <= horizon:
                            done = True
                            if w_cell < w:
                                w = w_cell
                    if done or j == horizon:
                        break
                    period(y, law(y), p, hs, substeps)
                    good, w = safe(y, thr_h, w)
                    if not good:
                        break
            if not (good and done):
                return False, w
        return True, w

    @small
    def mix(ua: Array, ub: Any, lam: float, low: Array, high: Array, i: int) -> float:  # pragma: no cover
        """Input ``i`` of the blend (1 - lam) ua + lam ub, clipped to the bounds."""
        return min(max((1.0 - lam) * ua[i] + lam * ub[i], low[i]), high[i])

    @jit
    def blend(x, ua, ub, P, pre, h, substeps, horizon, thr_h, thr_s, iterations, per_input, low, high, best, u, y,  # type: ignore[no-untyped-def]  # pragma: no cover
              cells):  # fmt: skip
        """The bisection on the blend factor of :class:`shields.BackupShield`; ``u`` receives the accepted
        candidate; returns (the largest factor kept, the smallest barrier value along its rollout)."""
        cand = np.empty(m)
        lo, hi = 0.0, 1.0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if mid == lo or mid == hi:  # (the interval stops changing: no further candidate)
                break
            for i in range(m):
                cand[i] = mix(ua, ub, mid, low, high, i)
            good, w = one(x, cand, P, pre, h, substeps, horizon, thr_h, thr_s, y, *cells)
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
                    good, w = one(x, cand, P, pre, h, substeps, horizon, thr_h, thr_s, y, *cells)
                    if good:
                        hi_i, best = mid, w
                    else:
                        lo_i = mid
                        cand[i] = keep
            top = max(top, hi_i)
            u[i] = cand[i]
        return top, best

    def check(X, U, P, PRE, h, substeps, horizon, thr_h, thr_s, ok, worst, cells):  # type: ignore[no-untyped-def]  # pragma: no cover
        S = np.empty(X.shape)
        for b in numba.prange(X.shape[0]):
            ok[b], worst[b] = one(X[b], U[b], P, PRE[b], h, substeps, horizon, thr_h, thr_s, S[b], *cells)

    def decide(X, A, P, PRE, h, substeps, horizon, margin, tol, iterations, per_input, low, high, U, lam, feasible,  # type: ignore[no-untyped-def]  # pragma: no cover
               worst, code, cells):  # fmt: skip
        cR, cx, clo, cinv, ccount, cstride, csteps, cbound = cells
        S = np.empty(X.shape)
        for b in numba.prange(X.shape[0]):
            x, pre, y = X[b], PRE[b], S[b]
            good, w = one(x, A[b], P, pre, h, substeps, horizon, margin + tol, tol, y, *cells)
            if good:
                U[b, :] = A[b]
                lam[b], feasible[b], worst[b], code[b] = 0.0, True, w - margin, CODE_CERTIFIED
                continue
            ub = law(x)
            for i in range(m):
                U[b, i] = ub[i]
            good, w = one(x, U[b], P, pre, h, substeps, horizon, margin, 0.0, y, *cells)
            lam[b], feasible[b], worst[b] = 1.0, good, w - margin
            code[b] = CODE_BACKUP if good else CODE_OUTSIDE
            if not good and P.shape[0] > 1:  # (the plan at each vertex alone: the plant's own may pass)
                some, w_some = False, np.inf
                for v in range(P.shape[0]):
                    g1, w1 = one(x, U[b], P[v : v + 1], pre, h, substeps, horizon, margin, 0.0, y, cR, cx, clo, cinv,
                                 ccount, cstride, csteps[v : v + 1], cbound[v : v + 1])  # fmt: skip
                    if g1:
                        some, w_some = True, min(w_some, w1)
                if some:
                    feasible[b], worst[b], code[b] = True, w_some - margin, CODE_SOME_VERTICES
            if good and iterations:
                top, best = blend(x, A[b], ub, P, pre, h, substeps, horizon, margin + tol, tol, iterations, per_input,
                                  low, high, worst[b] + margin, U[b], y, cells)  # fmt: skip
                lam[b], worst[b] = top, best - margin
                if top < 1.0:
                    code[b] = CODE_BLENDED

    if not compiled:
        return Kernels(check, decide, check, decide)
    parallel = numba.njit(cache=False, parallel=True)
    return Kernels(jit(check), jit(decide), parallel(check), parallel(decide))


@lru_cache(maxsize=32)
def no_cells(n: int, rows: int) -> tuple[Any, ...]:
    """The proved cells' arguments of no proved cell (``rows`` parameter rows, no cell), built once per shape (a
    robust shield without cells asks for them at every check; no kernel writes them, and they stay writeable
    arrays so that the kernels keep one compiled signature)."""
    z = np.zeros(n)
    zi = np.zeros(n, dtype=np.int64)
    return (np.eye(n), z, z, z, zi, zi, np.zeros((rows, 0), dtype=np.int32), np.zeros((rows, 0)))


def _contiguous(a: Any) -> bool:
    return type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous


class Rollout:
    """The compiled backup rollout of one shield (see the module docstring), from its kernels and sizes.

    ``P`` (V, p) holds the parameter rows, shared by every row of a batch; ``PRE`` (B, d, m) the pending inputs;
    :attr:`cells` the proved cells' arrays (:meth:`shields.proved_set.ProvedCells.kernel_args`), none by default.
    """

    def __init__(self, kernels: Kernels, n: int, m: int, p: int, compiled: bool) -> None:
        self._kernels, self.n, self.m, self.p, self.compiled = kernels, n, m, p, compiled
        self.cells: tuple[Any, ...] = no_cells(n, 1)
        self._warm = False

    def _pick(self, rows: int, which: int) -> Callable[..., None]:
        if not self._warm and self.compiled:  # (compiled once, on empty batches: no episode pauses later)
            self._warm = True
            X, U, P, PRE = np.empty((0, self.n)), np.empty((0, self.m)), np.zeros((1, self.p)), np.empty((0, 0, self.m))
            self.check(X, U, P, PRE, 1.0, 1, 1, 0.0, 0.0)
            self.decide(X, U, P, PRE, 1.0, 1, 1, 0.0, 0.0, 1, False, np.zeros(self.m), np.zeros(self.m))
        return self._kernels[which + 2 * (self.compiled and _parallel(rows))]

    def _cells_for(self, P: Array) -> tuple[Any, ...]:
        """The proved cells' arrays for the parameter rows ``P``: the shield's own cells when they have a row per
        row of ``P``, else none (the rollout then runs to the backup set)."""
        if self.cells[6].shape[0] == P.shape[0]:
            return self.cells
        return no_cells(self.n, P.shape[0])

    def _rows(self, X: Array, U: Array, P: Array | None, PRE: Array | None, what: str) -> tuple[Array, Array]:
        """``(P, PRE)`` checked (None: the one empty parameter row, no pending input). The compiled loops read
        exactly these shapes: states ``X`` (B, n), ``what`` ``U`` (B, m), parameter rows ``P`` (V >= 1, p) and
        pending inputs ``PRE`` (B, d, m), C-contiguous float64; anything else raises :class:`ParameterError`
        (the last line before memory the loops must not read)."""
        n, m, p = self.n, self.m, self.p
        B = X.shape[0] if isinstance(X, np.ndarray) and X.ndim == 2 else -1
        P = np.zeros((1, p)) if P is None else P
        PRE = np.empty((max(B, 0), 0, m)) if PRE is None else PRE
        if not all(_contiguous(a) for a in (X, U, P, PRE)):
            raise ParameterError("the rollout takes C-contiguous float64 arrays (states, inputs, parameters, pending)")
        if (
            X.shape != (B, n)
            or U.shape != (B, m)
            or P.ndim != 2
            or P.shape[0] < 1
            or P.shape[1] != p
            or (PRE.ndim != 3 or PRE.shape[0] != B or PRE.shape[2] != m)
        ):
            raise ParameterError(
                f"the rollout needs states (B, {n}), {what} (B, {m}), parameters (V >= 1, {p}) and pending inputs "
                f"(B, d, {m}); got {X.shape}, {U.shape}, {P.shape}, {PRE.shape}"
            )
        return P, PRE

    def check(
        self, X: Array, U: Array, P: Array | None, PRE: Array | None, h: float, substeps: int, horizon: int,
        thr_h: float, thr_s: float,
    ) -> tuple[npt.NDArray[np.bool_], Array]:  # fmt: skip
        """``(ok, worst)`` of the candidates ``U`` (B, m) at the states ``X`` (B, n): whether each passes at every
        parameter row, and the smallest barrier value met (over the rows checked)."""
        P, PRE = self._rows(X, U, P, PRE, "candidates")
        ok, worst = np.empty(X.shape[0], dtype=np.bool_), np.empty(X.shape[0])
        self._pick(X.shape[0], 0)(X, U, P, PRE, float(h), int(substeps), int(horizon), float(thr_h), float(thr_s),
                                  ok, worst, self._cells_for(P))  # fmt: skip
        return ok, worst

    def decide(
        self, X: Array, A: Array, P: Array | None, PRE: Array | None, h: float, substeps: int, horizon: int,
        margin: float, tol: float, iterations: int, per_input: bool, low: Array, high: Array,
    ) -> tuple[Array, Array, npt.NDArray[np.bool_], Array, npt.NDArray[np.int8]]:  # fmt: skip
        """:class:`shields.BackupShield`'s decision for the agent actions ``A`` (B, m, in the bounds) at the
        states ``X`` (B, n): ``(U, lam, feasible, worst, code)``.

        A row whose action passes with ``tol`` to spare (every barrier >= ``margin + tol``, the backup set
        entered with ``tol``) keeps it (``code`` :data:`CODE_CERTIFIED`, lambda 0). Otherwise the backup action
        :math:`\\pi_B(x)` is checked without the spare (``feasible``; :data:`CODE_BACKUP`, or
        :data:`CODE_OUTSIDE` when it fails: the state is outside the certified set; with several parameter rows,
        a backup action whose plan passes at some vertex alone is :data:`CODE_SOME_VERTICES`, feasible, ``worst``
        the smallest over the vertices that pass), and where it passes the blend factor lambda of
        ``(1 - lambda) A + lambda pi_B`` is bisected ``iterations`` times, the smallest found to pass with the
        spare kept (:data:`CODE_BLENDED` when below 1); ``per_input`` (several inputs): then each input's own
        factor, bisected below lambda in turn with the others held, ``lam`` the largest of them. ``worst``: the
        smallest barrier value along the accepted candidate's rollout, minus ``margin``.
        """
        P, PRE = self._rows(X, A, P, PRE, "actions")
        m = self.m
        if np.shape(low) != (m,) or np.shape(high) != (m,):
            raise ParameterError(f"the bounds must have shape ({m},), got {np.shape(low)} and {np.shape(high)}")
        low, high = np.ascontiguousarray(low, dtype=np.float64), np.ascontiguousarray(high, dtype=np.float64)
        B = X.shape[0]
        U, lam, worst = np.empty_like(A), np.empty(B), np.empty(B)
        feasible, code = np.empty(B, dtype=np.bool_), np.empty(B, dtype=np.int8)
        self._pick(B, 1)(
            X, A, P, PRE, float(h), int(substeps), int(horizon), float(margin), float(tol), int(iterations),
            bool(per_input), low, high, U, lam, feasible, worst, code, self._cells_for(P),
        )  # fmt: skip
        return U, lam, feasible, worst, code


def ode_rollout(
    xdot: Sequence[sp.Expr],
    states: Sequence[sp.Symbol],
    inputs: Sequence[sp.Symbol],
    params: Sequence[sp.Symbol],
    law: Sequence[sp.Expr],
    barriers: Sequence[sp.Expr],
    terminal: Sequence[sp.Expr],
) -> Rollout:
    """The rollout of an ODE model ``xdot`` (SymPy, of ``states``, ``inputs`` and ``params``), its backup ``law``,
    ``barriers`` and ``terminal`` test (expressions of the states); the kernels are built once per process for
    each such problem (compiled on their first call)."""
    key = (
        tuple(sp.sympify(e) for e in xdot), tuple(states), tuple(inputs), tuple(params),
        tuple(sp.sympify(e) for e in law), tuple(sp.sympify(e) for e in barriers),
        tuple(sp.sympify(e) for e in terminal),
    )  # fmt: skip
    return Rollout(_ode_kernels(*key), len(states), len(inputs), len(params), True)


@lru_cache(maxsize=32)
def _ode_kernels(
    xdot: tuple[sp.Expr, ...],
    states: tuple[sp.Symbol, ...],
    inputs: tuple[sp.Symbol, ...],
    params: tuple[sp.Symbol, ...],
    law: tuple[sp.Expr, ...],
    barriers: tuple[sp.Expr, ...],
    terminal: tuple[sp.Expr, ...],
) -> Kernels:
    period = rk4_period(rk4_step(*derivative_leaves(xdot, states, inputs, params, ()), len(states)))
    leaves = (array_leaf(law, states), array_leaf(barriers, states), array_leaf(terminal, states))
    return kernels(period, *leaves, (len(states), len(inputs), len(params)), True)


def discrete_rollout(
    model: DiscreteModel, barriers: StateBarriers, law: BackupLaw, P: Array, c: float, low: Array, high: Array
) -> Rollout:
    """The rollout of ``law`` (linear, clipped to [low, high]) to its level set ``(x - x_eq)' P (x - x_eq) <= c``
    on the discrete ``model`` under ``barriers``; built once per process for each such problem. No parameter
    rows (``P`` of the kernels is (1, 0)); ``h`` and ``substeps`` are not used."""
    if law.gain is None:
        raise ParameterError("a backup rollout on a discrete model needs a linear backup law (a gain)")
    compiled = model.compiled and barriers.compiled
    key = (model.step, barriers.values, law.x_eq, law.u_eq, law.gain, *map(float, low), *map(float, high))
    P_bytes = np.ascontiguousarray(P, dtype=np.float64).tobytes()
    kernels_ = _discrete_kernels(key, P_bytes, float(c), model.n, model.m, compiled)
    return Rollout(kernels_, model.n, model.m, 0, compiled)


@lru_cache(maxsize=32)
def _discrete_kernels(key: tuple[Any, ...], P_bytes: bytes, c: float, n: int, m: int, compiled: bool) -> Kernels:
    step, values, x_eq, u_eq, gain = key[:5]
    low, high = np.array(key[5 : 5 + m]), np.array(key[5 + m :])
    Pm = np.frombuffer(P_bytes).reshape(n, n)
    jit = _jit(compiled)

    @jit
    def period(y: Array, u: Array, p: Any, hs: Any, substeps: int) -> None:  # pragma: no cover (compiled)
        y[:] = step(y, u)

    law = linear_law(np.array(x_eq), np.array(u_eq), np.array(gain), low, high, compiled)
    terminal = level_set(np.array(x_eq), Pm, c, compiled)
    return kernels(period, law, values, terminal, (n, m, 0), compiled)


def linear_law(x_eq: Array, u_eq: Array, K: Array, low: Array, high: Array, compiled: bool) -> Any:
    """:math:`\\pi_B(x) = \\mathrm{clip}(u_{eq} - K (x - x_{eq}), low, high)` as a leaf (one state -> (m,))."""
    x_eq, u_eq, K = (np.ascontiguousarray(a, dtype=np.float64) for a in (x_eq, u_eq, K))
    low, high = (np.ascontiguousarray(a, dtype=np.float64) for a in (low, high))
    m, n = K.shape

    def law(x: Array) -> Array:  # pragma: no cover (compiled)
        out = np.empty(m)
        for i in range(m):
            v = u_eq[i]
            for j in range(n):
                v -= K[i, j] * (x[j] - x_eq[j])
            out[i] = min(max(v, low[i]), high[i])
        return out

    return _jit(compiled)(law)


def level_set(x_eq: Array, P: Array, c: float, compiled: bool) -> Any:
    """The backup set :math:`1 - (x - x_{eq})^T P (x - x_{eq}) / c \\ge 0` as a leaf (one state -> (1,))."""
    x_eq, P = np.ascontiguousarray(x_eq, dtype=np.float64), np.ascontiguousarray(P, dtype=np.float64)
    n, inv_c = x_eq.shape[0], 1.0 / float(c)

    def terminal(x: Array) -> tuple[float]:  # pragma: no cover (compiled)
        v = 0.0
        for i in range(n):
            for j in range(n):
                v += (x[i] - x_eq[i]) * P[i, j] * (x[j] - x_eq[j])
        return (1.0 - v * inv_c,)

    return _jit(compiled)(terminal)
