"""The certifier under every shield: a nominal model, its conditions, the action bounds and a solver turn an
agent's action into the certified action and its report, for one state or a batch of states. It knows no
env: :class:`shields.Shield` and :class:`shields.VectorShield` read the state and the time from theirs and
hand them over; any controller can call it directly.

At each state the conditions give rows ``A u >= b`` (:mod:`shields.conditions`) and the solver projects
the agent's action onto them and the bounds (:mod:`shields.solvers`). The next sample is then predicted
with the nominal model (RK4 over ``dt``): a certified action whose prediction leaves the safe set gets the
sampling guard's discrete-time rows and a second solve, and is reported ``feasible=False`` when that fails
too. One env is a batch of one: both run the compiled stages of :mod:`shields.certify`. The report is the
``info["shield"]`` of the shields (see :mod:`shields.wrapper`).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.barrier import Barrier
from safe_envs.errors import ActionError, ParameterError, action_array, is_real
from safe_envs.kernels import batch_function
from safe_envs.model import ControlAffineModel, state_rows
from safe_envs.types import AnyArray, Array, BoolArray, IntArray
from safe_envs.vector import barrier_values_batch, check_actions
from shields.certify import NON_FINITE, STATUS, SUFFIX, UNSAFE, Certified, CertifyKernels, certify_kernels, no_rows
from shields.conditions import Condition, DCBFCondition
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
        #: the guard adds a row per barrier; the problem is the shield's, whatever solver solves it
        self.sample_guard = bool(sample_guard) and self.dt is not None
        if self.sample_guard and solver.max_rows is not None and not (solver.closed_form and model.m == 1):
            raise ParameterError(
                f"sample_guard adds a row per barrier, which the {solver.name} solution takes only for a scalar "
                f"input ({model.name!r} has {model.m}): pass sample_guard=False, or solver='active_set'"
            )
        self._guards: tuple[DCBFCondition, ...] = (
            tuple(DCBFCondition(b, model, 1.0, self.dt) for b in self.barriers)  # type: ignore[arg-type]
            if self.sample_guard
            else ()
        )
        self._stages: Any = None  # (the compiled stages and their constants, made on first use)
        self._one: Certified | None = None  # (one env's outputs, written by each scalar step)
        self._serial = 0  # (the scalar steps made)

    def __getstate__(self) -> dict[str, Any]:
        """For copies and pickles: without the compiled stages and one env's outputs (made again on first use,
        from caches)."""
        return {**self.__dict__, "_stages": None, "_one": None}

    def reset(self) -> None:
        """Forget the conditions' memory (a new episode)."""
        for c in self.conditions:
            c.reset()

    def rows(self, x: npt.ArrayLike, t: float | Array) -> tuple[Array, Array]:
        """Stacked rows ``A u >= b`` of every condition at state ``x`` and time ``t`` (with C_e)."""
        A, b = self._condition_rows(x, t)
        return A, (b + self.c_e if self.c_e else b)

    def certify(self, action: npt.ArrayLike, x: npt.ArrayLike, t: float) -> tuple[Array, dict[str, Any]]:
        """The certified action for ``action`` at state ``x`` and time ``t`` (s), and its report:
        :meth:`certify_batch` of a batch of one."""
        u, _, _, step = self.certify_parts(check_action(action, self.low.size), x, t)
        return u, self.report_of(step)

    def certify_parts(self, a: Array, x: npt.ArrayLike, t: float) -> tuple[Array, bool, bool, OneStep]:
        """:meth:`certify` of an action already checked (:func:`check_action`), its report not yet built:
        ``(u, intervened, feasible, step)``, and :meth:`report_of` builds the report from ``step`` when it is
        wanted, before the next certification. A step whose report nobody reads (an action repeat's steps
        before its last) skips it."""
        x1 = state_rows(x, self.model.states, "model", self.model.name, batch=False)
        out = self._one
        if out is None:
            out = self._one = self._outputs(1)
        on = _ON if self.active_after == 0.0 or acts_at(t, self.active_after) else _OFF
        hits, bad, status = self._run(a[None], x1, t, on, out)
        self._serial += 1
        u = out.u[0].copy()
        return u, hits == 1, bad == 0, OneStep(a, u, on is _ON, status, self._serial)

    def report_of(self, step: OneStep) -> dict[str, Any]:
        """The report of a step from the :class:`OneStep` that :meth:`certify_parts` returned (its values are
        read from one env's outputs, which the next certification overwrites)."""
        out = self._one
        if step.serial != self._serial or out is None:
            raise ParameterError("a step's report must be built before the certifier's next step")
        a, u = step.a, step.u
        return Report({
            "action_in": a.copy(),
            "action_out": u.copy(),
            "correction": u - a,
            "correction_norm": out.norm.item(),
            "intervened": out.hit.item(),
            "active": step.active,
            "h": out.h[0].copy(),
            "feasible": out.feasible.item(),
            "predicted_h": out.h_next[0].copy(),
            "slack": out.slack.item(),
            "solver_status": STATUS[out.code[0]] if step.status is None else step.status[0],
            "condition": self.condition_name,
        })  # fmt: skip

    def certify_batch(
        self, actions: npt.ArrayLike, x: npt.ArrayLike, t: npt.ArrayLike, brief: bool = False
    ) -> tuple[Array, dict[str, Any]]:
        """The certified actions of a batch of envs: actions (B, m), states (B, n), times (B,) in s.

        The compiled stages of :mod:`shields.certify` run over the batch; the QPs of the envs whose action
        breaks a row are solved by the solver's batch method (the closed form of a scalar input inside the
        compiled loop), each as it would be alone, as are the sampling guard's second solves. The report holds
        arrays with a leading batch axis; ``brief``: only its :data:`BRIEF_KEYS`.
        """
        x = state_rows(x, self.model.states, "model", self.model.name, batch=True)
        a = check_actions(actions, x.shape[0], self.low.size)
        active, _ = activity(t, x.shape[0], self.active_after)
        times = np.broadcast_to(np.asarray(t, dtype=np.float64), (x.shape[0],))
        out = self._outputs(x.shape[0])
        status = self._run(a, x, times, active, out)[2]
        status = STATUS.take(out.code) if status is None else status
        if brief:
            return out.u, brief_of(out.u, out.hit, out.feasible, out.norm, out.slack, status)
        return out.u, self._report(a, active, status, out)

    @property
    def timeless(self) -> bool:
        """Whether every env is certified the same way at every time (active from t = 0, rows that do not
        depend on time), so that :meth:`certify_brief` needs no times."""
        return self.active_after == 0.0 and self._stage().timeless

    def certify_brief(self, actions: npt.ArrayLike, x: npt.ArrayLike) -> tuple[Array, dict[str, Any], int, int]:
        """``certify_batch(actions, x, t, brief=True)`` of a :attr:`timeless` shield, without the times ``t``,
        and the counts of its interventions and infeasible envs: ``(u, report, interventions, infeasible)``."""
        if not self.timeless:
            raise ParameterError("certify_brief needs a shield that certifies the same way at every time")
        x = state_rows(x, self.model.states, "model", self.model.name, batch=True)
        a = check_actions(actions, x.shape[0], self.low.size)
        out = self._outputs(x.shape[0])
        hits, bad, status = self._run(a, x, 0.0, all_on(x.shape[0]), out)
        status = STATUS.take(out.code) if status is None else status
        return out.u, brief_of(out.u, out.hit, out.feasible, out.norm, out.slack, status), hits, bad

    def certify_tally(
        self, x: npt.ArrayLike, rows: IntArray, tally: Any
    ) -> tuple[int, int, tuple[int, str, float] | None]:
        """:meth:`certify_brief` of the envs ``rows`` (indices into the N states ``x``) with the actions that
        ``tally`` holds (a :class:`shields.vector.ShieldTally` of N envs, its actions checked when it was
        made), the outcomes tallied env by env into it (the certified actions, the interventions, the
        correction norms, the counts) instead of a report: a training loop's plant step. Returns this
        call's counts ``(interventions, infeasible, first)``, ``first`` the first infeasible env's position in
        ``rows``, solver status and largest row violation (None when every env is feasible): what a warning
        says, with no second certification."""
        if not self.timeless:
            raise ParameterError("certify_tally needs a shield that certifies the same way at every time")
        x = state_rows(x, self.model.states, "model", self.model.name, batch=True)
        if tally.actions.shape != (x.shape[0], self.low.size):
            raise ParameterError(f"a tally of actions {tally.actions.shape} cannot hold {x.shape[0]} envs' actions")
        if type(rows) is not np.ndarray or rows.dtype != np.int64 or rows.ndim != 1:
            raise ParameterError(f"rows must be a 1-D int64 array of env indices, got {rows!r}")
        bad_rows = (rows < 0) | (rows >= x.shape[0])
        if bad_rows.any():
            j = int(np.flatnonzero(bad_rows)[0])
            raise ParameterError(f"rows must index the {x.shape[0]} envs, got {int(rows[j])} at position {j}")
        out = self._outputs(rows.size)
        hits, bad, status = self._run(tally.actions[rows], x[rows], 0.0, all_on(rows.size), out)
        tally.add(rows, out.hit, out.feasible, out.norm, out.u)
        if not bad:
            return hits, bad, None
        j = int(np.flatnonzero(~out.feasible)[0])
        return hits, bad, (j, STATUS[out.code[j]] if status is None else status[j], float(out.slack[j]))

    def _outputs(self, B: int) -> Certified:
        """Empty outputs of a batch of B envs."""
        return Certified.empty(B, self.model.n, self.model.m, self._stage().k, len(self.barriers))

    def _run(
        self, a: Array, x: Array, t: float | Array, on: BoolArray, out: Certified
    ) -> tuple[int, int, AnyArray | None]:
        """The certification of checked actions ``a`` (B, m) at states ``x`` (B, n) and times ``t`` (s) of the
        envs ``on`` into ``out``; returns the counts of interventions and of infeasible envs, and the statuses
        (B,) of a solver that words them (None: by ``out.code``, :data:`shields.certify.STATUS`)."""
        st = self._stage()
        Q = st.params(t, x.shape[0]) if st.timed else _NO_PARAMS
        if st.python_rows:  # (rows only Python knows: written before the compiled stages, without C_e)
            A, b = self._condition_rows(x, np.broadcast_to(np.asarray(t, dtype=np.float64), (x.shape[0],)))
            k, m = A.shape[1:]
            out.rows[:, : k * m], out.rows[:, k * m :] = A.reshape(-1, k * m), b
        if st.kernels.certify is not None:  # (the closed form inside the compiled call)
            hits, bad = st.kernels.certify(x, a, Q, on, *st.constants, *out)
            flags = out.code & 3
            if not (self._guards and (flags & UNSAFE).any()):
                return hits, bad, None
            return self._guard(a, x, t, on, out, STATUS.take(out.code - flags), flags)
        st.kernels.now(x, Q, self.c_e, out.h, out.rows, self.model.m)
        k, m = st.k, self.model.m
        A, b = out.rows[:, : k * m].reshape(-1, k, m), out.rows[:, k * m :]
        status = self._project(a, A, b, on, out)
        out.code[:] = 0
        hits, bad = st.kernels.decide(x, a, on, *st.constants, *out)
        flags = out.code & 3
        if not flags.any():
            return hits, bad, status
        if self._guards and (flags & UNSAFE).any():
            return self._guard(a, x, t, on, out, status, flags)
        return hits, bad, status + SUFFIX.take(flags)

    def _project(self, a: Array, A: Array, b: Array, on: BoolArray, out: Certified) -> AnyArray:
        """The solver's projection of the actions of the envs ``on`` into ``out`` (the others keep theirs);
        returns the statuses."""
        if a.shape[0] == 1:
            if on[0]:
                u, out.feasible[0], text, out.slack[0] = self.solver.project_one(a[0], A[0], b[0], self.low, self.high)
                out.u[0] = u
                return np.array([text], dtype=object)
            out.u[0], out.feasible[0], out.slack[0] = a[0], True, 0.0
            return np.array(["inactive"], dtype=object)
        if on.all():
            out.u[:], out.feasible[:], status, out.slack[:] = self.solver.project_batch(a, A, b, self.low, self.high)
            return status
        out.u[:], out.feasible[:], out.slack[:] = a, True, 0.0
        status = np.full(len(a), "inactive", dtype=object)
        i = np.flatnonzero(on)
        if i.size:
            out.u[i], out.feasible[i], status[i], out.slack[i] = self.solver.project_batch(
                a[i], A[i], b[i], self.low, self.high
            )
        return status

    def _guard(self, a: Array, x: Array, t: float | Array, on: BoolArray, out: Certified, status: AnyArray,
               flags: IntArray) -> tuple[int, int, AnyArray]:  # fmt: skip
        """The sampling guard: the envs whose certified action is predicted unsafe solved again with the
        discrete-time rows of every barrier added (:meth:`_guarded`), in place of ``out``; returns the counts
        of interventions and of infeasible envs, and the statuses (``status`` and the ``flags`` worded)."""
        i = np.flatnonzero(flags & UNSAFE)
        times = np.broadcast_to(np.asarray(t, dtype=np.float64), (x.shape[0],))[i]
        base = status[i] + SUFFIX.take(flags[i] & NON_FINITE)
        u, feasible, guarded, slack, h_next = self._guarded(a[i], x[i], times, base)
        unsafe = feasible & (h_next < 0.0).any(axis=1)
        feasible[unsafe] = False
        guarded[unsafe] = guarded[unsafe] + SUFFIX[UNSAFE]
        out.u[i], out.feasible[i], out.slack[i], out.h_next[i] = u, feasible, slack, h_next
        corr = u - a[i]
        out.norm[i], out.hit[i] = correction_norms(corr), intervened(corr, self.round_off)
        status[i], flags[i] = guarded, 0
        hits, bad = int(np.count_nonzero(out.hit)), x.shape[0] - int(np.count_nonzero(out.feasible))
        return hits, bad, status + SUFFIX.take(flags)

    def _report(self, a: Array, active: BoolArray, status: AnyArray, out: Certified) -> dict[str, Any]:
        """``info["shield"]`` of a batch (see the module docstring)."""
        return {
            "action_in": a,
            "action_out": out.u,
            "correction": out.u - a,
            "correction_norm": out.norm,
            "intervened": out.hit,
            "active": active,
            "h": out.h,
            "feasible": out.feasible,
            "predicted_h": out.h_next,
            "slack": out.slack,
            "solver_status": status,
            "condition": self.condition_name,
        }

    def _stage(self) -> _Stage:
        """The compiled stages and their constants (made on first use)."""
        if self._stages is None:
            self._stages = _Stage.of(self)
        return self._stages

    def _condition_rows(self, x: npt.ArrayLike, t: float | Array) -> tuple[Array, Array]:
        """The conditions' stacked rows at state(s) ``x`` and time(s) ``t`` (s), without C_e."""
        parts = [c.rows(x, t) for c in self.conditions]
        if len(parts) == 1:
            return parts[0]
        return np.concatenate([p[0] for p in parts], axis=-2), np.concatenate([p[1] for p in parts], axis=-1)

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


