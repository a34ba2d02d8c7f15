"""Shields: Gymnasium wrappers that certify any agent's action with the nominal model.

Vocabulary: the agent's (uncertified) action comes in, the certified action
goes out to the plant. At each step the shield reads the measured state,
turns its condition into rows ``A u >= b`` (:mod:`shields.conditions`) and
solves

    min ||u - u_agent||^2  s.t.  A u >= b,  low <= u <= high

(:mod:`shields.solvers`). The action bounds are part of the problem, not a
clip afterwards.

A continuous-time condition applied once per control period (sample and hold)
guarantees ``h >= 0`` only up to the sampling error, and an ECBF only from
states inside the intersection of its sets (appendix D). So the shield also
predicts the next sample with the nominal model (RK4 over ``dt``) and reports
``feasible=False`` when the prediction leaves the safe set: under nominal
dynamics no violation then comes without a preceding ``feasible=False``.

When rows and bounds cannot all hold, the shield returns the bounded action that minimizes the rows' violation, reports
``feasible=False``, counts it and warns once per episode
(:class:`ShieldInfeasibleWarning`); with ``on_infeasible="raise"`` it raises
:class:`ShieldInfeasibleError` instead. It never returns NaN.

Each step adds ``info["shield"]``, a :class:`shields.certifier.Report` (a dict whose deep copy, which
Stable-Baselines3's ``DummyVecEnv`` makes of every info, is cheap):

=================  ==========================================================
``action_in``      the action received (agent's units)
``action_out``     the certified action sent to the plant
``correction``     ``action_out - action_in``
``correction_norm`` its Euclidean norm
``intervened``     whether the action was changed
``active``         whether the shield was on (``t >= active_after``)
``h``              the shield's barrier values at the measured state
``feasible``       whether the shield could certify the action: every row and bound
                   holds, and the nominal model's next sample stays in the safe set
``predicted_h``    the barrier values at that predicted next sample
``slack``          the largest row violation of the certified action (units of u)
``solver_status``  the solver's status text
``condition``      "CBF", "ECBF", "RECBF", "SMCBF" or "DCBF"
=================  ==========================================================
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from safe_envs.barrier import Barrier
from safe_envs.errors import ParameterError, is_real, unknown_names
from safe_envs.model import ControlAffineModel
from safe_envs.types import Array
from shields.certifier import Certifier, check_action, check_period, check_start
from shields.conditions import (
    CBFCondition,
    Condition,
    DCBFCondition,
    ECBFCondition,
    HdSpec,
    RECBFCondition,
    SMCBFCondition,
)
from shields.errors import ON_INFEASIBLE, act_on_infeasible, checked_on_infeasible
from shields.solvers import Solver, make_solver

__all__ = [
    "Shield",
    "CBFShield",
    "ECBFShield",
    "RECBFShield",
    "SMCBFShield",
    "DCBFShield",
    "SHIELD_INFO_KEYS",
    "ON_INFEASIBLE",
    "ShieldSteps",
    "measured_state",
    "resolve_model",
]

logger = logging.getLogger("shields")
BarrierSpec = None | str | Barrier | Sequence[str | Barrier]
StateFn = Callable[[gym.Env], npt.ArrayLike]

SHIELD_INFO_KEYS = (
    "action_in",
    "action_out",
    "correction",
    "correction_norm",
    "intervened",
    "active",
    "h",
    "feasible",
    "predicted_h",
    "slack",
    "solver_status",
    "condition",
)


def resolve_barriers(spec: BarrierSpec, env: gym.Env) -> tuple[Barrier, ...]:
    """Barriers from ``None`` (the env's safety barriers), a name of ``candidate_barriers``, a Barrier, or a list."""
    if spec is None:
        bs = getattr(env, "barriers", None)
        if not bs:
            raise ParameterError(f"{type(env).__name__} has no `barriers`: pass barriers= (safe_envs.Barrier objects)")
        return tuple(bs)
    if isinstance(spec, (str, Barrier)):
        spec = [spec]
    if not isinstance(spec, (list, tuple)):
        raise ParameterError(f"barriers must be a name, a safe_envs.Barrier or a list of them, got {spec!r}")
    out: list[Barrier] = []
    cands = getattr(env, "candidate_barriers", {}) or {}
    for item in spec:
        if isinstance(item, Barrier):
            out.append(item)
        elif isinstance(item, str):
            if item not in cands:
                raise ParameterError(f"unknown barrier name {item!r}; the env's candidate_barriers are {sorted(cands)}")
            out.extend(cands[item])
        else:
            raise ParameterError(f"barriers must be names or safe_envs.Barrier objects, got {item!r}")
    if not out:
        raise ParameterError("barriers is empty: give at least one barrier")
    return tuple(out)


class ShieldSteps:
    """What a shield wrapper does at each step, whatever its condition: certify the agent's action
    (:meth:`certify_now`), count interventions and infeasible steps, warn once per episode or raise
    (``on_infeasible``), step the env with the certified action and report in ``info["shield"]``."""

    env: gym.Env
    action_space: gym.spaces.Space[Any]
    on_infeasible: str
    _steps: int
    _warned: bool
    episode_interventions: int
    episode_infeasible: int

    dt: float | None
    total_interventions: int
    total_infeasible: int

    def _init_steps(self) -> None:
        """The counters and what every step reads of the env (its plant, the action's shape), set once."""
        self._plant: Any = self.env.unwrapped
        self._action_shape = self.env.action_space.shape
        self._steps = 0
        self.episode_interventions = self.episode_infeasible = 0
        self.total_interventions = self.total_infeasible = 0
        self._warned = False

    @property
    def time(self) -> float:
        """Seconds since reset: the env's ``t`` when it has one, else steps times ``dt``."""
        t = getattr(self._plant, "t", None)
        if type(t) is float:  # (a safe_envs plant)
            return t
        return float(t) if is_real(t) else self._steps * (self.dt or 0.0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the episode's counters (and what :meth:`on_reset` clears), then the env."""
        self._steps = 0
        self.episode_interventions = self.episode_infeasible = 0
        self._warned = False
        self.on_reset()
        return self.env.reset(seed=seed, options=options)

    def on_reset(self) -> None:
        """What a shield clears at each reset besides the counters (a memory of the last step): nothing here."""

    def certify_now(self, action: npt.ArrayLike) -> tuple[Array, dict[str, Any]]:
        raise NotImplementedError

    def infeasible_message(self, report: dict[str, Any]) -> str:
        raise NotImplementedError

    def hold(self, action: npt.ArrayLike) -> Any:
        """The agent's action made ready for the steps that repeat it (:meth:`step_held`). Here the action
        itself: it is checked at each step."""
        return action

    def certify_held(self, held: Any) -> tuple[Array, bool, bool, Any]:
        """``(u, intervened, feasible, parts)`` of the held action at the env's current state:
        :meth:`held_report` makes ``parts`` the step's report. Here the report itself (:meth:`certify_now`)."""
        u, report = self.certify_now(held)
        return u, report["intervened"], report["feasible"], report

    def held_report(self, parts: Any) -> dict[str, Any]:
        """The step's report from the ``parts`` of :meth:`certify_held`."""
        return parts

    def step(self, action: npt.ArrayLike) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info, _, _ = self.step_held(self.hold(action), True)
        return obs, reward, terminated, truncated, info

    def step_held(self, held: Any, report: bool) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any], bool, bool]:
        """:meth:`step` with an action from :meth:`hold`, and whether the shield intervened and whether it
        certified. ``info["shield"]`` holds the report when ``report`` or when the episode ends; otherwise
        ``info`` is the env's own and no report is built (:class:`shields.ActionRepeat` reports its last
        step's). An infeasible step builds its report for its warning either way."""
        u, hit, ok, parts = self.certify_held(held)
        if not ok:
            self._infeasible(lambda: self.infeasible_message(self.held_report(parts)))
        if hit:
            self.episode_interventions += 1
            self.total_interventions += 1
        shape = self._action_shape
        obs, reward, terminated, truncated, info = self.env.step(u if u.shape == shape else u.reshape(shape))
        self._steps += 1
        if report or terminated or truncated:
            info = dict(info)
            info["shield"] = self.held_report(parts)
        return obs, reward, terminated, truncated, info, hit, ok

    def _infeasible(self, message: Callable[[], str]) -> None:
        """Count an infeasible step and act on it (``on_infeasible``); ``message`` is called only when it is
        used (the warning's frame: the caller of :meth:`step` or of :class:`shields.ActionRepeat`'s)."""
        self.episode_infeasible += 1
        self.total_infeasible += 1
        self._warned = act_on_infeasible(self.on_infeasible, self._warned, message, stacklevel=5)


