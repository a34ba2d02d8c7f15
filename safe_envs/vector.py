"""Native vector envs: N copies of a plant stepped at once (NumPy, and Numba kernels for the RK4 step).

:class:`SafeControlVectorEnv` is the ``vector_entry_point`` of every plant
(``gym.make_vec(id, num_envs=N)``). It keeps one scalar env as a *template*
(its spaces, nominal model, barriers, scenario and hooks) and the state of the
N plants as arrays, and it steps them exactly as :class:`SafeControlEnv` steps
one (saturate, actuate, RK4 with the input held, post-integrate, measure,
reward, barriers): the same plant hooks in their batch form (see the base
class), the true dynamics compiled once with the parameters as arguments
(:class:`safe_envs.model.ParametricDynamics`), so that every env may have its
own parameters (its own mismatch) without another compilation. The RK4 step is
one compiled loop over the envs (:mod:`safe_envs.kernels`) built from the
plant's symbolic derivative (``derivative_exprs``, with time-varying signals
such as a leader's acceleration); a plant without one is integrated in NumPy.

Seeds follow ``SyncVectorEnv``: ``reset(seed=s)`` seeds env ``i`` with ``s + i``,
so env ``i`` replays ``gym.make(id).reset(seed=s + i)`` step for step.
``info`` has the scalar env's keys as arrays (with gymnasium's ``_key`` masks).
Autoreset follows gymnasium's modes: ``"next_step"`` (default, as
``CartPoleVectorEnv``), ``"same_step"`` (``info["final_obs"]``, ``info["final_info"]``)
or ``"disabled"`` (reset with ``options={"reset_mask": mask}``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from safe_envs.base import RESET_OPTIONS, PlantViews, SafeControlEnv, check_param_sign, check_reset_options
from safe_envs.errors import ActionError, ParameterError, action_array, is_integer, unknown_names
from safe_envs.integrators import rk4_batch
from safe_envs.kernels import batch_function, rk4_function, stage_times
from safe_envs.model import ParametricDynamics
from safe_envs.types import AnyArray, Array, BoolArray, IntArray

__all__ = ["SafeControlVectorEnv", "make_vector_env", "check_actions", "barrier_values_batch", "unsafe_row"]


AUTORESET = {
    "next_step": AutoresetMode.NEXT_STEP,
    "same_step": AutoresetMode.SAME_STEP,
    "disabled": AutoresetMode.DISABLED,
}
_NO_PARAMS = np.empty((0, 0))  # the parameters of a kernel that has them folded in
INFO_KEYS = ("cost", "h", "reference", "saturated", "t", "state")


@lru_cache(maxsize=32)
def _parametric(env_cls: type[SafeControlEnv], params: Any) -> ParametricDynamics:
    return ParametricDynamics(env_cls.true_dynamics, params)


@lru_cache(maxsize=64)
def barrier_values_batch(barriers: tuple[Any, ...], states: tuple[Any, ...] | None = None) -> Any:
    """One compiled batch kernel (B, n) -> (B, len(barriers)) of the barriers' values (cached per tuple), on
    the barriers' states or on ``states`` (symbols, a model's that holds the barriers' ones: the pedal car's)."""
    return batch_function([b.h_expr for b in barriers], barriers[0].states if states is None else states)


def _rk4_kernels(tmpl: SafeControlEnv, dynamics: ParametricDynamics) -> tuple[Any, Any] | None:
    """The plant's RK4 kernels: with the template's parameters folded in, and with the parameters as
    arguments; None when the plant's derivative has no symbolic form."""
    folded = tmpl.derivative_exprs(list(tmpl.true_model.x_dot_expr))
    parametric = tmpl.derivative_exprs(list(dynamics.x_dot_expr))
    if folded is None or parametric is None:
        return None
    states, inputs, signals = dynamics.states, dynamics.inputs, tmpl.derivative_signals
    return (
        rk4_function(folded, states, inputs, (), signals),
        rk4_function(parametric, states, inputs, dynamics.symbols, signals),
    )


