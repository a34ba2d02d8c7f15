"""Wrappers for training with a shield: the fixed order, the intervention penalty, episode cost.

The order is fixed and documented (``make_training_env``)::

    plant env -> shield (physical units) -> InterventionPenalty (when its coefficient is not 0)
      -> ResidualAction (a residual on the nominal law, when the config has ``residual``)
      -> ActionRepeat(k) -> RescaleAction to [-1, 1] (CertifiedActionInfo) -> EpisodeCost -> Monitor -> VecEnv

so the shield certifies at every plant step while the agent may act every k
steps, the nominal law of a residual acts at every plant step, and the agent
sees normalized actions.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from stable_baselines3.common.monitor import Monitor

from safe_envs.errors import ParameterError, checked_number
from shields import ActionRepeat

__all__ = [
    "InterventionPenalty",
    "EpisodeCost",
    "CertifiedActionInfo",
    "make_training_env",
    "step_cost",
    "agent_scale",
]


def step_cost(info: dict[str, Any]) -> float:
    """The cost of one agent step from its ``info``: its violating plant steps (``info["action_repeat"]
    ["cost_sum"]`` behind an action repeat), else 1 when ``info["cost"] > 0``."""
    rep = info.get("action_repeat")
    return float(rep["cost_sum"]) if rep else float(info.get("cost", 0.0) > 0)


class InterventionPenalty(gym.Wrapper[Any, Any, Any, Any]):
    """reward - coef * ||certified - agent action|| (the shield's correction norm) at every plant step."""

    def __init__(self, env: gym.Env, coef: float) -> None:
        self.coef = checked_number(coef, "intervention_penalty", low=0.0)
        super().__init__(env)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        shield = info.get("shield")
        if shield is not None and self.coef:
            reward = float(reward) - self.coef * shield["correction_norm"]
        return obs, reward, terminated, truncated, info


class CertifiedActionInfo(gym.wrappers.RescaleAction):
    """RescaleAction to [-1, 1] that also reports the certified action in the agent's scale.

    ``info["certified_action_scaled"]``: the shield's output mapped back to [-1, 1]
    (for off-policy algorithms that store the certified action in their replay buffer).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env, min_action=np.float64(-1.0), max_action=np.float64(1.0))
        box = env.action_space
        if not isinstance(box, gym.spaces.Box):
            raise ParameterError(f"the agent's actions are rescaled from a Box action space, got {box}")
        self._lo = np.asarray(box.low, dtype=np.float64)
        self._width = np.asarray(box.high, dtype=np.float64) - self._lo

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        shield = info.get("shield")
        if shield is not None:
            u = np.asarray(shield["action_out"], dtype=np.float64)
            info["certified_action_scaled"] = agent_scale(u, self._lo, self._width)
        return obs, reward, terminated, truncated, info


def agent_scale(u: npt.NDArray[np.float64], low: npt.NDArray[np.float64], width: npt.NDArray[np.float64]) -> Any:
    """Plant actions ``u`` (..., m) in the agent's [-1, 1] (float32): the inverse of the rescaling from
    [-1, 1] to ``[low, low + width]``, clipped to [-1, 1] (``np.clip``'s values; its call costs more)."""
    return np.minimum(np.maximum(2.0 * (u - low) / width - 1.0, -1.0), 1.0).astype(np.float32)


class EpisodeCost(gym.Wrapper[Any, Any, Any, Any]):
    """Adds ``info["episode_cost"]`` (steps with cost > 0 so far) for the Monitor CSV."""

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.episode_cost = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.episode_cost += step_cost(info)
        info["episode_cost"] = self.episode_cost
        return obs, reward, terminated, truncated, info


def make_training_env(
    make_plant: Callable[[], gym.Env],
    make_shield: Callable[[gym.Env], gym.Env] | None,
    action_repeat: int = 1,
    intervention_penalty: float = 0.0,
    monitor_file: Path | None = None,
    make_residual: Callable[[gym.Env], gym.Env] | None = None,
) -> gym.Env:
    """One training env in the documented order (see the module docstring); ``make_residual`` wraps the
    (shielded) plant in its :class:`training.sb3.residual.ResidualAction`."""
    env = make_plant()
    if make_shield is not None:
        env = make_shield(env)
        if intervention_penalty:  # (a penalty of 0 changes nothing: no wrapper)
            env = InterventionPenalty(env, intervention_penalty)
    if make_residual is not None:
        env = make_residual(env)
    env = ActionRepeat(env, action_repeat)
    env = CertifiedActionInfo(env)
    env = EpisodeCost(env)
    return Monitor(env, filename=None if monitor_file is None else str(monitor_file), info_keywords=("episode_cost",))