class Shield(ShieldSteps, gym.Wrapper[Any, Array, Any, Array], gym.utils.RecordConstructorArgs):
    """Base of the shields; subclasses build one :class:`Condition` per barrier.

    A shield records its arguments (Gymnasium's ``RecordConstructorArgs``), so
    that ``env.spec`` names it with them and ``gym.make(env.spec)`` builds the
    same shielded env; each subclass records its own first.

    Parameters
    ----------
    env : gymnasium.Env with a Box action space
    barriers : None, str, Barrier or list
        ``None``: the env's safety barriers; a name of ``env.unwrapped.candidate_barriers``;
        any :class:`safe_envs.Barrier` (several give several rows).
    solver : ``"auto"`` (default: the closed form for a scalar input, the exact QP otherwise; both the
        exact projection), ``"active_set"``, ``"osqp"``, ``"hildreth"``, ``"explicit"`` or a
        :class:`Solver` (:mod:`shields.solvers`). The problem is the shield's whatever the solver: the
        sampling guard's rows included.
    solver_options : dict, optional
        Keyword arguments of the solver class.
    active_after : float
        Seconds after reset before the shield acts (the thesis switches its CBFs
        on after the initial transient). Before, the agent's action passes.
    model : ControlAffineModel, optional
        The nominal model; default ``env.unwrapped.model``.
    state_fn : callable, optional
        ``state_fn(env) -> state`` of the model; default ``env.unwrapped.measured_state``.
    dt : float, optional
        Control period (s) when the env has no ``dt``; used for time when it has no ``t``.
    c_e : float
        Design offset C_e of the explicit solution (2.20), (3.11), (4.22), added to
        the right-hand side of every row (all solvers, so that they agree).
    margin : float
        Certify ``h(x) - margin >= 0`` instead of ``h(x) >= 0`` for every barrier
        (units of h, default 0): a robustness margin against the mismatch between
        the nominal model and the plant. ``info["shield"]["h"]`` reports the
        tightened values.
    on_infeasible : ``"warn"`` (default), ``"raise"`` or ``"ignore"``.
    sample_guard : bool
        When the certified action's predicted next sample leaves the safe set,
        add the discrete-time rows ``h(x_{k+1}) >= 0`` (the DCBF (5.7) with
        gamma_d = 1, linearized) and solve again (default on; the thesis
        reproductions turn it off to run the thesis's conditions alone).
    """

    condition_name: ClassVar[str] = "condition"

    def __init__(
        self,
        env: gym.Env,
        *,
        barriers: BarrierSpec = None,
        solver: str | Solver = "auto",
        solver_options: dict[str, Any] | None = None,
        active_after: float = 0.0,
        model: ControlAffineModel | None = None,
        state_fn: StateFn | None = None,
        dt: float | None = None,
        c_e: float = 0.0,
        margin: float = 0.0,
        on_infeasible: str = "warn",
        sample_guard: bool = True,
        **unknown: Any,
    ) -> None:
        if unknown:
            raise unknown_names(f"{type(self).__name__} argument(s)", unknown, _arguments(type(self)))
        gym.utils.RecordConstructorArgs.__init__(  # (a subclass that recorded its own arguments keeps them)
            self, barriers=barriers, solver=solver, solver_options=solver_options, active_after=active_after,
            model=model, state_fn=state_fn, dt=dt, c_e=c_e, margin=margin, on_infeasible=on_infeasible,
            sample_guard=sample_guard,
        )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        space = box_action_space(env)
        self.model: ControlAffineModel = resolve_model(model, base)
        if state_fn is None:
            if not hasattr(base, "measured_state"):
                raise ParameterError(
                    f"{type(base).__name__} has no `measured_state`: pass state_fn=lambda env: <state of the model>"
                )
            state_fn = measured_state
        self.state_fn: StateFn = state_fn
        self.dt = check_period(dt if dt is not None else getattr(base, "dt", None))
        self.active_after = check_start(active_after)
        if self.active_after > 0 and not hasattr(base, "t") and self.dt is None:
            raise ParameterError("active_after needs the time: the env has neither `t` nor `dt`; pass dt=")
        self.on_infeasible = checked_on_infeasible(on_infeasible)
        self.barriers: tuple[Barrier, ...] = tuple(b.tightened(margin) for b in resolve_barriers(barriers, base))
        self.margin = float(margin)
        self.conditions: tuple[Condition, ...] = tuple(self._make_condition(k, b) for k, b in enumerate(self.barriers))
        #: the env-free computation: conditions, bounds and solver -> certified actions and their report
        self.certifier = Certifier(
            self.model, self.barriers, self.conditions, space.low, space.high,
            make_solver(solver, solver_options, self.model.m), dt=self.dt,
            substeps=int(getattr(base, "substeps", 1) or 1), c_e=c_e, active_after=self.active_after,
            sample_guard=sample_guard, condition_name=self.condition_name,
        )  # fmt: skip
        c = self.certifier
        self.solver, self.low, self.high, self.c_e, self.substeps = c.solver, c.low, c.high, c.c_e, c.substeps
        self._init_steps()
        cls = type(self)
        self._overridden = cls.certify is not Shield.certify or cls.certify_now is not Shield.certify_now

    # --------------------------------------------------------------- hooks
    def _make_condition(self, k: int, barrier: Barrier) -> Condition:
        """The condition of barrier number ``k``."""
        raise NotImplementedError

    # ----------------------------------------------------------- numerics
    def rows(self, x: npt.ArrayLike, t: float | Array) -> tuple[Array, Array]:
        """Stacked rows ``A u >= b`` of every condition at state ``x`` and time ``t`` (with C_e)."""
        return self.certifier.rows(x, t)

    def certify(self, action: npt.ArrayLike, x: npt.ArrayLike, t: float) -> tuple[Array, dict[str, Any]]:
        """The certified action for ``action`` at state ``x`` and time ``t`` (s), and its report
        (:meth:`Certifier.certify`)."""
        return self.certifier.certify(action, x, t)

    def certify_batch(
        self, actions: npt.ArrayLike, x: npt.ArrayLike, t: npt.ArrayLike, brief: bool = False
    ) -> tuple[Array, dict[str, Any]]:
        """The certified actions of a batch of envs: actions (B, m), states (B, n), times (B,) in s; ``brief``:
        the report's :data:`shields.certifier.BRIEF_KEYS` only (:meth:`Certifier.certify_batch`)."""
        return self.certifier.certify_batch(actions, x, t, brief)

    def barrier_values(self, x: Array) -> Array:
        """Values of the certified barriers at a batch of states (B, n), shape (B, n_barriers)."""
        return self.certifier.barrier_values(x)

    def predict_barriers(self, x: Array, u: Array) -> Array:
        """Barrier values at the next sample predicted with the nominal model (RK4, ``substeps`` over ``dt``)."""
        return self.certifier.predict_barriers(x, u)

    # ---------------------------------------------------------------- API
    def on_reset(self) -> None:
        self.certifier.reset()

    def certify_now(self, action: npt.ArrayLike) -> tuple[Array, dict[str, Any]]:
        """The certified action for ``action`` at the env's current state and time."""
        return self.certify(action, self._state_now(), self.time)

    def _state_now(self) -> Any:
        """The state the shield reads now (``state_fn``; the plant's measured state without the wrappers
        between by default)."""
        return self._plant.measured_state if self.state_fn is measured_state else self.state_fn(self.env)

    def hold(self, action: npt.ArrayLike) -> Array:
        """The agent's action checked once (:func:`shields.certifier.check_action`) for the steps that repeat
        it."""
        return check_action(action, self.low.size)

    def certify_held(self, held: Array) -> tuple[Array, bool, bool, Any]:
        """:meth:`Certifier.certify_parts` at the env's current state and time: the certifier's report is
        built only for the steps that report it."""
        if self._overridden:  # (a subclass's own certify or certify_now is what it certifies with)
            return ShieldSteps.certify_held(self, held)
        return self.certifier.certify_parts(held, self._state_now(), self.time)

    def held_report(self, parts: Any) -> dict[str, Any]:
        if self._overridden:  # (the report of the subclass's certify itself)
            return ShieldSteps.held_report(self, parts)
        return self.certifier.report_of(parts)

    def infeasible_message(self, report: dict[str, Any]) -> str:
        return (
            f"{type(self).__name__} could not certify the action at t = {self.time:.6g} s "
            f"({report['solver_status']}; largest row violation {report['slack']:.3g}, predicted next h "
            f"{np.round(report['predicted_h'], 9).tolist()}); sending the bounded action that violates the rows least"
        )


