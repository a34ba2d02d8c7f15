"""Stable-Baselines3 on the native vector env: a ``VecEnv`` with the training stack's semantics.

``vec_env: native`` in a training config trains on :class:`NativeVecEnv`, which
steps all ``n_envs`` plants with one NumPy call (and certifies all actions with
one :class:`shields.VectorShield` call) but keeps, env by env, what the
DummyVecEnv path does with its scalar wrappers (``training.wrappers``):

* the agent's action in [-1, 1] is rescaled to the plant's bounds as
  ``gymnasium.wrappers.RescaleAction`` does;
* with a residual (``law``, ``residual_scale``: :mod:`training.sb3.residual`) the action is instead a
  residual on the nominal law, which acts at every plant step on each env's observation;
* it is held for ``action_repeat`` plant steps (an env whose episode ends
  meanwhile waits for the others), the rewards summed, minus the intervention
  penalty times the correction norm at every plant step;
* ``info`` carries ``cost``, ``h``, ``t``, ``action_repeat`` (steps, cost, cost_sum,
  interventions, infeasible), ``shield`` (the last plant step's ``intervened``
  and ``correction_norm``), ``certified_action_scaled`` and ``episode_cost``;
* episodes end by termination or after ``max_episode_steps`` plant steps; the env
  resets at once and ``info["terminal_observation"]`` holds the last observation
  (SB3's convention). Wrap it in ``VecMonitor`` for the episode statistics.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numba
import numpy as np
from gymnasium.wrappers.utils import rescale_box
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvObs, VecEnvStepReturn

from safe_envs.errors import ParameterError, checked_number
from safe_envs.types import Array, BoolArray, IntArray
from safe_envs.vector import SafeControlVectorEnv, unsafe_row
from shields import VectorShield
from shields.vector import ShieldTally
from training.sb3.residual import MAX_SCALE, LawBatch, residual_action
from training.sb3.wrappers import agent_scale

__all__ = ["NativeVecEnv"]


class NativeVecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a :class:`SafeControlVectorEnv`, optionally shielded (see the module docstring)."""

    def __init__(
        self,
        venv: SafeControlVectorEnv,
        shield: VectorShield | None = None,
        action_repeat: int = 1,
        intervention_penalty: float = 0.0,
        max_episode_steps: int | None = None,
        law: LawBatch | None = None,
        residual_scale: float | None = None,
    ) -> None:
        if (law is None) != (residual_scale is None):
            raise ParameterError("a residual needs both the law and residual_scale, or neither")
        self.law, self.scale = law, None
        if residual_scale is not None:
            self.scale = checked_number(residual_scale, "residual_scale", low=0.0, open_low=True, high=MAX_SCALE)
        self.base = venv
        self.shield = shield
        self.k = int(checked_number(action_repeat, "action_repeat", integer=True, low=1))
        self.coef = checked_number(intervention_penalty, "intervention_penalty", low=0.0)
        self.max_episode_steps = max_episode_steps
        box = venv.single_action_space
        scaled, _, self._to_plant = rescale_box(box, -1.0, 1.0)  # type: ignore[arg-type]
        self._lo = np.asarray(box.low, dtype=np.float64)  # type: ignore[attr-defined]
        self._width = np.asarray(box.high, dtype=np.float64) - self._lo  # type: ignore[attr-defined]
        self._hi = self._lo + self._width
        super().__init__(venv.num_envs, venv.single_observation_space, scaled)
        self._actions: Array = np.zeros((venv.num_envs,) + box.shape)  # type: ignore[operator]
        self._episode_cost = np.zeros(venv.num_envs)

    # ----------------------------------------------------------- VecEnv API
    def reset(self) -> VecEnvObs:
        """Reset every env with its seed and its options (SB3's ``seed`` / ``set_options``, used once), one
        call of the vector env per distinct options."""
        seeds = [s for s in self._seeds] if any(s is not None for s in self._seeds) else None
        groups: list[tuple[dict[str, Any], list[int]]] = []
        for i, options in enumerate(self._options):
            for given, rows in groups:
                if given == options:
                    rows.append(i)
                    break
            else:
                groups.append((options, [i]))
        for options, rows in groups:
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[rows] = True
            self.base.reset(seed=seeds, options={**options, "reset_mask": mask})
        self._reset_seeds()
        self._reset_options()
        self._episode_cost[:] = 0.0
        if self.law is not None:
            self.law.reset()
        return self.base.observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        n = self.num_envs
        a = np.asarray(self._actions, dtype=np.float64).reshape(n, -1)
        every = np.arange(n)
        if self.law is not None:  # (the residuals, held over the agent step)
            a = np.clip(a, -1.0, 1.0)
        u = self._to_plant(a) if self.law is None else self._residual(a, every)
        reward, cost_max, cost_sum = np.zeros(n), np.zeros(n), np.zeros(n)
        steps = np.zeros(n, dtype=np.int64)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        shield = self.shield
        tally = shield.tally(u) if shield is not None else ShieldTally(u)  # (no shield: counts stay 0)
        active = np.ones(n, dtype=bool)
        top = -1 if self.max_episode_steps is None else self.max_episode_steps
        for j in range(self.k):
            rows = every if active.all() else np.flatnonzero(active)  # the envs still in this agent step
            if rows.size == 0:
                break
            if j and self.law is not None:  # (the law acts at every plant step: its action at step 0 is u)
                held = tally.actions if shield is not None else u
                held[rows] = self._residual(a[rows], rows)
            if shield is not None:
                r, term = shield.step_tallied(rows, tally)
                r = r - self.coef * tally.correction[rows] if self.coef else r
            else:
                r, term = self.base.step_rows(u, rows)
            _tally_period(rows, r, self.base.barrier_values(), reward, cost_max, cost_sum, steps)
            _tally_ends(rows, term, self.base.elapsed_steps, top, terminated, truncated, active)
        self._episode_cost += cost_sum
        obs = self.base.observations()
        h, t = self.base.barrier_values(), self.base.t
        scaled = agent_scale(tally.certified, self._lo, self._width)
        infos: list[dict[str, Any]] = []
        for i in range(n):
            info: dict[str, Any] = {
                "cost": float(cost_max[i]),
                "h": h[i],
                "t": float(t[i]),
                "action_repeat": {
                    "steps": int(steps[i]),
                    "cost": float(cost_max[i]),
                    "cost_sum": float(cost_sum[i]),
                    "interventions": int(tally.interventions[i]),
                    "infeasible": int(tally.infeasible[i]),
                },
                "episode_cost": float(self._episode_cost[i]),
            }
            if shield is not None:
                info["shield"] = {
                    "intervened": bool(tally.intervened[i]),
                    "correction_norm": float(tally.correction[i]),
                }
                if self.law is None:  # (a residual's certified action has no agent scale)
                    info["certified_action_scaled"] = scaled[i]
            infos.append(info)
        done = terminated | truncated
        if np.any(done):
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            self.base.reset(options={"reset_mask": done})
            self._episode_cost[done] = 0.0
            if self.law is not None:
                self.law.reset(done)
            obs = self.base.observations()
        return obs, reward.astype(np.float32), done, infos

    def _residual(self, a: Array, rows: IntArray) -> Array:
        """The actions sent to the shield by the envs ``rows``: the residuals ``a`` (len(rows), m) on the law's
        actions at their current observations."""
        assert self.law is not None and self.scale is not None
        law = self.law(self.base.observations(), rows)
        return residual_action(law, a, self._lo, self._hi, self.scale)

    def close(self) -> None:
        return None

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.base.template, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise ParameterError(f"NativeVecEnv shares one template env: cannot set {attr_name!r} per env")

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [getattr(self.base.template, method_name)(*args, **kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)


@numba.njit(cache=True)
def _tally_period(
    rows: IntArray, r: Array, h: Array, reward: Array, cost_max: Array, cost_sum: Array, steps: IntArray
) -> None:
    """One plant step of the envs ``rows`` into the agent step's sums: ``reward[i] += r[j]``; the step's cost
    1.0 where a barrier value ``h[i]`` (N, k) is negative or not a number (``margin(h) < 0``), its maximum
    and its sum; one more step."""
    for j in range(rows.size):
        i = rows[j]
        cost = 1.0 if unsafe_row(h, i) else 0.0
        reward[i] += r[j]
        cost_max[i] = max(cost_max[i], cost)
        cost_sum[i] += cost
        steps[i] += 1


@numba.njit(cache=True)
def _tally_ends(
    rows: IntArray,
    term: BoolArray,
    elapsed: IntArray,
    top: int,
    terminated: BoolArray,
    truncated: BoolArray,
    active: BoolArray,
) -> None:
    """The envs ``rows`` whose episode ended at this plant step (``term[j]``, or ``elapsed[i]`` periods
    reaching ``top``, -1: no limit) are marked terminated or truncated and leave the agent step."""
    for j in range(rows.size):
        i = rows[j]
        trunc = top >= 0 and elapsed[i] >= top
        terminated[i] |= term[j]
        truncated[i] |= trunc
        if term[j] or trunc:
            active[i] = False
