"""The certifier under every shield: a nominal model, its conditions, the action bounds and a solver turn an
agent's action into the certified action and its report, for one state or a batch of states. It knows no
env: :class:`shields.Shield` and :class:`shields.VectorShield` read the state and the time from theirs and
hand them over; any controller can call it directly.

At each state the conditions give rows ``A u >= b`` (:mod:`shields.conditions`) and the solver projects
the agent's action onto them and the bounds (:mod:`shields.solvers`). The next sample is then predicted
with the nominal model (RK4 over ``dt``): a certified action whose prediction leaves the safe set gets the
sampling guard's discrete-time rows and a second solve, and is reported ``feasible=False`` when that fails
too. A one-row, one-input problem with the explicit solution runs as one compiled loop
(:mod:`shields.fused`). Its report is the ``info["shield"]`` of the shields (see :mod:`shields.wrapper`).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from safe_envs.barrier import Barrier
from safe_envs.errors import ActionError, ParameterError, action_array, is_real
from safe_envs.model import ControlAffineModel, state_rows
from safe_envs.types import AnyArray, Array, BoolArray, IntArray
from safe_envs.vector import barrier_values_batch, check_actions
from shields.conditions import Condition, DCBFCondition
from shields.fused import FUSED_STATUS, FusedCertifier
from shields.one_env import OneEnvKernels
from shields.solvers import Solver

__all__ = [
    "Certifier",
    "activity",
    "acts_at",
    "all_on",
    "correction_norms",
    "intervened",
    "round_off",
    "ROUND_OFF",
    "check_action",
    "env_report",
    "Report",
    "brief_report",
    "brief_of",
    "BRIEF_KEYS",
    "check_period",
    "check_start",
]

#: a correction smaller than this fraction of the bounds' width (of 1 where a bound is infinite) is round-off
#: of the projection, not an intervention: it is applied, but not counted
ROUND_OFF = 1e-12

#: the types whose values a report shares with its deep copy (immutable)
_SHARED = frozenset({str, float, int, bool, type(None), np.float64, np.bool_, np.int64})


class Report(dict[str, Any]):
    """One step's report of a shield (``info["shield"]``): a dict whose deep copy copies its arrays and
    shares its immutable values.

    Stable-Baselines3's ``DummyVecEnv`` deep-copies every env's info at every agent step, and
    ``copy.deepcopy`` of a plain dict of a dozen scalars and small arrays walks its dispatch value by value
    (docs/speed.md: about twice this copy). A value of another type (an object array, a list) is
    deep-copied as ``copy.deepcopy`` does, and an array met twice is copied once, as there.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any]) -> Report:
        out = Report()
        memo[id(self)] = out
        for key, v in self.items():
            kind = type(v)
            if kind in _SHARED:
                out[key] = v
            elif kind is np.ndarray and v.dtype != object:
                c = memo.get(id(v))
                if c is None:
                    c = memo[id(v)] = v.copy()
                out[key] = c
            else:
                out[key] = copy.deepcopy(v, memo)
        return out


#: the keys of a brief report (``certify_batch(..., brief=True)``): what a training loop counts
BRIEF_KEYS = ("action_out", "intervened", "feasible", "correction_norm", "slack", "solver_status")


def check_period(dt: float | None) -> float | None:
    """The control period in seconds as a float (None stays None); a :class:`ParameterError` unless positive
    and finite."""
    if dt is not None and (not is_real(dt) or not np.isfinite(dt) or dt <= 0):
        raise ParameterError(f"dt must be a positive number of seconds, got {dt!r}")
    return None if dt is None else float(dt)


def check_start(active_after: float) -> float:
    """Seconds after reset before the conditions apply, as a float; a :class:`ParameterError` unless finite
    and >= 0."""
    if not is_real(active_after) or not np.isfinite(active_after) or active_after < 0:
        raise ParameterError(f"active_after must be a non-negative number of seconds, got {active_after!r}")
    return float(active_after)