def _arguments(cls: type) -> list[str]:
    """The keyword arguments a shield class takes: its own and those of the classes it extends."""
    names: list[str] = []
    for c in cls.__mro__:
        if c is gym.Wrapper:
            break
        if "__init__" in vars(c):
            for p in inspect.signature(vars(c)["__init__"]).parameters.values():
                if p.kind is p.KEYWORD_ONLY and p.name not in names:
                    names.append(p.name)
    return names


def box_action_space(env: gym.Env) -> gym.spaces.Box:
    """The env's action space, which a shield needs to be a Box (bounds to certify within); otherwise a
    :class:`ParameterError` naming it."""
    if not isinstance(env.action_space, gym.spaces.Box):
        raise ParameterError(f"a shield needs a Box action space, got {env.action_space!r}")
    return env.action_space


def measured_state(env: gym.Env) -> Array:
    """The default ``state_fn`` of the shields: the env's ``measured_state``."""
    plant: Any = env.unwrapped  # (a safe_envs plant, or any env with a measured_state)
    return plant.measured_state


def resolve_model(model: ControlAffineModel | None, base: gym.Env) -> ControlAffineModel:
    """The nominal model a shield uses: ``model`` (checked) or the env's ``model``."""
    if model is not None:
        if not isinstance(model, ControlAffineModel):
            raise ParameterError(f"model must be a safe_envs.ControlAffineModel, got {type(model).__name__}")
        return model
    m = getattr(base, "model", None)
    if not isinstance(m, ControlAffineModel):
        raise ParameterError(
            f"{type(base).__name__} exposes no `model`: pass model= (a safe_envs.ControlAffineModel) and state_fn="
        )
    return m