class OneStep(NamedTuple):
    """One env's certification (:meth:`Certifier.certify_parts`), from which its report is built."""

    #: the agent's action and the certified one
    a: Array
    u: Array
    #: whether the shield acted
    active: bool
    #: the solver's statuses (None: by the outputs' codes)
    status: AnyArray | None
    #: the certifier's count of steps when it was made (its outputs are those of this step only)
    serial: int


#: one env on, or off (``active_after`` not reached), for the compiled stages
_ON, _OFF = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
#: the rows' parameters of time-invariant conditions: none
_NO_PARAMS = np.empty((1, 0))


@dataclass(frozen=True)
class _Stage:
    """The compiled stages of a certifier (:func:`shields.certify.certify_kernels`) and their constants."""

    kernels: CertifyKernels
    #: the number of stacked rows
    k: int
    #: the stages' ``LIM``, ``P`` and ``M``: the bounds and the round-off of a correction (3, m); C_e, the
    #: prediction's RK4 step (s) and its number of steps (0: none); an affine model's map ``[Phi, Gamma, c]``
    constants: tuple[Array, Array, Array]
    #: whether the rows are evaluated in Python (some condition gives no expressions)
    python_rows: bool
    #: the conditions whose rows take parameters at each time
    timed: tuple[Condition, ...]

    @property
    def timeless(self) -> bool:
        return not self.python_rows and not self.timed

    def params(self, t: float | Array, B: int) -> Array:
        """The rows' parameters (B, p) at times ``t`` (s; one for all, or (B,))."""
        if not self.timed:
            return _NO_PARAMS
        if np.ndim(t) == 0:
            q = np.concatenate([c.row_params(float(t)) for c in self.timed])
            return np.ascontiguousarray(np.broadcast_to(q, (B, q.size)))
        return np.stack([np.concatenate([c.row_params(float(v)) for c in self.timed]) for v in np.asarray(t)])

    @classmethod
    def of(cls, c: Certifier) -> _Stage:
        model = c.model
        k = sum(cond.n_rows for cond in c.conditions)
        leaf, timed = _rows_leaf(model, c.conditions)
        h, steps = (c.dt / c.substeps, c.substeps) if c.dt is not None else (0.0, 0)
        affine = steps > 0 and model.is_affine()
        M = affine_prediction(model, h, steps) if affine else np.empty((0, 0))
        rk4 = None if affine or steps == 0 else model.rk4_function.kernel
        closed_form = c.solver.closed_form and model.m == 1
        bar = barrier_values_batch(c.barriers).kernel
        kernels = certify_kernels(bar, no_rows if leaf is None else leaf, rk4, closed_form)
        LIM = np.ascontiguousarray(np.vstack([c.low, c.high, c.round_off]))
        return cls(kernels, k, (LIM, np.array([c.c_e, h, steps], dtype=np.float64), M), leaf is None, timed)