class SafeControlVectorEnv(PlantViews, VectorEnv[Array, Array, AnyArray]):
    """N plants of one class stepped at once (see the module docstring).

    ``t``, ``state`` and ``measured_state`` are those of the scalar env with a
    leading axis (N, ...).

    Parameters
    ----------
    env_cls : a :class:`SafeControlEnv` subclass with ``true_dynamics``.
    num_envs : int, N >= 1.
    max_episode_steps : int, optional
        Truncation after this many steps (``gym.make_vec`` passes the registered one).
    autoreset_mode : ``"next_step"`` (default), ``"same_step"`` or ``"disabled"``.
    params : mapping, optional
        Plant parameters by field name: a number sets it for every env (as the
        scalar env's ``params``); a sequence of N numbers gives each env its own.
    **env_kwargs
        The scalar env's keyword arguments (``dynamics``, ``scenario``, ...).
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        env_cls: type[SafeControlEnv],
        num_envs: int,
        *,
        max_episode_steps: int | None = None,
        autoreset_mode: str = "next_step",
        params: Mapping[str, Any] | None = None,
        **env_kwargs: Any,
    ) -> None:
        if not is_integer(num_envs) or num_envs < 1:
            raise ParameterError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if autoreset_mode not in AUTORESET:
            raise ParameterError(f"autoreset_mode must be one of {list(AUTORESET)}, got {autoreset_mode!r}")
        if max_episode_steps is not None and (not is_integer(max_episode_steps) or max_episode_steps < 1):
            raise ParameterError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        params = dict(params or {})
        per_env = {k: v for k, v in params.items() if np.ndim(v) > 0}
        common = {k: v for k, v in params.items() if np.ndim(v) == 0}
        self.template: SafeControlEnv = env_cls(params=common or None, **env_kwargs)  # type: ignore[call-arg]
        self.template.check_vectorizable()
        self.num_envs = num_envs
        self.autoreset_mode = AUTORESET[autoreset_mode]
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.max_episode_steps = max_episode_steps
        self.single_action_space = self.template.action_space
        self.single_observation_space = self.template.observation_space
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.model = self.template.model
        self.barriers = self.template.barriers
        self.dt, self.substeps = self.template.dt, self.template.substeps
        self.dynamics = _parametric(env_cls, self.template.params)  # type: ignore[arg-type]  # (a class is hashable)
        self._theta_template: Array = np.array(self.dynamics.values(self.template.params), dtype=np.float64)
        self._theta = np.tile(self._theta_template, (num_envs, 1))
        self.set_params(**per_env)
        self._kernels = _rk4_kernels(self.template, self.dynamics)
        #: whether the plant acts on the state after each period (the default hook returns it unchanged)
        self._post_integrates = type(self.template).post_integrate_batch is not SafeControlEnv.post_integrate_batch
        self._h = barrier_values_batch(self.barriers)
        self._low = np.asarray(self.single_action_space.low, dtype=np.float64)
        self._high = np.asarray(self.single_action_space.high, dtype=np.float64)
        n, m = self.template.true_model.n, self.template.true_model.m
        self._x = np.zeros((num_envs, n))
        self._y = np.zeros((num_envs, self.model.n))
        self._ref = np.zeros((num_envs, len(self.template.reference_names)))
        self._u_applied = np.zeros((num_envs, m))
        self._k = np.zeros(num_envs, dtype=np.int64)
        self._every_row = np.arange(num_envs)
        self._memory = self.template.memory_batch(num_envs)
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._saturated = np.zeros(num_envs, dtype=bool)
        self._tables: dict[str, Array] = {}  # per-period values of an episode (_by_period)
        mask = np.ones(num_envs, dtype=bool)
        mask.flags.writeable = False  # shared by every step's info: every key is there for every env
        self._info_masks = {f"_{k}": mask for k in INFO_KEYS}

    @property
    def elapsed_steps(self) -> IntArray:
        """The control periods each env has run since its reset, shape (N,) (read-only view)."""
        view = self._k.view()
        view.flags.writeable = False
        return view

    # ------------------------------------------------------------ parameters
    @property
    def param_names(self) -> tuple[str, ...]:
        """The plant parameters that enter the dynamics and can differ between envs."""
        return self.dynamics.used

    def params(self, name: str) -> Array:
        """The value of parameter ``name`` in every env, shape (N,)."""
        return self._theta[:, self._param_index(name)].copy()

    def set_params(self, **values: Any) -> None:
        """Set plant parameters by name: a number for every env or N numbers, one per env."""
        for name, v in values.items():
            j = self._param_index(name)
            arr = np.asarray(v, dtype=np.float64)
            if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != self.num_envs):
                raise ParameterError(
                    f"parameter {name!r} needs a number or {self.num_envs} numbers (one per env), got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise ParameterError(f"parameter {name!r} must be finite, got {arr.tolist()}")
            check_param_sign(type(self.template.params), name, arr.reshape(-1))
            self._theta[:, j] = arr
        #: every env has the template's parameters: integrate its true model, parameters folded in (faster)
        self._shared = bool(np.all(self._theta == self._theta_template))

    def _params_of(self, rows: IntArray | slice) -> dict[str, Array]:
        """The parameters of the envs ``rows`` by name, (B,) each (for the plant's reward and termination)."""
        return {name: self._theta[rows, self._param_index(name)] for name in self.dynamics.used}

    def _param_index(self, name: str) -> int:
        if name not in self.dynamics.used:
            raise unknown_names(
                f"per-env parameter(s) of {type(self.template).__name__} (those in its dynamics)",
                {name},
                set(self.dynamics.used),
            )
        return self.dynamics.names.index(name)

    # ---------------------------------------------------------------- state
    def barrier_values(self, x: Array | None = None) -> Array:
        """Values of the safety barriers at the true states (or at ``x``), shape (N, n_barriers)."""
        xs = self._x if x is None else np.asarray(x, dtype=np.float64)
        return self._h(xs[:, : self.model.n])

    def _x_dot(self, x: Array, u: Array, rows: IntArray | slice = slice(None)) -> Array:
        return self.dynamics(x, u, self._theta[rows])

    def _deriv(self, rows: IntArray | slice = slice(None)) -> Any:
        tmpl = self.template
        return lambda t, x, u: tmpl.derivative_batch(t, x, u, lambda xx, uu: self._x_dot(xx, uu, rows))

    def memory(self, name: str) -> Array:
        """A copy of the plant's per-env memory ``name``, shape (N, ...): what its batch hooks keep between
        periods (the delayed car's ``"sent"`` commands, oldest first, and its ``"fifo"``)."""
        if name not in self._memory:
            raise unknown_names(f"memory of {type(self.template).__name__}", {name}, set(self._memory))
        return self._memory[name].copy()

    def observations(self) -> Array:
        """The current observations of every env (N, obs_dim), as the last reset or step returned them."""
        return self._obs()

    def _obs(self) -> Array:
        tmpl = self.template
        if not tmpl.extra_observation_names:
            return _joined(self._y, self._x[:, :0], self._ref)
        extra = tmpl.extra_obs_batch(self.t, self._x, self._u_applied, self._memory, self._deriv())
        return _joined(self._y, np.ascontiguousarray(extra, dtype=np.float64), self._ref)

    def _info(self) -> dict[str, Any]:
        h = self.barrier_values()
        info: dict[str, Any] = {
            "cost": _cost(h),
            "h": h,
            "reference": self._ref.copy(),
            "saturated": self._saturated.copy(),
            "t": self.t,
            "state": self._x.copy(),
        }
        info.update(self._info_masks)
        return info

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        """Reset every env (or those of ``options["reset_mask"]``); ``seed`` an int (env i gets seed + i) or N seeds."""
        options = dict(options or {})
        check_reset_options(options, (*RESET_OPTIONS, "reset_mask"))
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, dtype=bool)), dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ParameterError(f"options['reset_mask'] must be {self.num_envs} booleans, got shape {mask.shape}")
        if seed is not None:
            seeds: list[int | None] = [seed + i for i in range(self.num_envs)] if is_integer(seed) else list(seed)  # type: ignore[arg-type]
            if len(seeds) != self.num_envs:
                raise ParameterError(f"seed must be an int or {self.num_envs} seeds, got {len(seeds)}")
            for i in np.flatnonzero(mask):
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        self._reset_rows(np.flatnonzero(mask), options)
        self._autoreset[mask] = False
        return self._obs(), self._info()

    def _reset_rows(self, rows: IntArray, options: Mapping[str, Any]) -> None:
        if rows.size == 0:
            return
        tmpl = self.template
        self._x[rows] = tmpl.initial_state_batch([self._rngs[i] for i in rows], options)  # env i: its generator
        self._k[rows] = 0
        self._u_applied[rows] = 0.0
        self._saturated[rows] = False
        for key, fresh in tmpl.memory_batch(rows.size).items():
            self._memory[key][rows] = fresh
        self._y[rows] = tmpl.measure_batch(self._x[rows])
        self._ref[rows] = self._reference(self._k[rows])

    def _signals(self, k: IntArray, h: float) -> Array | None:
        """The plant's derivative signals at the RK4 stage times of period ``k`` (B,), (B, 3 steps, e); None
        for a plant without signals."""
        e = len(self.template.derivative_signals)
        if e == 0:
            return None

        def values(periods: IntArray) -> Array:
            times = stage_times(np.asarray(periods * self.dt, dtype=np.float64), h, self.substeps)
            return self.template.signals_batch(times.reshape(-1)).reshape(times.shape + (e,))

        return self._by_period("signals", k, values)

    def _reference(self, k: IntArray) -> Array:
        """The references after ``k`` periods (N,)."""
        return self._by_period(
            "reference",
            k,
            lambda periods: self.template.reference_batch(np.asarray(periods * self.dt, dtype=np.float64)),
        )

    def _by_period(self, key: str, k: IntArray, values: Callable[[IntArray], Array]) -> Array:
        """``values(k)`` for the periods ``k`` (B,): when episodes are bounded, looked up in a table of every
        period of an episode, built on first use (the same numbers: ``values`` works element by element)."""
        top = self.max_episode_steps
        if top is None or k.max(initial=0) > top + 1:  # (top + 1: an env stepped once more before its next-step reset)
            return values(k)
        table = self._tables.get(key)
        if table is None:
            table = self._tables[key] = values(np.arange(top + 2))
            if key == "reference":
                self._ref_constant = bool(np.all(table == table[:1]))
        return table.take(k, axis=0)

    _ref_constant = False

    def _update_references(self, rows: IntArray | slice) -> None:
        """The references of the envs ``rows`` at their current period (kept when they are the same at every
        period of an episode, as set at reset)."""
        k = self._k[rows]
        if self._ref_constant and self.max_episode_steps is not None and k.max(initial=0) <= self.max_episode_steps + 1:
            return
        self._ref[rows] = self._reference(k)

    def step_rows(self, actions: npt.ArrayLike, rows: IntArray) -> tuple[Array, BoolArray]:
        """Advance only the envs ``rows`` (indices) one period; return their rewards and terminations.

        No autoreset and no truncation: the building block of :meth:`step` and of
        wrappers that hold some envs (an agent that acts every k periods).
        """
        tmpl = self.template
        if len(rows) == self.num_envs:  # every env: views, not copies
            rows = slice(None)
        u, self._saturated[rows] = saturate_actions(actions, self.num_envs, self._low, self._high, rows)
        mem = {k: v[rows] for k, v in self._memory.items()}
        ua = tmpl.actuate_batch(u, mem)
        for k, v in mem.items():
            self._memory[k][rows] = v
        k = self._k[rows]
        h = self.dt / self.substeps
        with np.errstate(all="ignore"):  # a diverged env gives inf/NaN states, not warnings
            if self._kernels is None:  # no symbolic form of the plant's derivative: RK4 in NumPy
                x = rk4_batch(self._deriv(rows), k * self.dt, self._x[rows], ua, h, self.substeps)
            else:  # one compiled loop: RK4 fused with the plant's derivative
                w = self._signals(k, h)
                if self._shared:  # the template's parameters, folded into the kernel
                    x = self._kernels[0](self._x[rows], ua, _NO_PARAMS, h, self.substeps, w)
                else:
                    x = self._kernels[1](self._x[rows], ua, self._theta[rows], h, self.substeps, w)
            if self._post_integrates:
                x = tmpl.post_integrate_batch(x, k * self.dt + self.dt)
            self._x[rows], self._u_applied[rows] = x, ua
            self._k[rows] = k + 1
            self._y[rows] = tmpl.measure_batch(x)
            self._update_references(rows)
            params = None if self._shared else self._params_of(rows)
            return tmpl.reward_batch(x, u, self._ref[rows], params), tmpl.terminated_batch(x, params)

    def step(self, actions: npt.ArrayLike) -> tuple[Array, Array, BoolArray, BoolArray, dict[str, Any]]:
        n = self.num_envs
        # Every env is stepped (views, no gathers); in next-step mode the envs that ended on the
        # previous step are then reset, and their step's reward and flags are dropped.
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        restart = (
            np.flatnonzero(self._autoreset) if next_step and self._autoreset.any() else np.zeros(0, dtype=np.int64)
        )
        rewards, terminated = self.step_rows(actions, self._every_row)
        truncated = self._k >= self.max_episode_steps if self.max_episode_steps is not None else np.zeros(n, dtype=bool)
        if len(restart):
            rewards[restart], terminated[restart], truncated[restart] = 0.0, False, False
            self._reset_rows(restart, {})
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and np.any(done):
            final_obs, final_info = self._obs(), self._info()
            self._reset_rows(np.flatnonzero(done), {})
            obs, info = self._obs(), self._info()
            info["final_obs"] = np.array([final_obs[i] if d else None for i, d in enumerate(done)], dtype=object)
            info["_final_obs"] = done.copy()
            info["final_info"] = {k: v for k, v in final_info.items()}
            info["_final_info"] = done.copy()
            return obs, rewards, terminated, truncated, info
        self._autoreset = done
        return self._obs(), rewards, terminated, truncated, self._info()