class CBFShield(Shield):
    """Zeroing CBF of relative degree one with alpha(h) = gamma h (2.13), (2.18).

    ``gamma`` (1/s, > 0). A barrier of higher relative degree raises
    :class:`RelativeDegreeError` suggesting :class:`ECBFShield`.
    """

    condition_name = "CBF"

    def __init__(self, env: gym.Env, *, gamma: float = 1.0, **kwargs: Any) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, gamma=gamma, **kwargs)
        self.gamma = gamma
        super().__init__(env, **kwargs)

    def _make_condition(self, k: int, barrier: Barrier) -> Condition:
        return CBFCondition(barrier, self.model, self.gamma)


class ECBFShield(Shield):
    """Exponential CBF of any relative degree r with gains K_b of length r (3.7), (3.9).

    ``gains``: one sequence for every barrier, or a list of sequences (one per barrier).
    HOCBF with linear class-K functions: ``gains=shields.hocbf_gains([k1, ..., kr])`` (remark D.1).
    """

    condition_name = "ECBF"

    def __init__(self, env: gym.Env, *, gains: Sequence[float] | Sequence[Sequence[float]], **kwargs: Any) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, gains=gains, **kwargs)
        self.gains = gains
        super().__init__(env, **kwargs)

    def _gains_for(self, k: int) -> Sequence[float]:
        g = self.gains
        if not isinstance(g, (list, tuple, np.ndarray)):
            raise ParameterError(f"gains must be a list K_b = [k_0, ..., k_(r-1)] (or one per barrier), got {g!r}")
        if len(g) and isinstance(g[0], (list, tuple, np.ndarray)):
            if len(g) != len(self.barriers):
                raise ParameterError(f"gains gives {len(g)} gain vectors for {len(self.barriers)} barriers")
            return g[k]
        return g

    def _make_condition(self, k: int, barrier: Barrier) -> Condition:
        return ECBFCondition(barrier, self.model, self._gains_for(k))