def _rows_leaf(model: ControlAffineModel, conditions: Sequence[Condition]) -> tuple[Any, tuple[Condition, ...]]:
    """The compiled rows of every condition stacked, ``kernel(X, Q, R)`` (:func:`safe_envs.kernels.batch_function`
    of their expressions in the states and the parameters Q), and the conditions with parameters; None when
    a condition gives no expressions."""
    A: list[sp.Expr] = []
    b: list[sp.Expr] = []
    params: list[sp.Symbol] = []
    timed = []
    for cond in conditions:
        exprs = cond.row_exprs()
        if exprs is None:
            return None, ()
        names = {p: sp.Symbol(f"q{len(params) + i}", real=True) for i, p in enumerate(cond.params)}
        if names:
            timed.append(cond)
            params += names.values()
        A += [sp.sympify(e).xreplace(names) for row in exprs[0] for e in row]
        b += [sp.sympify(e).xreplace(names) for e in exprs[1]]
    return batch_function(A + b, model.states, params).kernel, tuple(timed)


def affine_prediction(model: ControlAffineModel, h: float, steps: int) -> Array:
    """For an affine model, the map ``y = Phi x + Gamma u + c`` of ``steps`` RK4 steps of ``h`` s with the
    input held, as ``[Phi, Gamma, c]`` (n, n + m + 1): RK4 of an affine field is affine, so it is read off the
    RK4 step itself at the origin and the unit vectors."""
    n, m = model.n, model.m
    X = np.vstack([np.zeros(n), np.eye(n), np.zeros((m, n))])
    U = np.vstack([np.zeros((n + 1, m)), np.eye(m)])
    y = model.rk4_batch(X, U, h, steps)
    c = y[0]
    return np.ascontiguousarray(np.hstack([(y[1:] - c).T, c[:, None]]))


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