def saturate_actions(
    actions: npt.ArrayLike, n: int, low: Array, high: Array, rows: IntArray | slice = slice(None)
) -> tuple[Array, Array]:
    """The actions of the envs ``rows`` (of ``n``) clipped to ``[low, high]``, and whether each was clipped.

    ``actions`` (n, m); a wrong size or a non-finite action of a row raises
    :class:`ActionError` naming that env (the checks of :func:`check_actions`).
    """
    a = _action_rows(actions, n, low.size)[rows]
    u, saturated = np.empty(a.shape), np.empty(a.shape[0], dtype=bool)
    if _saturate(a, low, high, u, saturated) >= 0:
        raise _non_finite(a, None if isinstance(rows, slice) else np.asarray(rows))
    return u, saturated


@numba.njit(cache=True)
def _saturate(a: Array, low: Array, high: Array, u: Array, saturated: Array) -> int:
    """``u = min(max(a, low), high)`` (np.clip's arithmetic) row by row, ``saturated`` whether a row was
    clipped; returns the first row with a non-finite action (-1: none)."""
    for b in range(a.shape[0]):
        clipped = False
        for j in range(a.shape[1]):
            v = a[b, j]
            if not np.isfinite(v):
                return b
            w = min(max(v, low[j]), high[j])
            u[b, j] = w
            clipped = clipped or w != v
        saturated[b] = clipped
    return -1


