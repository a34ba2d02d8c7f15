r"""The certification of a one-row, one-input shield in one compiled loop.

The thesis's single-input shields (the pendulums' ECBFs (6.15), (6.40), the
ACC's CBF (6.72)) certify with the explicit solution (2.19): one row
:math:`a(x)u \ge b(x)` and the action bounds make an interval. Their whole
step — the barrier values, the row, the projection onto the interval and the
barrier values at the next sample predicted by RK4 with the nominal model —
is compiled here into one loop over the envs, from the same expressions the
separate steps evaluate (:meth:`shields.conditions.Condition.row_exprs`, the
barriers, the nominal model): one call per step instead of a dozen array
operations, for one env (the scalar shield) and for N (the batched shield)
alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
import sympy as sp

from safe_envs.barrier import Barrier
from safe_envs.kernels import compile_kernel, names, rk4_lines, row_function
from safe_envs.model import ControlAffineModel
from safe_envs.types import AnyArray, Array, BoolArray, IntArray
from shields.conditions import Condition
from shields.solvers import INTERVAL_STATUS, interval_projection_one

__all__ = ["FusedCertifier", "FUSED_STATUS"]


@lru_cache(maxsize=64)
def _fused_kernel(
    a: sp.Expr,
    b: sp.Expr,
    barriers: tuple[sp.Expr, ...],
    xdot: tuple[sp.Expr, ...],
    states: tuple[sp.Symbol, ...],
    inputs: tuple[sp.Symbol, ...],
    transition: tuple[tuple[float, ...], ...] | None = None,
) -> Any:
    """The compiled loops of :class:`FusedCertifier` for row ``a u >= b`` (cached per expressions): over a
    batch of envs, and for one env (its scalars returned, no arrays to allocate but the barrier values).

    ``transition``: for an affine model, the rows ``[Phi_i, Gamma_i, c_i]`` of the prediction
    ``y = Phi x + Gamma v + c`` that RK4 computes (:func:`rk4_transition`), used instead of the stages."""
    n, nb = len(states), len(barriers)
    row = row_function([a, b], states)
    bar = row_function(list(barriers), states)
    f = row_function(list(xdot), [*states, *inputs])
    xs, ys = ", ".join(f"x{i}" for i in range(n)), ", ".join(f"y{i}" for i in range(n))

    def call(k: str | None, shift: str, stage: int) -> str:  # the nominal model, the input v held
        y = [f"y{i}" for i in range(n)] if k is None else [f"y{i} + {shift} * {k}{i}" for i in range(n)]
        return f"f({', '.join(y + ['v'])})"

    one = [  # one env, row b of X: writes HX[r], HN[r] and returns (v, ok, code, slack)
        "def one(X, b, a, P, HX, HN, r):",
        "    lo, hi, ce, h = P[0], P[1], P[2], P[3]",  # (one array of the scalars: a cheaper call)
        "    steps = int(P[4])",
        "    h2 = h / 2",
        "    h6 = h / 6",
        *(f"    x{i} = X[b, {i}]" for i in range(n)),
        f"    {names('g', nb)} = bar({xs})",
        *(f"    HX[r, {j}] = g{j}" for j in range(nb)),
        f"    aa, bb = row({xs})",
        "    v, ok, code, slack = interval(a, aa, bb + ce, lo, hi)",
        "    if not math.isfinite(v):",  # (infinite bounds): the bounded agent action
        "        v, ok, code = min(max(a, lo), hi), False, code + 6",
        *_prediction_lines(n, call, transition),
        f"    {names('p', nb)} = bar({ys})",
        *(f"    HN[r, {j}] = p{j}" for j in range(nb)),
        f"    if ok and ({' or '.join(f'p{j} < 0.0' for j in range(nb))}):",
        "        ok, code = False, code + 3",
        "    return v, ok, code, slack",
    ]

    def loop(name: str, barriers_out: str, at: str) -> list[str]:  # over the batch; the barriers into HX, HN
        return [
            f"def {name}(X, Ain, P, U, FEAS, CODE, SLACK, {barriers_out}, NORM, HIT):",
            "    hits, bad = 0, 0",
            "    for b in range(X.shape[0]):",
            f"        v, ok, code, slack = one(X, b, Ain[b, 0], P, {at})",
            "        U[b, 0], FEAS[b], CODE[b], SLACK[b] = v, ok, code, slack",
            "        d = v - Ain[b, 0]",
            "        NORM[b] = abs(d)",
            "        HIT[b] = abs(d) > P[5]",
            "        hits += HIT[b]",
            "        bad += not ok",
            "    return hits, bad",
        ]

    body = [
        *loop("kernel", "HX, HN", "HX, HN, b"),
        # the brief report's: the barrier values of every env into one scratch H (2, nb), not returned
        *loop("kernel_brief", "H", "H[0:1], H[1:2], 0"),
        # a training loop's plant step: the envs ROWS of the full arrays, their outcomes tallied per env
        "def kernel_tally(X, Ain, ROWS, P, H, U, HIT, NORM, HITS, BAD):",
        "    for j in range(ROWS.size):",  # (indices out of range: refused before anything is written)
        "        if ROWS[j] < 0 or ROWS[j] >= X.shape[0]:",
        "            return -1, j",
        "    hits, bad = 0, 0",
        "    for j in range(ROWS.size):",
        "        b = ROWS[j]",
        "        v, ok, code, slack = one(X, b, Ain[b, 0], P, H[0:1], H[1:2], 0)",
        "        d = v - Ain[b, 0]",
        "        U[b, 0], NORM[b], HIT[b] = v, abs(d), abs(d) > P[5]",
        "        HITS[b] += HIT[b]",
        "        BAD[b] += not ok",
        "        hits += HIT[b]",
        "        bad += not ok",
        "    return hits, bad",
        "def kernel_one(X, a, P, H):",  # one env (X (1, n)): H (2, nb) the barriers now and next; no arrays out
        "    v, ok, code, slack = one(X, 0, a, P, H[0:1], H[1:2], 0)",
        "    d = v - a",
        "    return v, ok, code, slack, abs(d), abs(d) > P[5]",
    ]
    helpers = {"row": row, "bar": bar, "f": f, "interval": interval_projection_one}
    env = compile_kernel("\n".join(one), "one", **helpers)
    source = "\n".join(body)
    loops = ("kernel", "kernel_one", "kernel_brief", "kernel_tally")
    return tuple(compile_kernel(source, name, one=env) for name in loops)


#: ``solver_status`` by the fused loop's code: the closed form's (0 kept, 1 projected, 2 infeasible), + 3 when
#: the next sample is predicted unsafe, + 6 when the closed form was not finite (the bounded agent action instead)
FUSED_STATUS = np.array(
    [*INTERVAL_STATUS, *(s + "; next sample predicted unsafe" for s in INTERVAL_STATUS)]
    + [s + "; non-finite" for s in INTERVAL_STATUS],
    dtype=object,
)


def _prediction_lines(n: int, call: Any, transition: tuple[tuple[float, ...], ...] | None) -> list[str]:
    """Source lines of the next sample ``y`` from ``x`` and the input ``v``: the RK4 stages, or the affine
    map they amount to for an affine model (each row summed in a fixed order, constants in full)."""
    if transition is None:
        return [
            *(f"    y{i} = x{i}" for i in range(n)),
            "    for s in range(steps):",
            *rk4_lines(n, call, "y", " " * 8),
        ]
    lines = []
    for i, row in enumerate(transition):
        terms = [f"{row[j]!r} * x{j}" for j in range(n)] + [f"{row[n]!r} * v"]
        lines.append(f"    y{i} = ({' + '.join(terms)}) + {row[n + 1]!r}")
    return lines


def rk4_transition(model: ControlAffineModel, h: float, steps: int) -> tuple[tuple[float, ...], ...]:
    """For an affine one-input model, the map ``y = Phi x + Gamma v + c`` of ``steps`` RK4 steps of ``h`` s
    with the input ``v`` held, as rows ``[Phi_i, Gamma_i, c_i]``: RK4 of an affine field is affine, so it is
    read off the RK4 step itself at the origin and the unit vectors."""
    n = model.n
    basis = np.vstack([np.zeros(n), np.eye(n), np.zeros(n)])
    inputs = np.zeros((n + 2, 1))
    inputs[-1, 0] = 1.0
    y = model.rk4_batch(basis, inputs, h, steps)
    c = y[0]
    Phi, Gamma = (y[1 : n + 1] - c).T, y[n + 1] - c
    return tuple(tuple(float(v) for v in (*Phi[i], Gamma[i], c[i])) for i in range(n))


def _outputs(B: int) -> tuple[Array, Array, Array, BoolArray, BoolArray, Any]:
    """The batch loops' outputs for B envs: ``u`` (B, 1), ``slack``, ``norm``, ``feasible``, ``hit`` and the
    status ``code`` (separate arrays: views of one cost more in the loops' calls)."""
    return (
        np.empty((B, 1)),
        np.empty(B),
        np.empty(B),
        np.empty(B, dtype=bool),
        np.empty(B, dtype=bool),
        np.empty(B, dtype=np.int8),
    )


class FusedCertifier:
    """``certify(a, x) -> (u, feasible, status, slack, h, h_next, norm, hit)`` for B envs, compiled on first use.

    ``a`` (B, 1) agent actions, ``x`` (B, n) states; ``u`` (B, 1) the certified actions
    (:func:`shields.solvers.interval_projection_one`), ``feasible`` (B,) whether every
    row and bound holds and the next sample is predicted safe, ``status`` (B,) the
    :data:`FUSED_STATUS` texts, ``slack`` (B,) the row violation of ``u``, ``h`` and
    ``h_next`` (B, n_barriers) the barriers now and at the next sample (RK4 of the
    nominal model over ``steps`` substeps of ``h_step`` s, the input held; ``steps``
    0: now), ``norm`` (B,) ``|u - a|``, ``hit`` (B,) whether that is an intervention (larger than
    ``tol``, :func:`shields.certifier.round_off`). The same decisions as
    :meth:`shields.Shield.certify_batch` makes around the separate steps.
    """

    def __init__(
        self,
        condition: Condition,
        barriers: Sequence[Barrier],
        model: ControlAffineModel,
        lo: float,
        hi: float,
        c_e: float,
        h_step: float,
        steps: int,
        tol: float,
    ) -> None:
        rows = condition.row_exprs()
        if rows is None or len(rows[1]) != 1 or model.m != 1:
            raise ValueError("a fused certifier needs one time-invariant row and one input")
        self._rows = rows
        self._barriers = tuple(barriers)
        self._model = model
        self._h_step, self._steps = float(h_step), int(steps)
        #: the kernels' P: lo, hi, c_e, h_step, steps (a small integer, exact as a float), tol
        self._packed = np.array([lo, hi, c_e, h_step, steps, tol], dtype=np.float64)
        self._kernel: Any = None
        #: the brief loop's barrier values, written and not read (its report has none)
        self._scratch = np.empty((2, len(self._barriers)))

    def _build(self) -> Any:
        (A,), (b,) = self._rows
        xdot = tuple(sp.Matrix(self._model.x_dot_expr))
        bars = tuple(br.h_expr for br in self._barriers)
        h_step, steps = self._h_step, self._steps
        transition = rk4_transition(self._model, h_step, steps) if steps and self._model.is_affine() else None
        return _fused_kernel(
            sp.sympify(A[0]), sp.sympify(b), bars, xdot, self._model.states, self._model.inputs, transition
        )

    def certify(self, a: Array, x: Array) -> tuple[Array, BoolArray, AnyArray, Array, Array, Array, Array, BoolArray]:
        """The certified actions (B, 1) of the actions ``a`` (B, 1) and their report: ``(u, feasible, status,
        slack, h, h_next, norm, hit)``."""
        B, nb = x.shape[0], len(self._barriers)
        u, slack, norm, feasible, hit, code = _outputs(B)
        h, h_next = np.empty((B, nb)), np.empty((B, nb))
        self._kernels()[0](x, a, self._packed, u, feasible, code, slack, h, h_next, norm, hit)
        return u, feasible, FUSED_STATUS.take(code), slack, h, h_next, norm, hit

    def certify_brief(self, a: Array, x: Array) -> tuple[Array, BoolArray, AnyArray, Array, Array, BoolArray, int, int]:
        """:meth:`certify` without the barrier values (what a brief report holds), and the counts of the
        interventions and of the infeasible envs: ``(u, feasible, status, slack, norm, hit, hits, bad)``."""
        u, slack, norm, feasible, hit, code = _outputs(x.shape[0])
        hits, bad = self._kernels()[2](x, a, self._packed, u, feasible, code, slack, self._scratch, norm, hit)
        return u, feasible, FUSED_STATUS.take(code), slack, norm, hit, hits, bad

    def certify_one(self, a: float, x: Array) -> tuple[float, bool, int, float, Array, float, bool]:
        """:meth:`certify` of one env, the agent action ``a`` and the state ``x`` (1, n), as Python scalars: the
        scalar shield's step, ``(v, ok, code, slack, H, norm, hit)`` with ``code`` the index of its
        :data:`FUSED_STATUS` text and ``H`` (2, n_barriers) the barrier values now and next (the texts and
        the rows of ``H`` are looked up only for the steps that report them)."""
        H = np.empty((2, len(self._barriers)))
        v, ok, code, slack, norm, hit = self._kernels()[1](x, a, self._packed, H)
        return v, ok, code, slack, H, norm, hit

    def certify_tally(self, x: Array, rows: IntArray, tally: Any) -> tuple[int, int]:
        """:meth:`certify_brief` of the envs ``rows`` of the states ``x`` (N, n) with the actions (N, 1) that
        ``tally`` holds (a :class:`shields.vector.ShieldTally`), tallied into it: each env's certified action,
        whether it was an intervention and its correction norm, and its counts of interventions and
        infeasible steps. Returns the counts of this call ``(interventions, infeasible)``, or ``(-1, j)``
        when ``rows[j]`` is not an env index (nothing written)."""
        k = self._kernels()[3]
        return k(x, tally.actions, rows, self._packed, self._scratch, tally.certified, tally.intervened,
                 tally.correction, tally.interventions, tally.infeasible)  # fmt: skip

    def _kernels(self) -> tuple[Any, Any, Any, Any]:
        """The compiled loops (batch, one env, brief batch, tallied rows), built on first use."""
        if self._kernel is None:
            self._kernel = self._build()
        return self._kernel