class Certifier:
    """Certified actions for one state or a batch (see the module docstring).

    Parameters
    ----------
    model : the nominal model the conditions and the prediction use.
    barriers : the certified barriers (already tightened by any margin), one condition each.
    conditions : their conditions (rows ``A u >= b``), in the order of ``barriers``.
    low, high : the action bounds, m numbers each (model units).
    solver : a :class:`Solver`; it says what it handles (rows, inputs with bounds).
    dt : the control period (s): the next sample is predicted over it; None: no prediction.
    substeps : RK4 steps of the prediction per period.
    c_e : the design offset C_e (2.20) added to every row's right-hand side.
    active_after : seconds from which the conditions apply (before, the agent's action passes).
    sample_guard : add the discrete-time rows ``h(x_{k+1}) >= 0`` when the prediction leaves the safe set.
    condition_name : the report's ``condition``.
    """

    def __init__(
        self,
        model: ControlAffineModel,
        barriers: Sequence[Barrier],
        conditions: Sequence[Condition],
        low: npt.ArrayLike,
        high: npt.ArrayLike,
        solver: Solver,
        *,
        dt: float | None = None,
        substeps: int = 1,
        c_e: float = 0.0,
        active_after: float = 0.0,
        sample_guard: bool = True,
        condition_name: str = "condition",
    ) -> None:
        self.model, self.solver, self.condition_name = model, solver, condition_name
        self.barriers: tuple[Barrier, ...] = tuple(barriers)
        self.conditions: tuple[Condition, ...] = tuple(conditions)
        self.low = np.asarray(low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(high, dtype=np.float64).reshape(-1)
        self.round_off = round_off(self.low, self.high)  # (a smaller correction is not an intervention)
        if self.low.size != model.m or self.high.size != model.m:
            raise ParameterError(
                f"the action has {self.low.size} entries but the model {model.name!r} has {model.m} inputs "
                f"{list(model.input_names)}"
            )
        bounded = bool(np.any(np.isfinite(self.low)) or np.any(np.isfinite(self.high)))
        solver.check_problem(sum(c.n_rows for c in self.conditions), model.m, bounded, len(self.barriers))
        self.dt = check_period(dt)
        self.substeps = int(substeps)
        if not is_real(c_e) or not np.isfinite(c_e):
            raise ParameterError(f"c_e must be a finite number, got {c_e!r}")
        self.c_e = float(c_e)
        self.active_after = check_start(active_after)
        if not isinstance(sample_guard, (bool, np.bool_)):
            raise ParameterError(f"sample_guard must be true or false, got {sample_guard!r}")
        #: the guard adds rows: only for a solver that takes any number of them
        self.sample_guard = bool(sample_guard) and self.dt is not None and solver.max_rows is None
        self._guards: tuple[DCBFCondition, ...] = (
            tuple(DCBFCondition(b, model, 1.0, self.dt) for b in self.barriers)  # type: ignore[arg-type]
            if self.sample_guard
            else ()
        )
        #: the one-loop certification when the problem admits it (compiled on its first use; None: the
        #: separate steps)
        self.fused = self._fused_certifier()
        #: one env's barriers, rows and prediction, compiled (:mod:`shields.one_env`), where the fused loop does
        #: not apply (made on the first such step)
        self._one: OneEnvKernels | None = None

    def reset(self) -> None:
        """Forget the conditions' memory (a new episode)."""
        for c in self.conditions:
            c.reset()

    def rows(self, x: npt.ArrayLike, t: float | Array) -> tuple[Array, Array]:
        """Stacked rows ``A u >= b`` of every condition at state ``x`` and time ``t`` (with C_e)."""
        parts = [c.rows(x, t) for c in self.conditions]
        if len(parts) == 1:
            A, b = parts[0]
        else:
            A, b = np.concatenate([p[0] for p in parts], axis=-2), np.concatenate([p[1] for p in parts], axis=-1)
        return A, (b + self.c_e if self.c_e else b)

    def certify(self, action: npt.ArrayLike, x: npt.ArrayLike, t: float) -> tuple[Array, dict[str, Any]]:
        """The certified action for ``action`` at state ``x`` and time ``t`` (s), and its report.

        :meth:`certify_batch` on one env, bit for bit (the scalar and the batched shield are one computation): a
        one-row, one-input shield with the explicit solution runs the fused loop's one-env form, another the
        one-env path of :meth:`_certify_one`.
        """
        u, _, _, parts = self.certify_parts(check_action(action, self.low.size), x, t)
        return u, self.report_of(parts)

    def certify_parts(self, a: Array, x: npt.ArrayLike, t: float) -> tuple[Array, bool, bool, Any]:
        """:meth:`certify` of an action already checked (:func:`check_action`), its report not yet built:
        ``(u, intervened, feasible, parts)``, and :meth:`report_of` builds the report from ``parts`` when it is
        wanted. A step whose report nobody reads (an action repeat's steps before its last) skips it."""
        x1 = state_rows(x, self.model.states, "model", self.model.name, batch=False)
        if self.fused is not None and acts_at(t, self.active_after):
            out = self.fused.certify_one(float(a[0]), x1)
            v, feasible, _, _, _, _, hit = out
            return np.array([v]), hit, feasible, (a, out)
        return self._certify_one(a, x1, float(t))

    def _certify_one(self, a: Array, x1: Array, t: float) -> tuple[Array, bool, bool, dict[str, Any]]:
        """:meth:`_certify_checked` of one env, its checked action ``a`` (m,) and state ``x1`` (1, n) at time
        ``t`` (s), as :meth:`certify_parts` returns it (the report built): the same decisions on the same
        arithmetic, the problem projected by the solver's :meth:`~shields.solvers.Solver.project_one` and the
        report made of the env's own values, not taken out of a batch's."""
        active = acts_at(t, self.active_after)
        one = self._one
        if one is None:
            one = self._one = OneEnvKernels(
                self.barriers, self.conditions, self.model, *self._prediction_steps(), self.c_e
            )
        h, A, b = one.now(x1, t)
        if active:
            if A is None or b is None:  # (rows in Python)
                A, b = (v[0] for v in self.rows(x1, np.array([t])))
            u, feasible, status, slack = self.solver.project_one(a, A, b, self.low, self.high)
        else:
            u, feasible, status, slack = a.copy(), True, "inactive", 0.0
        if not np.isfinite(u).all():  # never NaN: fall back to the bounded agent action
            u = np.clip(np.nan_to_num(a), self.low, self.high)
            feasible, status = False, status + "; non-finite"
        h_next, below = one.next(x1, u)
        unsafe = active and feasible and below
        if self._guards and unsafe:
            g = self._guarded(a[None], x1, np.array([t]), np.array([status], dtype=object))
            u, feasible, status, slack, h_next = g[0][0], bool(g[1][0]), g[2][0], float(g[3][0]), g[4]
            unsafe = feasible and bool((h_next < 0.0).any())
        if unsafe:
            feasible, status = False, status + "; next sample predicted unsafe"
        corr = u - a
        hit = bool(intervened(corr[None], self.round_off)[0])
        report = Report({
            "action_in": a.copy(),
            "action_out": u.copy(),
            "correction": corr,
            "correction_norm": float(correction_norms(corr[None])[0]),
            "intervened": hit,
            "active": active,
            "h": h[0],
            "feasible": feasible,
            "predicted_h": h_next[0],
            "slack": slack,
            "solver_status": status,
            "condition": self.condition_name,
        })  # fmt: skip
        return u, hit, feasible, report

    def report_of(self, parts: Any) -> dict[str, Any]:
        """The report of a step from the ``parts`` that :meth:`certify_parts` returned."""
        if type(parts) is not tuple:  # (the separate steps: their report is already built)
            return parts
        a, (v, feasible, code, slack, H, norm, hit) = parts
        a0 = float(a[0])
        return Report({
            "action_in": a.copy(),
            "action_out": np.array([v]),
            "correction": np.array([v - a0]),  # (the same double subtraction as u - a)
            "correction_norm": norm,
            "intervened": hit,
            "active": True,
            "h": H[0],
            "feasible": feasible,
            "predicted_h": H[1],
            "slack": slack,
            "solver_status": FUSED_STATUS[code],
            "condition": self.condition_name,
        })  # fmt: skip

    def certify_batch(
        self, actions: npt.ArrayLike, x: npt.ArrayLike, t: npt.ArrayLike, brief: bool = False
    ) -> tuple[Array, dict[str, Any]]:
        """The certified actions of a batch of envs: actions (B, m), states (B, n), times (B,) in s.

        The rows, the check of the agent's action, the closed form and the next-sample
        prediction are vectorized (for a one-row, one-input shield with the explicit
        solution, all of them in one compiled loop: :mod:`shields.fused`); the QPs of
        the envs whose action breaks a row are solved by the solver's batch method,
        each as it would be alone, as are the sampling guard's second solves. The
        report holds arrays with a leading batch axis; ``brief``: only its
        :data:`BRIEF_KEYS` (the same values; for the fused loop, without building the rest).
        """
        x = state_rows(x, self.model.states, "model", self.model.name, batch=True)
        t = np.asarray(t, dtype=np.float64)
        t = t if t.shape == (x.shape[0],) else np.full(x.shape[0], t)
        a = check_actions(actions, x.shape[0], self.low.size)
        if brief and self.fused is not None and self._activity(t)[1]:
            return self._brief_fused(a, x)[:2]
        u, report = self._certify_checked(a, x, t)
        return u, (brief_report(report) if brief else report)

    @property
    def timeless(self) -> bool:
        """Whether the compiled loop certifies every env at every time (a fused loop, active from t = 0), so
        that :meth:`certify_brief` needs no times."""
        return self.fused is not None and self.active_after == 0.0

    def certify_brief(self, actions: npt.ArrayLike, x: npt.ArrayLike) -> tuple[Array, dict[str, Any], int, int]:
        """``certify_batch(actions, x, t, brief=True)`` of a :attr:`timeless` shield, without the times ``t``
        (the training loop's call at every plant step: the compiled loop and the checks of its input only),
        and the counts of its interventions and infeasible envs: ``(u, report, interventions, infeasible)``."""
        if not self.timeless:
            raise ParameterError("certify_brief needs a shield whose compiled loop applies at every time")
        x = state_rows(x, self.model.states, "model", self.model.name, batch=True)
        return self._brief_fused(check_actions(actions, x.shape[0], self.low.size), x)

    def certify_tally(self, x: npt.ArrayLike, rows: IntArray, tally: Any) -> tuple[int, int]:
        """:meth:`certify_brief` of the envs ``rows`` (indices into the N states ``x``) with the actions that
        ``tally`` holds (a :class:`shields.vector.ShieldTally` of N envs, its actions checked when it was
        made), the outcomes tallied env by env into it (the certified actions, the interventions, the
        correction norms, the counts) instead of a report: a training loop's plant step. Returns this
        call's counts ``(interventions, infeasible)``."""
        if not self.timeless:
            raise ParameterError("certify_tally needs a shield whose compiled loop applies at every time")
        assert self.fused is not None
        x = state_rows(x, self.model.states, "model", self.model.name, batch=True)
        if tally.actions.shape != (x.shape[0], self.low.size):
            raise ParameterError(f"a tally of actions {tally.actions.shape} cannot hold {x.shape[0]} envs' actions")
        if type(rows) is not np.ndarray or rows.dtype != np.int64 or rows.ndim != 1:
            raise ParameterError(f"rows must be a 1-D int64 array of env indices, got {rows!r}")
        hits, bad = self.fused.certify_tally(x, rows, tally)
        if hits < 0:
            raise ParameterError(f"rows must index the {x.shape[0]} envs, got {int(rows[bad])} at position {bad}")
        return hits, bad

    def _brief_fused(self, a: Array, x: Array) -> tuple[Array, dict[str, Any], int, int]:
        """The brief report (:data:`BRIEF_KEYS`) of the fused loop on checked actions (B, 1) and states, and
        its counts of interventions and infeasible envs."""
        assert self.fused is not None
        u, feasible, status, slack, norm, hit, hits, bad = self.fused.certify_brief(a, x)
        return u, brief_of(u, hit, feasible, norm, slack, status), hits, bad

    def _activity(self, t: Array) -> tuple[BoolArray, bool]:
        """Which envs the conditions apply to at times ``t`` (B,), and whether all of them."""
        return activity(t, len(t), self.active_after)

    def _certify_checked(self, a: Array, x: Array, t: Array) -> tuple[Array, dict[str, Any]]:
        """:meth:`certify_batch` on checked arrays: actions (B, m), states (B, n), times (B,)."""
        active, every = self._activity(t)
        if self.fused is not None and every:  # the decisions below, in the compiled loop
            u, feasible, status, slack, h, h_next, norm, hit = self.fused.certify(a, x)
            return u, self._report(a, u, active, h, feasible, h_next, slack, status, norm, hit)
        h = self.barrier_values(x)
        u, feasible, status, slack = self._project_active(a, x, t, active)
        finite = np.isfinite(u).all(axis=1)  # never NaN: fall back to the bounded agent action
        if not finite.all():
            bad = ~finite
            u[bad] = np.clip(np.nan_to_num(a[bad]), self.low, self.high)
            feasible[bad] = False
            status[bad] = status[bad] + "; non-finite"  # (object array: str + str)
        h_next = self.predict_barriers_batch(x, u)
        unsafe = active & feasible & (h_next < 0.0).any(axis=1)
        if self._guards and unsafe.any():
            i = np.flatnonzero(unsafe)
            u[i], feasible[i], status[i], slack[i], h_next[i] = self._guarded(a[i], x[i], t[i], status[i])
            unsafe = active & feasible & (h_next < 0.0).any(axis=1)
        if unsafe.any():
            feasible[unsafe] = False
            status[unsafe] = status[unsafe] + "; next sample predicted unsafe"  # (object array: str + str)
        return u, self._report(a, u, active, h, feasible, h_next, slack, status)

    def _report(
        self,
        a: Array,
        u: Array,
        active: BoolArray,
        h: Array,
        feasible: BoolArray,
        h_next: Array,
        slack: Array,
        status: AnyArray,
        norm: Array | None = None,
        hit: BoolArray | None = None,
    ) -> dict[str, Any]:
        """``info["shield"]`` of a batch (see the module docstring); ``norm`` and ``hit`` the corrections'
        norms and which are interventions when already computed (the fused loop)."""
        corr = u - a
        if norm is None:
            norm = correction_norms(corr)
        if hit is None:
            hit = intervened(corr, self.round_off)
        return {
            "action_in": a,
            "action_out": u,
            "correction": corr,
            "correction_norm": norm,
            "intervened": hit,
            "active": active,
            "h": h,
            "feasible": feasible,
            "predicted_h": h_next,
            "slack": slack,
            "solver_status": status,
            "condition": self.condition_name,
        }

    def _fused_certifier(self) -> FusedCertifier | None:
        """The compiled one-loop certification (:mod:`shields.fused`) of a shield with the explicit solution
        (one row, by construction), one input and a time-invariant row; None for any other shield."""
        if not (self.solver.fuses and self.model.m == 1 and sum(c.n_rows for c in self.conditions) == 1):
            return None
        if self.conditions[0].row_exprs() is None:
            return None
        h_step, steps = self._prediction_steps()
        return FusedCertifier(
            self.conditions[0],
            self.barriers,
            self.model,
            self.low[0],
            self.high[0],
            self.c_e,
            h_step,
            steps,
            self.round_off[0],
        )

    def _prediction_steps(self) -> tuple[float, int]:
        """The next-sample prediction's RK4 step (s) and number of steps (``(0.0, 0)``: no prediction)."""
        return (self.dt / self.substeps, self.substeps) if self.dt is not None else (0.0, 0)

    def _project_active(
        self, a: Array, x: Array, t: Array, active: BoolArray
    ) -> tuple[Array, BoolArray, AnyArray, Array]:
        """The solver's (u, feasible, status, slack) for the active envs; the inactive keep their action."""
        if active.all():
            A, b = self.rows(x, t)
            return self.solver.project_batch(a, A, b, self.low, self.high)
        u, feasible, slack = a.copy(), np.ones(len(a), dtype=bool), np.zeros(len(a))
        status = np.full(len(a), "inactive", dtype=object)
        on = np.flatnonzero(active)
        if on.size:
            A, b = self.rows(x[on], t[on])
            u[on], feasible[on], status[on], slack[on] = self.solver.project_batch(a[on], A, b, self.low, self.high)
        return u, feasible, status, slack

    def barrier_values(self, x: Array) -> Array:
        """Values of the certified barriers at a batch of states (B, n), shape (B, n_barriers)."""
        return barrier_values_batch(self.barriers)(x)

    def predict_barriers_batch(self, x: Array, u: Array) -> Array:
        """:meth:`predict_barriers` for a batch: states (B, n), actions (B, m) -> (B, n_barriers)."""
        if self.dt is None:
            return self.barrier_values(x)
        with np.errstate(all="ignore"):
            return self.barrier_values(self.model.rk4_batch(x, u, self.dt / self.substeps, self.substeps))

    def _guarded(
        self, a: Array, x: Array, t: Array, status: AnyArray
    ) -> tuple[Array, BoolArray, AnyArray, Array, Array]:
        """Solve again with the sampling guard rows h(x_{k+1}) >= 0 added, for a batch (B, ...) of envs:
        (u, feasible, status, slack, predicted barriers)."""
        A, b = self.rows(x, t)
        parts = self._guard_rows(x)
        A = np.concatenate([A, *(p[0] for p in parts)], axis=-2)
        b = np.concatenate([b, *(p[1] for p in parts)], axis=-1)
        u, feasible, st, slack = self.solver.project_batch(a, A, b, self.low, self.high)
        bad = ~np.isfinite(u).all(axis=1)
        u[bad] = np.clip(np.nan_to_num(a[bad]), self.low, self.high)
        guarded = status + "; sampling guard: " + st  # (object arrays: str + str)
        return u, feasible, guarded, slack, self.predict_barriers_batch(x, u)

    def _guard_rows(self, x: Array) -> list[tuple[Array, Array]]:
        """The sampling guard's rows of every barrier at states ``x`` (B, n): the guards share the model and
        ``dt``, so a non-affine model's next sample is predicted once for all of them."""
        first = self._guards[0]
        if first.affine:
            return [g.rows(x) for g in self._guards]
        prediction = first.predict(x)
        return [g.rows_from_prediction(x, *prediction) for g in self._guards]

    def predict_barriers(self, x: Array, u: Array) -> Array:
        """Barrier values at the next sample predicted with the nominal model (RK4, ``substeps`` over ``dt``)."""
        return self.predict_barriers_batch(
            np.asarray(x, dtype=np.float64)[None], np.asarray(u, dtype=np.float64)[None]
        )[0]


#: a shield acts from ``active_after`` on, to this many seconds (the round-off of a clock of k * dt)
START_TOL = 1e-12


def activity(t: npt.ArrayLike, n: int, active_after: float) -> tuple[BoolArray, bool]:
    """Which of ``n`` envs a shield acts on at times ``t`` (s; one for all, or (n,)): from ``active_after``
    on (to :data:`START_TOL`), and at a time that is not a number; and whether all of them. Times of another
    shape raise :class:`ParameterError`."""
    if type(t) is not float and np.ndim(t) != 0 and np.shape(t) != (n,):
        raise ParameterError(f"times t must be one number or shape ({n},) for {n} envs, got shape {np.shape(t)}")
    if active_after == 0.0:  # (t >= 0: every env is on)
        return all_on(n), True
    # (written as "not before": a time that is not a number keeps the shield on)
    active = ~(np.broadcast_to(np.asarray(t, dtype=np.float64), (n,)) < active_after - START_TOL)
    return active, bool(active.all())


def acts_at(t: float, active_after: float) -> bool:
    """:func:`activity` of one env at time ``t`` (s), without arrays (the scalar shield's step)."""
    return active_after == 0.0 or not t < active_after - START_TOL  # (a time that is not a number: on)


@functools.lru_cache(maxsize=16)
def all_on(n: int) -> npt.NDArray[np.bool_]:
    """``info["shield"]["active"]`` of n envs that are all on: one read-only array shared by every step."""
    on = np.ones(n, dtype=bool)
    on.flags.writeable = False
    return on


def round_off(low: npt.ArrayLike, high: npt.ArrayLike) -> Array:
    """The size (m,) below which a correction is round-off: :data:`ROUND_OFF` of each input's bounds' width
    (of 1 where a bound is infinite)."""
    width = np.asarray(high, dtype=np.float64).reshape(-1) - np.asarray(low, dtype=np.float64).reshape(-1)
    return ROUND_OFF * np.where(np.isfinite(width), width, 1.0)


def intervened(corr: Array, tol: Array) -> BoolArray:
    """Which rows of the corrections ``corr`` (B, m) are interventions: some entry larger than ``tol`` (m,)
    (:func:`round_off`). A law that acts on a row's boundary (the ACC's CLF-CBF upper level under its own
    CBF) is moved by about 1e-15 by the projection: that is applied but not counted."""
    if corr.shape[1] == 1:
        return np.greater(np.abs(corr[:, 0]), tol[0])
    return np.asarray(np.greater(np.abs(corr), tol).any(axis=1))


def correction_norms(corr: Array) -> Array:
    """The Euclidean norm of each row of ``corr`` (B, m), scaled so that it does not overflow (a correction
    of 1e300 has norm 1e300, not inf)."""
    if corr.shape[1] == 1:
        return np.abs(corr[:, 0])
    with np.errstate(over="ignore"):
        plain = np.sqrt((corr * corr).sum(axis=1))
    if np.isfinite(plain).all():  # (the usual case: no square overflowed)
        return plain
    big = np.max(np.abs(corr), axis=1)
    safe = np.where(big > 0.0, big, 1.0)
    return big * np.sqrt(((corr / safe[:, None]) ** 2).sum(axis=1))


def check_action(action: npt.ArrayLike, m: int) -> Array:
    """One agent action as a flat float array of m entries; another size, a non-number or a non-finite
    entry raises :class:`ActionError`."""
    a = action_array(action).reshape(-1)
    if a.size != m:
        raise ActionError(f"action must have {m} entries, got {a.size}: {a.tolist()}")
    if not (math.isfinite(a[0]) if m == 1 else np.isfinite(a).all()):
        raise ActionError(f"the agent's action must be finite, got {a.tolist()}")
    return a


def brief_report(report: dict[str, Any]) -> dict[str, Any]:
    """The :data:`BRIEF_KEYS` of a batch report."""
    return {key: report[key] for key in BRIEF_KEYS}


def brief_of(
    action_out: Array,
    intervened: BoolArray,
    feasible: BoolArray,
    correction_norm: Array,
    slack: Array,
    status: AnyArray,
) -> dict[str, Any]:
    """A brief report (:data:`BRIEF_KEYS`, in their order) built from its values, for a shield that computes
    them without the full report."""
    return {
        "action_out": action_out,
        "intervened": intervened,
        "feasible": feasible,
        "correction_norm": correction_norm,
        "slack": slack,
        "solver_status": status,
    }


def env_report(report: dict[str, Any], i: int) -> dict[str, Any]:
    """The report of env ``i`` of a batch report, with Python scalars where the scalar shield has them."""
    out = Report()
    for key, v in report.items():
        if not isinstance(v, np.ndarray):
            out[key] = v
        elif v.ndim > 1:
            out[key] = v[i].copy()
        else:
            out[key] = v[i].item() if v.dtype != object else v[i]
    return out
