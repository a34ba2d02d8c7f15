"""Machinery shared by every plant: integration, saturation, safety info, observations.

A plant module supplies its parameters (a frozen dataclass), its SymPy model,
its barriers and its scenario; :class:`SafeControlEnv` does the rest the same
way for every plant:

1. the action is checked (NaN or infinite raises :class:`ActionError`) and
   saturated to the physical bounds, as an actuator does (``info["saturated"]``);
2. the *true* model is integrated over the control period ``dt`` with
   ``substeps`` classical Runge-Kutta (RK4) steps, the input held constant
   (zero-order hold);
3. the safety barriers are evaluated at the new true state: ``info["h"]`` holds
   their values and ``info["cost"]`` is 1.0 when any is negative (Safety-Gymnasium's
   0/1 indicator), else 0.0. A violation is a cost, never a termination;
4. the sensors give ``measured_state``; the observation is the measured state
   followed by the reference signal of the scenario.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import lru_cache
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.barrier import Barrier
from safe_envs.errors import (
    ActionError,
    ParameterError,
    action_array,
    checked_number,
    float_array,
    is_real,
    unknown_names,
)
from safe_envs.integrators import rk4
from safe_envs.kernels import batch_function
from safe_envs.model import ControlAffineModel, Dynamics, compile_scalar_tuple
from safe_envs.types import Array, BoolArray

__all__ = [
    "SafeControlEnv",
    "PlantViews",
    "plant_of",
    "replace_params",
    "check_param_names",
    "check_param_sign",
    "check_dt",
    "check_reset_options",
    "DYNAMICS",
]

P = TypeVar("P")

DYNAMICS = ("nominal", "perturbed")


def replace_params(params: P, overrides: Mapping[str, float] | None) -> P:
    """Return ``params`` with fields replaced by name; unknown names raise :class:`ParameterError`."""
    if not overrides:
        return params
    check_param_names(params, overrides)
    for k, v in overrides.items():
        if not is_real(v) or not math.isfinite(float(v)):
            raise ParameterError(f"parameter {k!r} must be a finite number, got {v!r}")
        check_param_sign(type(params), k, np.array([float(v)]))
    return dataclasses.replace(params, **{k: float(v) for k, v in overrides.items()})  # type: ignore[type-var]


def check_param_names(params: object, names: Iterable[str], what: str = "parameter(s)") -> None:
    """Raise :class:`ParameterError` listing the valid names when one of ``names`` is not a field of the
    parameter dataclass ``params`` (a derived property such as an inertia is not one)."""
    fields = {f.name for f in dataclasses.fields(params)}  # type: ignore[arg-type]
    bad = set(names) - fields
    if bad:
        raise unknown_names(f"{what} of {type(params).__name__}", bad, fields)


def check_param_sign(cls: type, name: str, values: Array) -> None:
    """Raise :class:`ParameterError` unless the values of parameter ``name`` of the parameter class ``cls``
    have its sign: positive (masses, lengths, gains, limits), >= 0 for those in ``cls.ZERO_ALLOWED``
    (dampings, drag, a delay, gravity), any for those in ``cls.ANY_SIGN`` (offsets, signed positions)."""
    if name in getattr(cls, "ANY_SIGN", ()):
        return
    zero_ok = name in getattr(cls, "ZERO_ALLOWED", ())
    bad = values[values < 0.0] if zero_ok else values[values <= 0.0]
    if bad.size:
        default = getattr(cls, name, None)
        raise ParameterError(
            f"parameter {name!r} of {cls.__name__} must be {'>= 0' if zero_ok else '> 0'} (default {default}), "
            f"got {float(bad[0])!r}"
        )


def check_dt(dt: float, substeps: int) -> None:
    """Validate the control period (s) and the number of RK4 substeps."""
    checked_number(dt, "dt (s)", low=0.0, open_low=True)
    checked_number(substeps, "substeps", integer=True, low=1)


class PlantViews:
    """``t``, ``state`` and ``measured_state`` of one plant, or of N plants (a leading axis) in a vector env."""

    dt: float
    _k: Any
    _x: Array
    _y: Array

    @property
    def t(self) -> Any:
        """Time since reset, s (an array (N,) in a vector env)."""
        return self._k * self.dt

    @property
    def state(self) -> Array:
        """The true state of the integrated plant (a copy)."""
        return self._x.copy()

    @property
    def measured_state(self) -> Array:
        """What the sensors give: the state of the nominal ``model`` (a copy)."""
        return self._y.copy()


class SafeControlEnv(PlantViews, gym.Env[Array, Array]):
    """Base class of the thesis plants (see the module docstring for the step).

    Subclasses set the class attributes and implement the ``_`` hooks. Public
    attributes every plant has:

    ``model``
        nominal :class:`ControlAffineModel`, the one controllers and shields may use.
    ``true_model``
        the model that is integrated (``model`` unless the dynamics are perturbed).
    ``barriers``
        the thesis's safety limits as :class:`Barrier` objects; they define ``info["cost"]``.
    ``candidate_barriers``
        dict, by name, of tuples of the thesis's alternative CBFs for the same limits.
    ``measured_state``
        what the sensors give (the state of ``model``).
    ``action_model``, ``action_state``
        the nominal model whose inputs are the env's actions, and the name of the view that is its state
        (``model`` and ``"measured_state"`` for every plant whose ``model`` takes the actions).
    ``t``
        time in seconds since reset.
    ``params``, ``nominal_params``
        the integrated plant's parameters and the nominal model's (frozen dataclasses of the plant).
    ``initial_state_mode``
        ``"thesis"`` or ``"random"`` (the ``initial_state`` argument).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}
    # (every plant's spaces are boxes of float64)
    action_space: gym.spaces.Box  # type: ignore[assignment]
    observation_space: gym.spaces.Box  # type: ignore[assignment]

    #: names of the reference signals appended to the observation
    reference_names: ClassVar[tuple[str, ...]] = ()
    #: names of observations between the measured state and the reference
    extra_observation_names: tuple[str, ...] = ()
    #: the plant's :class:`Dynamics` builder from its parameter dataclass, a ``staticmethod`` (the vector env
    #: compiles it once with the parameters as arguments)
    true_dynamics: ClassVar[staticmethod[[Any], Dynamics]]
    #: the parameters that are integrated (the plant's frozen parameter dataclass: nominal or perturbed)
    params: Any
    #: the parameters the nominal ``model`` is built with (what laws and shields may know)
    nominal_params: Any
    #: the initial state of an episode: ``"thesis"`` (the thesis's; ``"fixed"`` for another plant) or ``"random"``
    #: (uniform in :meth:`initial_box`)
    initial_state_mode: str = "thesis"
    #: the view (``"measured_state"`` or ``"state"``) that is the state of :attr:`action_model`
    action_state: ClassVar[str] = "measured_state"
    #: what :meth:`limit_ratio` measures, with its unit (figures' labels)
    limit_label: ClassVar[str] = "limited quantity / bound (-)"
    #: each action's name and unit (figures' labels); empty: the model's input names
    action_labels: ClassVar[tuple[str, ...]] = ()
    #: the unit of the safety barriers' values h(x) (figures' labels)
    barrier_unit: ClassVar[str] = "-"

    @property
    def action_model(self) -> ControlAffineModel:
        """The nominal model whose inputs are the env's actions (on the view :attr:`action_state`): ``model``,
        unless the plant's ``model`` takes another input (the pedal car's takes the acceleration command)."""
        return self.model

    def __init__(
        self,
        *,
        model: ControlAffineModel,
        true_model: ControlAffineModel,
        barriers: Sequence[Barrier],
        candidate_barriers: Mapping[str, tuple[Barrier, ...]],
        action_low: npt.ArrayLike,
        action_high: npt.ArrayLike,
        dt: float,
        substeps: int,
        render_mode: str | None,
    ) -> None:
        check_dt(dt, substeps)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.model: ControlAffineModel = model
        self.true_model: ControlAffineModel = true_model
        self.barriers: tuple[Barrier, ...] = tuple(barriers)
        self.candidate_barriers: dict[str, tuple[Barrier, ...]] = dict(candidate_barriers)
        self.dt: float = float(dt)
        self.substeps: int = int(substeps)
        self.render_mode = render_mode
        low = np.asarray(action_low, dtype=np.float64)
        high = np.asarray(action_high, dtype=np.float64)
        self.action_space = gym.spaces.Box(low=low, high=high, dtype=np.float64)
        n_obs = self._measured_dim() + len(self.extra_observation_names) + len(self.reference_names)
        self.observation_space = gym.spaces.Box(low=-np.inf, high=np.inf, shape=(n_obs,), dtype=np.float64)
        self._barrier_fn = _fused_values(self.barriers)
        self._low = tuple(float(v) for v in low)
        self._high = tuple(float(v) for v in high)
        self._xs: tuple[float, ...] = (0.0,) * true_model.n
        self._x: Array = np.zeros(true_model.n)
        self._y: Array = np.zeros(self._measured_dim())
        self._u_applied: tuple[float, ...] = (0.0,) * true_model.m
        self._ref_now: tuple[float, ...] = (0.0,) * len(self.reference_names)
        self._k: int = 0

    def __getstate__(self) -> dict[str, Any]:
        """Everything but the compiled barrier function, which :meth:`__setstate__` rebuilds: a pickled env
        continues its trajectory bitwise (models and barriers pickle as their expressions)."""
        state = dict(self.__dict__)
        state.pop("_barrier_fn", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._barrier_fn = _fused_values(self.barriers)

    # ------------------------------------------------------------- hooks
    # States and inputs reach the hooks as tuples of floats (the hot path).
    def _measured_dim(self) -> int:
        return self.model.n

    def initial_box(self) -> tuple[Array, Array, Array] | None:
        """The thesis's initial state and the box ``(low, high)`` that ``initial_state="random"`` draws
        from uniformly (a box inside the safe set); None for a plant that overrides the initial-state hooks."""
        return None

    def _initial_state(self, options: Mapping[str, Any]) -> Array:
        """The initial state of an episode, drawn from :attr:`np_random` (the batch hook on one generator)."""
        return self.initial_state_batch([self.np_random], options)[0]

    def initial_state_batch(self, rngs: Sequence[np.random.Generator], options: Mapping[str, Any]) -> Array:
        """The initial states (B, n) of B episodes, episode ``i`` drawn from ``rngs[i]`` exactly as
        :meth:`_initial_state` draws from :attr:`np_random` (default: the box of :meth:`initial_box`,
        or :meth:`_initial_state` once per generator)."""
        box = self.initial_box()
        if box is not None:
            return initial_states_option(options, *box, rngs, self.initial_state_mode)
        if type(self)._initial_state is SafeControlEnv._initial_state:
            raise NotImplementedError(f"{type(self).__name__} defines neither initial_box nor _initial_state")
        saved, out = self._np_random, []
        for rng in rngs:
            self._np_random = rng
            out.append(self._initial_state(options))
        self._np_random = saved
        return np.array(out, dtype=np.float64).reshape(len(rngs), -1)

    def _reference(self, t: float) -> tuple[float, ...]:
        """The scenario's reference signal at time ``t`` (s), as floats."""
        return ()

    def _reward(self, x: tuple[float, ...], u: tuple[float, ...], ref: tuple[float, ...]) -> float:
        raise NotImplementedError

    def _terminated(self, x: tuple[float, ...]) -> bool:
        return False

    def _measure(self, x: tuple[float, ...]) -> tuple[float, ...]:
        """Sensor model; the default is a perfect measurement of the model's state."""
        return x[: self.model.n]

    def _actuate(self, u: tuple[float, ...]) -> tuple[float, ...]:
        """Actuator model between the saturated command and the plant (default: ideal)."""
        return u

    def _derivative(self, t: float, x: Sequence[float], u: Sequence[float]) -> tuple[float, ...]:
        """Right-hand side of the integrated dynamics (default: the true model)."""
        return self.true_model.x_dot_fast(x, u)

    def _post_integrate(self, x: tuple[float, ...]) -> tuple[float, ...]:
        """Hard physical limits applied after integration (default: none)."""
        return x

    def _extra_obs(self) -> tuple[float, ...]:
        """Observations between the measured state and the reference (default: none)."""
        return ()

    def _reset_extra(self) -> None:
        """Reset plant-specific memory (sensors, delays)."""

    # -------------------------------------------------- batch hooks (vector env)
    # ``SafeControlVectorEnv`` steps N copies of the plant at once with these.
    # States, inputs and references are arrays with a leading batch axis (N, ...);
    # times are arrays (N,). The defaults hand the scalar hooks tuples of columns:
    # a scalar hook written with arithmetic only (no ``math``, min/max or
    # branches on values) then serves both; the plants override the others.
    def check_vectorizable(self) -> None:
        """Raise :class:`ParameterError` for options the vector env does not batch (default: none)."""

    def memory_batch(self, n: int) -> dict[str, Array]:
        """Per-env memory of the plant (delays, sensors) for ``n`` fresh episodes (default: none)."""
        return {}

    def reference_batch(self, t: Array) -> Array:
        """The references at times ``t`` (N,), shape (N, r); the default calls :meth:`_reference` per env."""
        return np.array([self._reference(float(ti)) for ti in t], dtype=np.float64).reshape(len(t), -1)

    def actuate_batch(self, u: Array, memory: dict[str, Array]) -> Array:
        """Batched :meth:`_actuate` (default: ideal actuators)."""
        return u

    def derivative_batch(self, t: Array, x: Array, u: Array, x_dot: Any) -> Array:
        """Batched :meth:`_derivative`; ``x_dot(x, u)`` is the true model with each env's parameters."""
        return x_dot(x, u)

    #: time-varying signals in :meth:`_derivative` (SymPy symbols), valued by :meth:`signals_batch`
    derivative_signals: ClassVar[tuple[sp.Symbol, ...]] = ()

    def derivative_exprs(self, x_dot: list[sp.Expr]) -> list[sp.Expr] | None:
        """:meth:`_derivative` as expressions of the true model's ``x_dot`` and :attr:`derivative_signals`,
        which the vector env compiles into its RK4 kernel; None: no symbolic form (RK4 in NumPy on
        :meth:`derivative_batch`). Default: ``x_dot`` itself, unless a plant overrides the batch derivative."""
        return x_dot if type(self).derivative_batch is SafeControlEnv.derivative_batch else None

    def signals_batch(self, t: Array) -> Array:
        """The :attr:`derivative_signals` at times ``t`` (K,), shape (K, len(derivative_signals))."""
        return np.zeros((t.shape[0], 0))

    def post_integrate_batch(self, x: Array, t_next: Array) -> Array:
        """Batched :meth:`_post_integrate` at the end of the period ``t_next`` (default: none)."""
        return x

    def measure_batch(self, x: Array) -> Array:
        """Batched :meth:`_measure` (default: perfect measurement of the model's state)."""
        return x[:, : self.model.n]

    def extra_obs_batch(self, t: Array, x: Array, u_applied: Array, memory: dict[str, Array], deriv: Any) -> Array:
        """Batched :meth:`_extra_obs`, shape (N, len(extra_observation_names)); ``deriv(t, x, u)`` is the plant's."""
        return np.zeros((x.shape[0], 0))

    def reward_batch(self, x: Array, u: Array, ref: Array, params: Mapping[str, Array] | None = None) -> Array:
        """Batched :meth:`_reward`, shape (N,): one compiled loop when the reward is arithmetic on its
        arguments (:func:`traced_reward`), else the scalar reward on the columns (NumPy).

        ``params``: each env's true parameters (N,) by name, when a vector env's envs have their own
        (None: this env's); a plant whose reward reads a true parameter overrides this hook and uses
        them (the default reward reads none)."""
        if self.reward_kernel is not None:
            return self.reward_kernel(x, u, ref)[:, 0]
        r = np.asarray(self._reward(tuple(x.T), tuple(u.T), tuple(ref.T)), dtype=np.float64)
        return _fresh(r, x.shape[0])

    @functools.cached_property
    def reward_kernel(self) -> Callable[..., Array] | None:
        """:func:`traced_reward` of this plant's reward (traced on the first batched reward)."""
        m = int(np.prod(self.action_space.shape))
        return traced_reward(self._reward, self.true_model.n, m, len(self.reference_names))

    def terminated_batch(self, x: Array, params: Mapping[str, Array] | None = None) -> BoolArray:
        """Batched :meth:`_terminated`, shape (N,) of bool; ``params`` as for :meth:`reward_batch`."""
        d = np.asarray(self._terminated(tuple(x.T)), dtype=bool)
        return _fresh(d, x.shape[0])

    # ------------------------------------------------------------- helpers
    def reference(self, t: float) -> Array:
        """The scenario's reference signal at time ``t`` (s)."""
        return np.array(self._reference(t), dtype=np.float64)

    def tracking_error(self) -> float:
        """The tracking error of the scenario's main objective at the current true state (plant units)."""
        raise NotImplementedError

    def limit_ratio(self, x: npt.ArrayLike | None = None) -> float:
        """The limited quantity over its bound at the true state (or at ``x``): at most 1 is safe."""
        raise NotImplementedError

    def barrier_values(self, x: npt.ArrayLike | None = None) -> Array:
        """Values of the safety barriers at the true state (or at ``x``)."""
        xs = self._xs if x is None else tuple(float(v) for v in np.asarray(x))
        return np.array(self._barrier_tuple(xs))

    def _barrier_tuple(self, xs: tuple[float, ...]) -> tuple[float, ...]:
        return self._barrier_fn(*xs[: self.model.n])

    def _integrate(self, xs: tuple[float, ...], us: tuple[float, ...]) -> tuple[float, ...]:
        """RK4 over one control period, input held (zero-order hold)."""
        return rk4(self._derivative, self.t, xs, us, self.dt / self.substeps, self.substeps)

    def _check_action(self, action: npt.ArrayLike) -> list[float]:
        """The action as floats; NaN, infinite or wrongly shaped actions raise :class:`ActionError`."""
        a = action_array(action)
        if a.size != len(self._low) or (a.ndim > 1 and a.shape != self.action_space.shape):
            raise ActionError(f"action must have shape {self.action_space.shape}, got shape {a.shape}: {a!r}")
        vals = a.reshape(-1).tolist()
        for v in vals:
            if not math.isfinite(v):
                raise ActionError(f"action must be finite, got {vals}")
        return vals

    def _obs(self) -> Array:
        return np.array(tuple(self._y.tolist()) + self._extra_obs() + self._ref_now, dtype=np.float64)

    def _info(self, saturated: bool) -> dict[str, Any]:
        h = self._barrier_tuple(self._xs)
        return {
            "cost": 0.0 if all(v >= 0.0 for v in h) else 1.0,  # (a NaN value: unsafe)
            "h": np.array(h),
            "reference": np.array(self._ref_now),
            "saturated": saturated,
            "t": self.t,
            "state": self._x,
        }

    def _set_state(self, xs: tuple[float, ...]) -> None:
        self._xs = xs
        self._x = np.array(xs, dtype=np.float64)
        self._y = np.array(self._measure(xs), dtype=np.float64)
        self._ref_now = self._reference(self.t)

    # ------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Array, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        check_reset_options(options)
        self._k = 0
        self._reset_extra()
        x0 = np.asarray(self._initial_state(options), dtype=np.float64)
        self._u_applied = (0.0,) * self.true_model.m
        self._set_state(tuple(x0.tolist()))
        return self._obs(), self._info(False)

    def step(self, action: npt.ArrayLike) -> tuple[Array, float, bool, bool, dict[str, Any]]:
        a = self._check_action(action)
        u = tuple([min(max(v, lo), hi) for v, lo, hi in zip(a, self._low, self._high)])
        saturated = any(v != w for v, w in zip(u, a))
        self._u_applied = self._actuate(u)
        xs = self._post_integrate(self._integrate(self._xs, self._u_applied))
        self._k += 1
        self._set_state(xs)
        reward = self._reward(xs, u, self._ref_now)
        terminated = self._terminated(xs)
        return self._obs(), reward, terminated, False, self._info(saturated)

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        from safe_envs.rendering import render_figure

        return render_figure(self._draw)

    def _draw(self, ax: Any) -> None:  # pragma: no cover - overridden
        ax.text(0.5, 0.5, type(self).__name__, ha="center")


def traced_reward(reward: Callable[..., Any], n: int, m: int, r: int) -> Callable[..., Array] | None:
    """``reward(x, u, ref)`` (tuples of n, m and r numbers) as a batch kernel ``fn(X, U, REF) -> (B, 1)``:
    the function is called once on SymPy symbols and the expression it returns compiled
    (:func:`safe_envs.kernels.batch_function`). None when it is not plain arithmetic on its arguments (a
    ``math`` call or a comparison on a symbol raises; anything that does not trace cleanly is left to the
    caller, who evaluates it with NumPy). The vector env's hooks are functions of their arguments (one
    template serves every env), so the expression traced once holds for every call."""
    xs, us, rs = sp.symbols(f"x:{n}", real=True), sp.symbols(f"u:{m}", real=True), sp.symbols(f"r:{r}", real=True)
    try:
        expr = sp.sympify(reward(xs, us, rs))
    except Exception:  # not traceable: the NumPy evaluation is always correct
        return None
    if not isinstance(expr, sp.Expr) or not expr.free_symbols <= {*xs, *us, *rs}:
        return None
    return batch_function([expr], xs, us, rs)


def _fresh(v: npt.NDArray[Any], n: int) -> npt.NDArray[Any]:
    """``v`` as a new array of shape (n,): a hook's result as is when it owns its data (no copy), else a copy
    (a scalar broadcast, or a view of the states that the caller would overwrite)."""
    return v if v.shape == (n,) and v.base is None else np.broadcast_to(v, (n,)).copy()


@lru_cache(maxsize=64)
def _fused_values(barriers: tuple[Barrier, ...]) -> Any:
    """One compiled scalar function for the values of several barriers (shared subexpressions once)."""
    return compile_scalar_tuple([b.h_expr for b in barriers], barriers[0].states)


#: the keys ``reset(options=...)`` reads: ``state`` (an initial state, wins) and ``initial_state`` (a mode)
RESET_OPTIONS = ("state", "initial_state")


def check_reset_options(options: Mapping[str, Any], allowed: Sequence[str] = RESET_OPTIONS) -> None:
    """Raise :class:`ParameterError` naming the keys of ``options`` that are not ``allowed`` (a misspelt
    ``"stat"`` would otherwise be ignored, and the episode start where the user did not ask)."""
    unknown = set(options) - set(allowed)
    if unknown:
        raise unknown_names("reset option(s)", unknown, allowed)


def initial_states_option(
    options: Mapping[str, Any],
    default: Array,
    low: Array,
    high: Array,
    rngs: Sequence[np.random.Generator],
    mode: str,
) -> Array:
    """Resolve the initial states of ``len(rngs)`` episodes, shape (B, n): ``options["state"]`` wins, then ``mode``.

    ``mode`` is ``"thesis"`` (the thesis's initial state; ``"fixed"`` says the same for a plant that is not
    the thesis's) or ``"random"``
    (uniform in ``[low, high]``, a box inside the safe set: episode ``i`` draws
    ``low + (high - low) * rngs[i].random(n)``, NumPy's arithmetic of
    ``rngs[i].uniform(low, high)``).
    """
    n = len(rngs)
    if "state" in options:
        x0 = float_array(options["state"], "options['state']", f"must be a finite array of shape {default.shape}")
        if x0.shape != default.shape or not np.all(np.isfinite(x0)):
            raise ParameterError(f"options['state'] must be a finite array of shape {default.shape}, got {x0!r}")
        return np.tile(x0, (n, 1))
    mode = options.get("initial_state", mode)
    if mode in ("thesis", "fixed"):
        return np.tile(default, (n, 1))
    if mode == "random":
        draws = np.array([rng.random(default.size) for rng in rngs]).reshape(n, default.size)
        return low + (high - low) * draws
    raise ParameterError(f"initial_state must be 'thesis' (or 'fixed') or 'random', got {mode!r}")


def check_choice(name: str, value: object, allowed: Sequence[object]) -> None:
    """Raise :class:`ParameterError` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ParameterError(f"{name} must be one of {list(allowed)}, got {value!r}")


def resolve_params(
    default: P,
    dynamics: str,
    params: Mapping[str, float] | None,
    nominal_params: Mapping[str, float] | None,
) -> tuple[P, P]:
    """Nominal and true parameters from the dynamics choice and overrides by field name.

    ``nominal_params`` changes what controllers and shields are told;
    ``dynamics="perturbed"`` applies the thesis's "real dynamics" to the plant;
    ``params`` then overrides fields of the plant only.
    """
    check_choice("dynamics", dynamics, DYNAMICS)
    nominal = replace_params(default, nominal_params)
    true = nominal.perturbed() if dynamics == "perturbed" else nominal  # type: ignore[attr-defined]
    return nominal, replace_params(true, params)


def plant_of(env: gym.Env) -> SafeControlEnv:
    """The :class:`SafeControlEnv` under ``env``'s wrappers (``env.unwrapped``); a :class:`ParameterError`
    when ``env`` is not one of the package's plants."""
    base = env.unwrapped
    if not isinstance(base, SafeControlEnv):
        raise ParameterError(f"this needs one of the safe_envs plants, got {type(base).__name__} ({env})")
    return base
