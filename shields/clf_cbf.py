r"""The CLF-CBF QP controller (2.15), (B.7): a tracking objective as a relaxed CLF, safety as hard CBF rows.

.. math::

    (u^*, \delta^*) = \arg\min_{(u,\delta)} \tfrac12 [u;\delta]^T H [u;\delta] + F(x)^T [u;\delta]
    \quad \text{s.t.}\quad
    L_fV + L_gV\,u + c_V V - \delta \le 0, \quad
    L_f h + L_g h\, u + \gamma h \ge 0, \quad u_{lo}(x) \le u \le u_{hi}(x).

The default cost is :math:`H = \mathrm{diag}(2 I_m, 2 p_\delta)`, :math:`F = 0`
(the ACC set-up of 6.4.2.3 writes :math:`H = \mathrm{diag}(1, p_\delta)`; only the
ratio matters). (6.72) uses :math:`H = 2\,\mathrm{diag}(1, p_\delta)` and
:math:`F = -2 [F_r/M_h, 0]`: pass ``F`` as a function of the state.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.barrier import Barrier
from safe_envs.errors import ParameterError, is_real
from safe_envs.model import ControlAffineModel, compile_vector
from safe_envs.types import Array
from shields.conditions import CBFCondition, Condition
from shields.solvers import Solver, make_solver

__all__ = ["ClfCbfQP", "ClfCbfResult"]

Bounds = tuple[npt.ArrayLike, npt.ArrayLike] | Callable[[Array], tuple[npt.ArrayLike, npt.ArrayLike]]


@dataclass
class ClfCbfResult:
    """Solution of the CLF-CBF QP at one state."""

    u: Array
    delta: float
    feasible: bool
    status: str
    V: float
    h: Array


class ClfCbfQP:
    """CLF-CBF QP controller (2.15), (B.7).

    Parameters
    ----------
    model : ControlAffineModel
    clf : sympy.Expr
        The control Lyapunov function V(x) (relative degree one), e.g. (6.65), (6.69).
    barriers : sequence of Barrier
        Relative-degree-one CBFs, each with alpha(h) = gamma h; or give ``conditions``.
    c_v : float
        CLF decay rate c_V > 0 (1/s).
    gamma : float
        CBF rate (1/s), for ``barriers``.
    p_delta : float
        Weight of the relaxation delta in the default H.
    H : array (m+1, m+1), optional
        Cost matrix; default diag(2, ..., 2, 2 p_delta).
    F : array (m+1,) or callable x -> (m+1,), optional
        Linear cost; default zero.
    input_bounds : (lo, hi) or callable x -> (lo, hi), optional
        Bounds on u (the ACC comfort bounds are state dependent).
    conditions : sequence of Condition, optional
        Safety rows of any kind (instead of ``barriers``).
    solver : "active_set" (default: the exact QP), "osqp", "hildreth" or a Solver.
    """

    def __init__(
        self,
        model: ControlAffineModel,
        clf: sp.Expr,
        barriers: Sequence[Barrier] = (),
        *,
        c_v: float,
        gamma: float = 1.0,
        p_delta: float = 100.0,
        H: npt.ArrayLike | None = None,
        F: npt.ArrayLike | Callable[[Array], npt.ArrayLike] | None = None,
        input_bounds: Bounds | None = None,
        conditions: Sequence[Condition] = (),
        solver: str | Solver = "active_set",
    ) -> None:
        self.model = model
        m = model.m
        if not (is_real(c_v) and np.isfinite(c_v) and c_v > 0):
            raise ParameterError(f"c_v must be a positive number (1/s), got {c_v!r}")
        if not (is_real(p_delta) and np.isfinite(p_delta) and p_delta > 0):
            raise ParameterError(f"p_delta must be a positive number, got {p_delta!r}")
        self.c_v = float(c_v)
        V = sp.sympify(clf)
        extra = V.free_symbols - set(model.states)
        if extra:
            raise ParameterError(f"clf contains symbols {sorted(map(str, extra))} that are not states of the model")
        grad = sp.Matrix([V]).jacobian(sp.Matrix(model.states))
        self._V = compile_vector([V, (grad * model.f_expr)[0], *list(grad * model.g_expr)], model.states)
        self.conditions: tuple[Condition, ...] = tuple(conditions) + tuple(
            CBFCondition(b, model, gamma) for b in barriers
        )
        self.H = np.diag([2.0] * m + [2.0 * float(p_delta)]) if H is None else np.asarray(H, dtype=np.float64)
        if self.H.shape != (m + 1, m + 1):
            raise ParameterError(f"H must have shape ({m + 1}, {m + 1}) for [u, delta], got {self.H.shape}")
        if np.any(np.linalg.eigvalsh(0.5 * (self.H + self.H.T)) <= 0):
            raise ParameterError("H must be symmetric positive definite")
        self.F = F
        self.input_bounds = input_bounds
        self.solver: Solver = make_solver(solver)
        if not self.solver.general_qp:
            raise ParameterError(
                f"the {self.solver.name} solution projects onto one row, but the CLF-CBF QP has a CLF row, CBF "
                "rows and its own cost: use solver='active_set', 'osqp' or 'hildreth'"
            )

    def _bounds(self, x: Array) -> tuple[Array, Array]:
        m = self.model.m
        if self.input_bounds is None:
            return np.full(m, -np.inf), np.full(m, np.inf)
        lo, hi = self.input_bounds(x) if callable(self.input_bounds) else self.input_bounds
        return np.broadcast_to(np.asarray(lo, float), (m,)).copy(), np.broadcast_to(np.asarray(hi, float), (m,)).copy()

    def solve(self, x: npt.ArrayLike, t: float = 0.0) -> ClfCbfResult:
        """The QP at state ``x`` (and time ``t`` for time-varying conditions)."""
        x = self.model.as_states(x)
        m = self.model.m
        V, A, b = self._rows(x[None], t)
        F = np.zeros(m + 1) if self.F is None else np.asarray(self.F(x) if callable(self.F) else self.F, float)
        lo, hi = self._bounds(x)
        sol = self.solver.minimize(self.H, F, A[0], b[0], np.append(lo, -np.inf), np.append(hi, np.inf))
        h = np.array([float(c.barrier.value(x)) for c in self.conditions])
        return ClfCbfResult(
            u=sol.u[:m], delta=float(sol.u[m]), feasible=sol.feasible, status=sol.status, V=float(V[0]), h=h
        )

    def _rows(self, x: Array, t: float | Array) -> tuple[Array, Array, Array]:
        """V (B,) and the QP's rows on [u, delta] at states (B, n): A (B, 1 + k, m + 1), b (B, 1 + k).

        The CLF row as ">=": delta - L_g V u >= L_f V + c_V V; then the safety rows, delta-free.
        """
        n_b = x.shape[0]
        v = self._V(x)
        V, LfV, LgV = v[:, 0], v[:, 1], v[:, 2:]
        rows_A = [np.concatenate([-LgV, np.ones((n_b, 1))], axis=1)[:, None, :]]
        rows_b = [(LfV + self.c_v * V)[:, None]]
        for c in self.conditions:
            A, b = c.rows(x, t)
            rows_A.append(np.concatenate([A, np.zeros(A.shape[:2] + (1,))], axis=2))
            rows_b.append(b)
        return V, np.concatenate(rows_A, axis=1), np.concatenate(rows_b, axis=1)

    def solve_batch(self, x: npt.ArrayLike, t: float | Array = 0.0) -> tuple[Array, Array, Array]:
        """The QP at B states (B, n) at once: ``(u (B, m), delta (B,), feasible (B,))``.

        Each problem is solved as :meth:`solve` solves it, by the solver's batch method
        (:meth:`shields.solvers.Solver.minimize_batch`: one compiled loop for the default); ``F`` and
        ``input_bounds``, when callables, get the (B, n) states and return (B, m + 1) and (B, m) arrays.
        """
        x = self.model.as_states(x)
        n_b, m = x.shape[0], self.model.m
        _, A, b = self._rows(x, t)
        if self.F is None:
            F = np.zeros((n_b, m + 1))
        else:
            F = np.broadcast_to(np.asarray(self.F(x) if callable(self.F) else self.F, float), (n_b, m + 1))
        if self.input_bounds is None:
            lo, hi = np.full((n_b, m), -np.inf), np.full((n_b, m), np.inf)
        else:
            lo, hi = self.input_bounds(x) if callable(self.input_bounds) else self.input_bounds
        lo = np.broadcast_to(np.asarray(lo, float).reshape(-1, m) if np.ndim(lo) else np.full((1, m), lo), (n_b, m))
        hi = np.broadcast_to(np.asarray(hi, float).reshape(-1, m) if np.ndim(hi) else np.full((1, m), hi), (n_b, m))
        z, feasible = self.solver.minimize_batch(
            self.H,
            np.ascontiguousarray(F),
            A,
            b,
            np.concatenate([lo, np.full((n_b, 1), -np.inf)], axis=1),
            np.concatenate([hi, np.full((n_b, 1), np.inf)], axis=1),
        )
        return z[:, :m], z[:, m], feasible

    def __call__(self, x: npt.ArrayLike, t: float = 0.0) -> Array:
        """The control input u*(x)."""
        return self.solve(x, t).u
