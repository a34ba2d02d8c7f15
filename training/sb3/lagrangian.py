r"""A constrained-RL baseline on Stable-Baselines3: the Lagrangian method (PPO-Lagrangian).

We follow Ray, Achiam and Amodei (2019), *Benchmarking Safe Exploration in Deep Reinforcement Learning*
(the PPO-Lagrangian of Safety Gym), in its penalized-reward form. The agent maximizes the return of

.. math:: r_t - \lambda\, c_t,

with :math:`c_t` the violating plant steps of agent step t (the training stack's cost: ``h < 0``), and the
multiplier :math:`\lambda \ge 0` follows the constraint :math:`J_c \le d` on the expected episode cost by
projected gradient ascent, once per rollout:

.. math:: \lambda \leftarrow \max\big(0,\ \lambda + \eta_\lambda (\bar J_c - d)\big),

:math:`\bar J_c` the mean cost of the episodes that ended during the rollout (no update when none did).
The shield is not involved: this is what a reader compares a shield against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from safe_envs.errors import ParameterError, is_real
from training.sb3.wrappers import step_cost

__all__ = ["LagrangeMultiplier", "LagrangianPenalty", "LagrangianCallback"]


class LagrangeMultiplier:
    """:math:`\\lambda` and its update (see the module docstring).

    Parameters
    ----------
    cost_limit : d, the episode cost allowed (violating plant steps per episode, >= 0; default 0).
    lr : :math:`\\eta_\\lambda`, the multiplier's step per unit of cost above the limit (> 0).
    initial : the starting multiplier (>= 0).
    """

    def __init__(self, cost_limit: float = 0.0, lr: float = 0.05, initial: float = 0.0) -> None:
        for name, v, low_ok in (("cost_limit", cost_limit, True), ("lr", lr, False), ("initial", initial, True)):
            if not (is_real(v) and math.isfinite(v) and (v >= 0 if low_ok else v > 0)):
                raise ParameterError(
                    f"lagrangian {name} must be a finite number {'>= 0' if low_ok else '> 0'}, got {v!r}"
                )
        self.cost_limit, self.lr, self.value = float(cost_limit), float(lr), float(initial)

    def update(self, episode_costs: Sequence[float]) -> float:
        """One projected ascent step from the costs of the episodes that ended; the new multiplier."""
        if len(episode_costs):
            self.value = max(0.0, self.value + self.lr * (float(np.mean(episode_costs)) - self.cost_limit))
        return self.value


def step_costs(infos: Sequence[dict[str, Any]]) -> np.ndarray:
    """The cost of each env's last agent step (:func:`training.sb3.wrappers.step_cost`)."""
    return np.array([step_cost(i) for i in infos])


class LagrangianPenalty(VecEnvWrapper):
    """Rewards minus :math:`\\lambda c` per agent step; keeps the costs of the episodes that end (read from
    ``info["episode_cost"]`` at the episode's last step) for the multiplier's update."""

    def __init__(self, venv: VecEnv, multiplier: LagrangeMultiplier) -> None:
        super().__init__(venv)
        self.multiplier = multiplier
        self.finished: list[float] = []

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        penalized = (rewards - self.multiplier.value * step_costs(infos)).astype(rewards.dtype)
        self.finished += [float(info.get("episode_cost", 0.0)) for info, d in zip(infos, dones) if d]
        return obs, penalized, dones, infos

    def pop_finished(self) -> list[float]:
        """The costs of the episodes that ended since the last call."""
        out, self.finished = self.finished, []
        return out


class LagrangianCallback(BaseCallback):
    """Updates the multiplier at the end of each rollout and logs ``lagrangian/multiplier`` and
    ``lagrangian/episode_cost`` (the mean cost of the rollout's finished episodes)."""

    def __init__(self, penalty: LagrangianPenalty, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.penalty = penalty

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        costs = self.penalty.pop_finished()
        value = self.penalty.multiplier.update(costs)
        self.logger.record("lagrangian/multiplier", value)
        if costs:
            self.logger.record("lagrangian/episode_cost", float(np.mean(costs)))