class RECBFShield(ECBFShield):
    """Robust ECBF (4.1)-(4.6) in its worst-case two-row form; ``delta1_max`` >= 0, ``delta2_max`` in [0, 1)."""

    condition_name = "RECBF"

    def __init__(
        self,
        env: gym.Env,
        *,
        gains: Sequence[float] | Sequence[Sequence[float]],
        delta1_max: float,
        delta2_max: float,
        **kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, gains=gains, delta1_max=delta1_max, delta2_max=delta2_max, **kwargs
        )
        self.delta1_max = delta1_max
        self.delta2_max = delta2_max
        super().__init__(env, gains=gains, **kwargs)

    def _make_condition(self, k: int, barrier: Barrier) -> Condition:
        return RECBFCondition(barrier, self.model, self._gains_for(k), self.delta1_max, self.delta2_max)


class SMCBFShield(Shield):
    """Sliding-mode CBF (4.7)-(4.20): ``lam``, ``eta``, ``phi``, ``delta_max``, ``h_d``, ``k_smc``."""

    condition_name = "SMCBF"

    def __init__(
        self,
        env: gym.Env,
        *,
        lam: float,
        eta: float,
        phi: float,
        delta_max: float,
        h_d: HdSpec = 0.0,
        k_smc: float | None = None,
        **kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, lam=lam, eta=eta, phi=phi, delta_max=delta_max, h_d=h_d, k_smc=k_smc, **kwargs
        )
        self.lam, self.eta, self.phi, self.delta_max, self.h_d, self.k_smc = lam, eta, phi, delta_max, h_d, k_smc
        super().__init__(env, **kwargs)

    def _make_condition(self, k: int, barrier: Barrier) -> Condition:
        return SMCBFCondition(barrier, self.model, self.lam, self.eta, self.phi, self.delta_max, self.h_d, self.k_smc)


class DCBFShield(Shield):
    """Discrete-time CBF (5.7) with ``gamma_d`` in (0, 1], at the control period ``dt`` (default the env's)."""

    condition_name = "DCBF"

    def __init__(self, env: gym.Env, *, gamma_d: float, **kwargs: Any) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, gamma_d=gamma_d, **kwargs)
        self.gamma_d = gamma_d
        super().__init__(env, **kwargs)

    def _make_condition(self, k: int, barrier: Barrier) -> Condition:
        if self.dt is None:
            raise ParameterError("DCBFShield needs the control period: the env has no `dt`; pass dt=")
        return DCBFCondition(barrier, self.model, self.gamma_d, self.dt)
