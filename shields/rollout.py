"""The backup rollout, compiled: does a candidate action keep the plant recoverable?

For each row ``b`` of a batch, :func:`rollout_check` integrates the rollout
dynamics (RK4, ``substeps`` steps per control period, the input held) from the
state ``X[b]``:

1. the commands already sent and not yet applied, ``PRE[b, j]`` (an input
   delay), one period each;
2. the candidate action ``U[b]`` for one period;
3. the backup law :math:`\\pi_B` (re-evaluated at each period) until the state
   lies in the backup set :math:`\\{s_i(x) \\ge \\text{thr}_s\\}`, at most
   ``horizon`` periods.

The candidate passes when every sample after each period has every barrier
:math:`h_i \\ge \\text{thr}_h` and the rollout ends in the backup set (NaN fails),
at every vertex ``P[v]`` of a parameter box (the parameters are arguments of
the dynamics; a failure at one vertex ends the check). ``worst[b]`` is the
smallest barrier value met. The backup shield's whole decision (the agent's
action, else the backup action and the bisection of the blend factor) runs in
the same compiled code (:meth:`RolloutCheck.decide`). A batch of :data:`PARALLEL_ROWS` rows or more
runs its rows on Numba's threads, as many as :mod:`shields.threads` gives.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.errors import ParameterError
from safe_envs.kernels import compile_kernel, names, rk4_lines, row_function
from safe_envs.types import Array
from shields.threads import threads

__all__ = [
    "RolloutCheck",
    "PARALLEL_ROWS",
    "CODE_CERTIFIED",
    "CODE_INACTIVE",
    "CODE_BACKUP",
    "CODE_OUTSIDE",
    "CODE_BLENDED",
    "CODE_SOME_VERTICES",
]

#: :meth:`RolloutCheck.decide`'s ``code`` of a row: the agent's action certified, the shield not active yet (set
#: by the caller), the backup action, the backup action outside the certified set, a blend, the backup action
#: whose plan passes at some vertices of a parameter box but not all (see :meth:`RolloutCheck.decide`)
CODE_CERTIFIED, CODE_INACTIVE, CODE_BACKUP, CODE_OUTSIDE, CODE_BLENDED, CODE_SOME_VERTICES = range(6)

#: batches of at least this many rows are checked on Numba's threads (each row's rollout is independent, so
#: the results are the same bit for bit); smaller ones, where starting the threads costs more, in one loop
PARALLEL_ROWS = 64


def _parallel(rows: int) -> bool:
    """Whether a batch of ``rows`` rows runs on Numba's threads (at least :data:`PARALLEL_ROWS` and more than
    one thread: :func:`shields.threads.threads`)."""
    return rows >= PARALLEL_ROWS and threads() > 1


@lru_cache(maxsize=32)
def _kernels(
    xdot: tuple[sp.Expr, ...],
    states: tuple[sp.Symbol, ...],
    inputs: tuple[sp.Symbol, ...],
    params: tuple[sp.Symbol, ...],
    law: tuple[sp.Expr, ...],
    barriers: tuple[sp.Expr, ...],
    terminal: tuple[sp.Expr, ...],
) -> tuple[Any, ...]:
    """The ``(check, decide)`` batch kernels and their parallel forms (``prange`` over the rows), each compiled
    on its first call (see :func:`rollout_check`)."""
    n, m, p = len(states), len(inputs), len(params)
    f = row_function(xdot, [*states, *inputs, *params])
    pi = row_function(law, states)
    hb = row_function(barriers, states)
    sb = row_function(terminal, states)
    xs = names("x", n).rstrip(",")
    us = names("u", m).rstrip(",")
    ps = names("p", p).rstrip(",")
    args = ", ".join(a for a in (us, ps) if a)

    def call(k: str | None, shift: str, stage: int) -> str:
        x = [f"x{i}" for i in range(n)] if k is None else [f"x{i} + {shift} * {k}{i}" for i in range(n)]
        return f"f({', '.join(x)}, {args})"

    step = ["    for s in range(substeps):", *("        " + line for line in rk4_lines(n, call, "x", ""))]
    check = [
        f"hv = hb({xs})",
        "for v in hv:",
        "    if v < w:",
        "        w = v",
        "    if not v >= thr_h:",
        "        good = False",
    ]
    terminal_in = [
        f"sv = sb({xs})",
        "inside = True",
        "for v in sv:",
        "    if not v >= thr_s:",
        "        inside = False",
    ]

    def block(lines: Sequence[str], indent: int) -> list[str]:
        return [" " * indent + line for line in lines]

    one = [  # one candidate at one state, vertex after vertex (a failure at one ends the check)
        f"def one(x, u, P, pre, h, substeps, horizon, thr_h, thr_s, {CELLS}):",
        "    h2 = h / 2",
        "    h6 = h / 6",
        "    w = np.inf",
        "    for vertex in range(P.shape[0]):",
        *(f"        x{i} = x[{i}]" for i in range(n)),
        *(f"        p{i} = P[vertex, {i}]" for i in range(p)),
        "        good = True",
        "        for j in range(pre.shape[0]):",
        *(f"            u{i} = pre[j, {i}]" for i in range(m)),
        *block(step, 8),
        *block(check, 12),
        "            if not good:",
        "                break",
        "        if good:",
        *(f"            u{i} = u[{i}]" for i in range(m)),
        *block(step, 8),
        *block(check, 12),
        "        inside = False",
        "        if good:",
        "            for j in range(horizon + 1):",
        *block(terminal_in, 16),
        "                if not inside and csteps.shape[1]:",  # (a proved cell ends the rollout: shields.proved_set)
        f"                    n_cell, w_cell = cell({xs}, vertex, {CELLS})",
        "                    if n_cell >= 0 and j + n_cell <= horizon:",
        "                        inside = True",
        "                        if w_cell < w:",
        "                            w = w_cell",
        "                if inside or j == horizon:",
        "                    break",
        f"                {names('u', m)} = pi({xs})",
        *block(step, 12),
        *block(check, 16),
        "                if not good:",
        "                    break",
        "        if not (good and inside):",
        "            return False, w",
        "    return True, w",
    ]
    check_kernel = [
        f"def check(X, U, P, PRE, h, substeps, horizon, thr_h, thr_s, ok, worst, {CELLS}):",
        "    for b in prange(X.shape[0]):",
        f"        ok[b], worst[b] = one(X[b], U[b], P, PRE[b], h, substeps, horizon, thr_h, thr_s, {CELLS})",
    ]

    def mix(lam: str) -> str:  # input i of the blend (1 - lam) ua + lam ub, clipped to the bounds
        return f"min(max((1.0 - {lam}) * ua[i] + {lam} * ub[i], low[i]), high[i])"

    blend_one = [  # the bisection on lambda of BackupShield for one row; u receives the accepted candidate
        "def blend_one(x, ua, ub, P, pre, h, substeps, horizon, thr_h, thr_s, iterations, per_input, low, high,"
        f" best, u, {CELLS}):",
        "    cand = np.empty(ua.shape[0])",
        "    lo = 0.0",
        "    hi = 1.0",
        "    for it in range(iterations):",
        "        mid = 0.5 * (lo + hi)",
        "        if mid == lo or mid == hi:",  # (the interval stops changing: no further candidate)
        "            break",
        "        for i in range(cand.shape[0]):",
        f"            cand[i] = {mix('mid')}",
        f"        good, w = one(x, cand, P, pre, h, substeps, horizon, thr_h, thr_s, {CELLS})",
        "        if good:",
        "            hi = mid",
        "            best = w",
        "        else:",
        "            lo = mid",
        "    for i in range(cand.shape[0]):",  # the accepted candidate (the backup action itself for 1)
        f"        cand[i] = ub[i] if hi == 1.0 else {mix('hi')}",
        "    top = 0.0",
        "    for i in range(cand.shape[0]):",  # then each input's own factor, the others held
        "        lo_i = 0.0",
        "        hi_i = hi",
        "        if per_input and hi > 0.0 and cand.shape[0] > 1:",
        "            for it in range(iterations):",
        "                mid = 0.5 * (lo_i + hi_i)",
        "                if mid == lo_i or mid == hi_i:",
        "                    break",
        "                keep = cand[i]",
        f"                cand[i] = {mix('mid')}",
        f"                good, w = one(x, cand, P, pre, h, substeps, horizon, thr_h, thr_s, {CELLS})",
        "                if good:",
        "                    hi_i = mid",
        "                    best = w",
        "                else:",
        "                    lo_i = mid",
        "                    cand[i] = keep",
        "        top = max(top, hi_i)",
        "        u[i] = cand[i]",
        "    return top, best",
    ]
    decide_kernel = [  # BackupShield's decision for each row: the agent's action, else the backup's blend
        "def decide(X, A, P, PRE, h, substeps, horizon, margin, tol, iterations, per_input, low, high, U, lam,"
        f" feasible, worst, code, {CELLS}):",
        "    for b in prange(X.shape[0]):",
        "        x = X[b]",
        f"        good, w = one(x, A[b], P, PRE[b], h, substeps, horizon, margin + tol, tol, {CELLS})",
        "        if good:",
        "            U[b, :] = A[b]",
        "            lam[b], feasible[b], worst[b], code[b] = 0.0, True, w - margin, CERTIFIED",
        "            continue",
        f"        ub = np.array(pi({', '.join(f'x[{i}]' for i in range(n))}))",
        f"        good, w = one(x, ub, P, PRE[b], h, substeps, horizon, margin, 0.0, {CELLS})",
        "        U[b, :] = ub",
        "        lam[b], feasible[b], worst[b], code[b] = 1.0, good, w - margin, BACKUP if good else OUTSIDE",
        "        if not good and P.shape[0] > 1:",  # (the plan at each vertex alone: the plant's own may pass)
        "            some, w_some = False, np.inf",
        "            for vertex in range(P.shape[0]):",
        "                g1, w1 = one(x, ub, P[vertex : vertex + 1], PRE[b], h, substeps, horizon, margin, 0.0,"
        " cR, cx, clo, cinv, ccount, cstride, csteps[vertex : vertex + 1], cbound[vertex : vertex + 1])",
        "                if g1:",
        "                    some, w_some = True, min(w_some, w1)",
        "            if some:",
        "                feasible[b], worst[b], code[b] = True, w_some - margin, SOME_VERTICES",
        "        if good and iterations:",
        "            top, best = blend_one(x, A[b], ub, P, PRE[b], h, substeps, horizon, margin + tol, tol, iterations,"
        f" per_input, low, high, worst[b] + margin, U[b], {CELLS})",
        "            lam[b], worst[b] = top, best - margin",
        "            if top < 1.0:",
        "                code[b] = BLENDED",
    ]
    one_fn = compile_kernel("\n".join(one), "one", f=f, pi=pi, hb=hb, sb=sb, cell=_cell_kernel(n), np=np)
    blend_fn = compile_kernel("\n".join(blend_one), "blend_one", one=one_fn, np=np)
    codes = {
        "CERTIFIED": CODE_CERTIFIED,
        "BACKUP": CODE_BACKUP,
        "OUTSIDE": CODE_OUTSIDE,
        "BLENDED": CODE_BLENDED,
        "SOME_VERTICES": CODE_SOME_VERTICES,
    }
    return tuple(
        compile_kernel("\n".join(source), name, parallel, one=one_fn, blend_one=blend_fn, pi=pi, np=np, **codes)
        for parallel in (False, True)
        for source, name in ((check_kernel, "check"), (decide_kernel, "decide"))
    )


#: the proved cells' arguments of every kernel (:class:`shields.proved_set.ProvedCells`, :meth:`RolloutCheck.cells`)
CELLS = "cR, cx, clo, cinv, ccount, cstride, csteps, cbound"


@lru_cache(maxsize=8)
def _cell_kernel(n: int) -> Any:
    """``cell(x0, ..., vertex, cR, ...) -> (steps, bound)``: the proof of the cell that holds the state at the
    parameter row ``vertex`` (steps -1 where the state is in no proved cell; NaN is in none)."""
    xs = ", ".join(f"x{i}" for i in range(n))
    lines = [
        f"def cell({xs}, vertex, {CELLS}):",
        "    idx = 0",
        "    for i in range(cR.shape[0]):",
        "        xi = 0.0",
        *(f"        xi += cR[i, {j}] * (x{j} - cx[{j}])" for j in range(n)),
        "        t = (xi - clo[i]) * cinv[i]",
        "        if not (t >= 0.0 and t < ccount[i]):",
        "            return -1, 0.0",
        "        idx += int(t) * cstride[i]",
        "    return csteps[vertex, idx], cbound[vertex, idx]",
    ]
    return compile_kernel("\n".join(lines), "cell")


@lru_cache(maxsize=32)
def no_cells(n: int, rows: int) -> tuple[Any, ...]:
    """The :data:`CELLS` arguments of no proved cell (``rows`` parameter rows, no cell), built once per shape (a
    robust shield without cells asks for them at every check; no kernel writes them, and they stay writeable
    arrays so that the kernels keep one compiled signature)."""
    z = np.zeros(n)
    zi = np.zeros(n, dtype=np.int64)
    return (np.eye(n), z, z, z, zi, zi, np.zeros((rows, 0), dtype=np.int32), np.zeros((rows, 0)))


def _contiguous(a: Any) -> bool:
    return type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous


class RolloutCheck:
    """The compiled backup rollout of one shield (see the module docstring); kernels built on first use.

    ``P`` (V, p) holds the parameter vertices, shared by every row; ``PRE`` (B, d, m) the pending inputs.
    """

    def __init__(
        self,
        xdot: Sequence[sp.Expr],
        states: Sequence[sp.Symbol],
        inputs: Sequence[sp.Symbol],
        params: Sequence[sp.Symbol],
        law: Sequence[sp.Expr],
        barriers: Sequence[sp.Expr],
        terminal: Sequence[sp.Expr],
    ) -> None:
        self._key = (
            tuple(sp.sympify(e) for e in xdot),
            tuple(states),
            tuple(inputs),
            tuple(params),
            tuple(sp.sympify(e) for e in law),
            tuple(sp.sympify(e) for e in barriers),
            tuple(sp.sympify(e) for e in terminal),
        )
        self._compiled: tuple[Any, ...] | None = None
        self.cells: tuple[Any, ...] = no_cells(len(self._key[1]), 1)

    @property
    def kernels(self) -> tuple[Any, ...]:
        """The ``(check, decide, parallel check, parallel decide)`` kernels; the first two compiled on first use
        (on empty batches), so that no episode pauses later to compile the blend; the parallel ones on the
        first batch of :data:`PARALLEL_ROWS` rows or more."""
        if self._compiled is None:
            self._compiled = _kernels(*self._key)
            n, m, p = (len(k) for k in self._key[1:4])
            X, U, P, PRE = np.empty((0, n)), np.empty((0, m)), np.zeros((1, p)), np.empty((0, 0, m))
            self.check(X, U, P, PRE, 1.0, 1, 1, 0.0, 0.0)
            self.decide(X, U, P, PRE, 1.0, 1, 1, 0.0, 0.0, 1, False, np.zeros(m), np.zeros(m))
        return self._compiled

    def check(
        self,
        X: Array,
        U: Array,
        P: Array,
        PRE: Array,
        h: float,
        substeps: int,
        horizon: int,
        thr_h: float,
        thr_s: float,
    ) -> tuple[npt.NDArray[np.bool_], Array]:
        """``(ok, worst)`` of the candidates ``U`` (B, m) at the states ``X`` (B, n): whether each passes at every
        vertex, and the smallest barrier value met (over the vertices checked)."""
        self._check_rows(X, U, P, PRE, "candidates")
        ok = np.empty(X.shape[0], dtype=np.bool_)
        worst = np.empty(X.shape[0])
        kernel = self.kernels[2 if _parallel(X.shape[0]) else 0]
        kernel(X, U, P, PRE, float(h), int(substeps), int(horizon), float(thr_h), float(thr_s), ok, worst,
               *self._cells_for(P))  # fmt: skip
        return ok, worst

    def _cells_for(self, P: Array) -> tuple[Any, ...]:
        """The proved cells' arrays (:data:`CELLS`) for the parameter rows ``P``: the shield's own cells when
        they have a row per row of ``P``, else none (the rollout then runs to the backup set)."""
        if self.cells[6].shape[0] == P.shape[0]:
            return self.cells
        return no_cells(len(self._key[1]), P.shape[0])

    def _check_rows(self, X: Array, U: Array, P: Array, PRE: Array, what: str) -> None:
        """The compiled loops read exactly these shapes: states ``X`` (B, n), ``what`` ``U`` (B, m), parameter
        rows ``P`` (V >= 1, p) and pending inputs ``PRE`` (B, d, m), C-contiguous float64; anything else raises
        :class:`ParameterError` (the last line before memory the loops must not read)."""
        n, m, p = (len(k) for k in self._key[1:4])
        B = X.shape[0] if isinstance(X, np.ndarray) and X.ndim == 2 else -1
        if not all(_contiguous(a) for a in (X, U, P, PRE)):
            raise ParameterError("the rollout takes C-contiguous float64 arrays (states, inputs, parameters, pending)")
        if (
            X.shape != (B, n)
            or U.shape != (B, m)
            or P.ndim != 2
            or P.shape[0] < 1
            or P.shape[1] != p
            or PRE.ndim != 3
            or PRE.shape[0] != B
            or PRE.shape[2] != m
        ):
            raise ParameterError(
                f"the rollout needs states (B, {n}), {what} (B, {m}), parameters (V >= 1, {p}) and pending inputs "
                f"(B, d, {m}); got {X.shape}, {U.shape}, {P.shape}, {PRE.shape}"
            )

    def decide(
        self,
        X: Array,
        A: Array,
        P: Array,
        PRE: Array,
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
        """:class:`shields.BackupShield`'s decision for the agent actions ``A`` (B, m, in the bounds) at the
        states ``X`` (B, n): ``(U, lam, feasible, worst, code)``.

        A row whose action passes with ``tol`` to spare (every barrier >= ``margin + tol``, the backup set
        entered with ``tol``) keeps it (``code`` :data:`CODE_CERTIFIED`, lambda 0). Otherwise the backup action
        :math:`\\pi_B(x)` is checked without the spare (``feasible``; :data:`CODE_BACKUP`, or
        :data:`CODE_OUTSIDE` when it fails: the state is outside the certified set; with several parameter rows,
        a backup action whose plan passes at some vertex alone is :data:`CODE_SOME_VERTICES`, feasible, ``worst``
        the smallest over the vertices that pass), and where it passes the
        blend factor lambda of ``(1 - lambda) A + lambda pi_B`` is bisected ``iterations`` times, the smallest
        found to pass with the spare kept (:data:`CODE_BLENDED` when below 1); ``per_input`` (several inputs):
        then each input's own factor, bisected below lambda in turn with the others held, ``lam`` the largest
        of them. ``worst``: the smallest barrier value along the accepted candidate's rollout, minus ``margin``.
        """
        self._check_rows(X, A, P, PRE, "actions")
        m = len(self._key[2])
        if np.shape(low) != (m,) or np.shape(high) != (m,):
            raise ParameterError(f"the bounds must have shape ({m},), got {np.shape(low)} and {np.shape(high)}")
        B = X.shape[0]
        U, lam, worst = np.empty_like(A), np.empty(B), np.empty(B)
        feasible, code = np.empty(B, dtype=np.bool_), np.empty(B, dtype=np.int8)
        self.kernels[3 if _parallel(B) else 1](
            X, A, P, PRE, float(h), int(substeps), int(horizon), float(margin), float(tol), int(iterations),
            bool(per_input), low, high, U, lam, feasible, worst, code, *self._cells_for(P),
        )  # fmt: skip
        return U, lam, feasible, worst, code