@numba.njit(cache=True)
def _joined(y: Array, e: Array, r: Array) -> Array:
    """``np.concatenate([y, e, r], axis=1)`` in one loop (NumPy's strided copies of a few columns are slow)."""
    ny, ne = y.shape[1], e.shape[1]
    out = np.empty((y.shape[0], ny + ne + r.shape[1]))
    for b in range(y.shape[0]):
        for j in range(ny):
            out[b, j] = y[b, j]
        for j in range(ne):
            out[b, ny + j] = e[b, j]
        for j in range(r.shape[1]):
            out[b, ny + ne + j] = r[b, j]
    return out


@numba.njit(cache=True)
def _cost(h: Array) -> Array:
    """``info["cost"]``: 1.0 where a barrier value of the row is negative or NaN (unsafe), else 0.0."""
    out = np.empty(h.shape[0])
    for b in range(h.shape[0]):
        out[b] = 1.0 if unsafe_row(h, b) else 0.0
    return out


@numba.njit(cache=True)
def unsafe_row(h: Array, b: int) -> bool:
    """Whether row ``b`` of barrier values ``h`` (B, k) has a value that is negative or not a number: the
    state is unsafe (``safe_envs.barrier.margin(h[b]) < 0``). Compiled, for other compiled loops."""
    unsafe = False
    for j in range(h.shape[1]):
        unsafe |= not h[b, j] >= 0.0
    return unsafe


