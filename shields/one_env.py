r"""The compiled evaluations of one env's certification around its projection: two calls a step.

The certifier of one env (the scalar shield's step, :meth:`shields.Certifier.certify`) needs, before the
projection, the barrier values and the rows ``A u >= b`` of every condition at the state, and after it
the barrier values at the next sample predicted with the nominal model (RK4 over ``dt``). Each is a
compiled batch loop of its own (:func:`safe_envs.kernels.batch_function`, the model's
:attr:`~safe_envs.model.ControlAffineModel.rk4_function`); here those same loops are called from one
compiled function before the projection and one after, so one env's step pays two calls instead of five,
with the same arithmetic (the loops themselves are shared, not rewritten).

The rows are compiled where every condition says how (:meth:`shields.conditions.Condition.one_env_rows`:
the loop of its time-invariant rows, or the SMCBF's row with its ``h_d(t)`` handed over at each step);
otherwise the rows are evaluated in Python, the barriers and the prediction compiled all the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from safe_envs.barrier import Barrier
from safe_envs.kernels import compile_kernel
from safe_envs.model import ControlAffineModel
from safe_envs.types import Array
from safe_envs.vector import barrier_values_batch
from shields.conditions import Condition

__all__ = ["OneEnvKernels"]


@lru_cache(maxsize=64)
def _compiled(bar: Any, rows: tuple[tuple[Any, bool], ...], rk4: Any, predicts: bool) -> tuple[Any, Any]:
    """The two compiled calls of :class:`OneEnvKernels` (cached per kernels, which their own builders cache
    per expressions): ``now(X, HX, R0, ...)`` (a parametric condition's ``P_i`` before its ``R_i``) the
    barriers into ``HX`` (``bar``) and each condition's rows into its ``R`` (``rows``: its kernel and whether
    it takes parameters, :meth:`shields.conditions.Condition.one_env_rows`); ``after(X, U, P, W, h, steps,
    Y, HN)`` the prediction into ``Y`` (``rk4``, or ``X`` itself when not ``predicts``), its barriers into
    ``HN``, and whether one of them is negative."""
    args = "".join(f", P{i}, R{i}" if params else f", R{i}" for i, (_, params) in enumerate(rows))
    calls = [f"    rows{i}(X, P{i}, R{i})" if params else f"    rows{i}(X, R{i})" for i, (_, params) in enumerate(rows)]
    now = [f"def now(X, HX{args}):", "    bar(X, HX)", *calls]
    kernels = {f"rows{i}": kernel for i, (kernel, _) in enumerate(rows)}
    after = [
        "def after(X, U, P, W, h, steps, Y, HN):",
        "    rk4(X, U, P, W, h, steps, Y)" if predicts else "    Y[:] = X",
        "    bar(Y, HN)",
        "    for j in range(HN.shape[1]):",
        "        if HN[0, j] < 0.0:",
        "            return True",
        "    return False",
    ]
    return (
        compile_kernel("\n".join(now), "now", bar=bar, **kernels),
        compile_kernel("\n".join(after), "after", bar=bar, rk4=rk4),
    )


class OneEnvKernels:
    """``now(x, t) -> (h, A, b)`` and ``next(x, u) -> (h_next, below)`` of one env, each one compiled call.

    Parameters
    ----------
    barriers, conditions : the certifier's; the rows are compiled when every condition says how
        (:meth:`shields.conditions.Condition.one_env_rows`), else only the barriers and the prediction.
    model : the nominal model of the prediction.
    h_step, steps : the prediction's RK4 step (s) and their number (0: no prediction, the barriers now).
    c_e : the design offset added to every row's right-hand side.
    """

    def __init__(
        self,
        barriers: Sequence[Barrier],
        conditions: Sequence[Condition],
        model: ControlAffineModel,
        h_step: float,
        steps: int,
        c_e: float,
    ) -> None:
        self._conditions = tuple(conditions)
        self._bars = barrier_values_batch(tuple(barriers))
        self._model = model
        self._m, self._c_e = model.m, float(c_e)
        self._h_step, self._steps = float(h_step), int(steps)
        self._nb = len(barriers)
        #: the prediction's (empty) parameters and signals
        self._P, self._W = np.empty((1, 0)), np.empty((1, 3 * self._steps, 0))
        self._built = False

    def _build(self) -> None:
        """The compiled calls, the conditions' parameters and the rows' outputs (written by each call: what
        is handed out of them is copied)."""
        specs = [c.one_env_rows() for c in self._conditions]
        #: whether the rows are compiled too; else the barriers only
        self.rows = all(spec is not None for spec in specs)
        ready = [spec for spec in specs if spec is not None] if self.rows else []
        self._params = [params for _, params in ready]
        self._k = [c.n_rows for c in self._conditions] if self.rows else []
        self._R = [np.empty((1, k * (self._m + 1))) for k in self._k]
        rows = tuple((kernel, params is not None) for kernel, params in ready)
        self._now, self._next = _compiled(self._bars.kernel, rows, self._model.rk4_function.kernel, self._steps > 0)
        self._built = True

    def __getstate__(self) -> dict[str, Any]:
        """For copies and pickles: without what :meth:`_build` makes (rebuilt on first use, from caches)."""
        state = {k: v for k, v in self.__dict__.items() if k in _KEPT}
        state["_built"] = False
        return state

    def now(self, x1: Array, t: float) -> tuple[Array, Array | None, Array | None]:
        """At the state ``x1`` (1, n) and time ``t`` (s): the barrier values (1, n_barriers) and the stacked rows
        ``A`` (k, m), ``b`` (k,) with C_e, as :meth:`shields.Certifier.barrier_values` and
        :meth:`~shields.Certifier.rows` give them for that batch of one (``A``, ``b`` None when the rows are
        not compiled: :attr:`rows`)."""
        if not self._built:
            self._build()
        h = np.empty((1, self._nb))
        args: list[Array] = []
        for params, R in zip(self._params, self._R):
            args += [R] if params is None else [params(t), R]
        self._now(x1, h, *args)
        if not self.rows:
            return h, None, None
        m = self._m
        parts = [(R[0, : k * m].reshape(k, m), R[0, k * m :]) for R, k in zip(self._R, self._k)]
        if len(parts) == 1:
            A, b = parts[0][0].copy(), parts[0][1].copy()
        else:
            A, b = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        return h, A, (b + self._c_e if self._c_e else b)

    def next(self, x1: Array, u: Array) -> tuple[Array, bool]:
        """The barrier values (1, n_barriers) at the next sample from ``x1`` (1, n) with the action ``u`` (m,)
        held (:meth:`shields.Certifier.predict_barriers_batch` of that batch of one), and whether one of
        them is negative."""
        if not self._built:
            self._build()
        h = np.empty((1, self._nb))
        below = self._next(x1, u.reshape(1, -1), self._P, self._W, self._h_step, self._steps, np.empty_like(x1), h)
        return h, below


#: what a copy or a pickle of :class:`OneEnvKernels` keeps
_KEPT = ("_conditions", "_bars", "_model", "_m", "_c_e", "_h_step", "_steps", "_nb", "_P", "_W")
