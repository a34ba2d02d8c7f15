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
:math:`h_i \\ge \\text{thr}_h` and the rollout ends in the backup set (NaN fails).
``worst[b]`` is the smallest barrier value met. The parameters ``P[b]`` are
arguments of the dynamics, so one kernel checks every vertex of a parameter box.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.kernels import compile_kernel, names, rk4_lines, row_function

__all__ = ["rollout_check"]

Array = npt.NDArray[np.float64]


@lru_cache(maxsize=32)
def _kernel(
    xdot: tuple[sp.Expr, ...],
    states: tuple[sp.Symbol, ...],
    inputs: tuple[sp.Symbol, ...],
    params: tuple[sp.Symbol, ...],
    law: tuple[sp.Expr, ...],
    barriers: tuple[sp.Expr, ...],
    terminal: tuple[sp.Expr, ...],
) -> Any:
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

    body = [
        "def kernel(X, U, P, PRE, h, substeps, horizon, thr_h, thr_s, ok, worst):",
        "    h2 = h / 2",
        "    h6 = h / 6",
        "    for b in range(X.shape[0]):",
        *(f"        x{i} = X[b, {i}]" for i in range(n)),
        *(f"        p{i} = P[b, {i}]" for i in range(p)),
        "        w = np.inf",
        "        good = True",
        "        for j in range(PRE.shape[1]):",
        *(f"            u{i} = PRE[b, j, {i}]" for i in range(m)),
        *block(step, 8),
        *block(check, 12),
        "            if not good:",
        "                break",
        "        if good:",
        *(f"            u{i} = U[b, {i}]" for i in range(m)),
        *block(step, 8),
        *block(check, 12),
        "        inside = False",
        "        if good:",
        "            for j in range(horizon + 1):",
        *block(terminal_in, 16),
        "                if inside or j == horizon:",
        "                    break",
        f"                {names('u', m)} = pi({xs})",
        *block(step, 12),
        *block(check, 16),
        "                if not good:",
        "                    break",
        "        ok[b] = good and inside",
        "        worst[b] = w",
    ]
    return compile_kernel("\n".join(body), "kernel", f=f, pi=pi, hb=hb, sb=sb, np=np)


def rollout_check(
    xdot: Sequence[sp.Expr],
    states: Sequence[sp.Symbol],
    inputs: Sequence[sp.Symbol],
    params: Sequence[sp.Symbol],
    law: Sequence[sp.Expr],
    barriers: Sequence[sp.Expr],
    terminal: Sequence[sp.Expr],
) -> Callable[..., tuple[npt.NDArray[np.bool_], Array]]:
    """``check(X, U, P, PRE, h, substeps, horizon, thr_h, thr_s) -> (ok, worst)`` (see the module docstring).

    ``X`` (B, n) states, ``U`` (B, m) candidates, ``P`` (B, p) parameters, ``PRE`` (B, d, m) pending inputs,
    ``h`` the RK4 step (s), ``horizon`` the backup periods at most. Compiled on the first call.
    """
    key = (
        tuple(sp.sympify(e) for e in xdot),
        tuple(states),
        tuple(inputs),
        tuple(params),
        tuple(sp.sympify(e) for e in law),
        tuple(sp.sympify(e) for e in barriers),
        tuple(sp.sympify(e) for e in terminal),
    )
    kernel: list[Any] = []

    def check(
        X: Array, U: Array, P: Array, PRE: Array, h: float, substeps: int, horizon: int, thr_h: float, thr_s: float
    ) -> tuple[npt.NDArray[np.bool_], Array]:
        if not kernel:
            kernel.append(_kernel(*key))
        ok = np.empty(X.shape[0], dtype=np.bool_)
        worst = np.empty(X.shape[0])
        kernel[0](X, U, P, PRE, float(h), int(substeps), int(horizon), float(thr_h), float(thr_s), ok, worst)
        return ok, worst

    return check