def check_actions(actions: npt.ArrayLike, n: int, m: int) -> Array:
    """The actions of ``n`` envs as an (n, m) float array; a wrong size or a non-finite action raises
    :class:`ActionError` naming the first bad env."""
    if type(actions) is np.ndarray and actions.dtype == np.float64 and actions.shape == (n, m):
        a = actions  # (the usual case: nothing to convert or reshape)
    else:
        a = _action_rows(actions, n, m)
    if _first_non_finite(a) < 0:
        return a
    raise _non_finite(a)


@numba.njit(cache=True)
def _first_non_finite(a: Array) -> int:
    """The first row of ``a`` (n, m) with an entry that is not finite; -1: none (one loop, no temporaries)."""
    for b in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not np.isfinite(a[b, j]):
                return b
    return -1


def _action_rows(actions: npt.ArrayLike, n: int, m: int) -> Array:
    """``actions`` as an (n, m) float array; another size raises :class:`ActionError`."""
    a = action_array(actions, "actions")
    if a.size != n * m:
        raise ActionError(f"actions must have shape ({n}, {m}), got shape {a.shape}")
    return a.reshape(n, m)


def _non_finite(a: Array, envs: Array | None = None) -> ActionError:
    """The error naming the first row of ``a`` with a non-finite action (``envs``: the env of each row)."""
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    i = int(bad[0])
    env = i if envs is None else int(envs[i])
    return ActionError(f"actions must be finite: env {env} (of {bad.size} with non-finite actions) got {a[i].tolist()}")


def make_vector_env(entry_point: str, num_envs: int = 1, **kwargs: Any) -> SafeControlVectorEnv:
    """The vector env of the scalar env at ``entry_point`` (``"module:Class"``): the ``vector_entry_point``."""
    mod, _, cls = entry_point.partition(":")
    env_cls = getattr(importlib.import_module(mod), cls)
    if not (isinstance(env_cls, type) and issubclass(env_cls, SafeControlEnv)):
        raise ParameterError(f"{entry_point!r} is not a SafeControlEnv")
    if kwargs.get("render_mode", None) is not None:
        raise ParameterError("the vector envs do not render: drop render_mode (render one env with gym.make)")
    kwargs.pop("render_mode", None)
    return SafeControlVectorEnv(env_cls, num_envs, **kwargs)
