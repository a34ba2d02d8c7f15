"""ActionRepeat: the agent acts every k steps while the shield inside certifies at every step.

Wrapper order: agent -> ActionRepeat -> shield -> env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ParameterError, is_integer

__all__ = ["ActionRepeat"]


class ActionRepeat(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Repeat each action ``k`` times (stopping at the end of an episode).

    Returns the sum of the rewards, the last observation and the last step's
    ``info`` with ``info["cost"]`` the maximum of the costs over the repeated
    steps, and ``info["action_repeat"]``: ``steps`` taken, ``cost`` (max),
    ``cost_sum``, and, when a shield is inside, ``interventions`` and
    ``infeasible`` counted over the steps.
    """

    def __init__(self, env: gym.Env, k: int) -> None:
        if not is_integer(k) or k < 1:
            raise ParameterError(f"k must be an integer >= 1 (steps per agent action), got {k!r}")
        gym.utils.RecordConstructorArgs.__init__(self, k=k)  # env.spec names the wrapper with k
        gym.Wrapper.__init__(self, env)
        self.k = k

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        total = 0.0
        costs: list[float] = []
        interventions = infeasible = 0
        obs, terminated, truncated = None, False, False
        info: dict[str, Any] = {}
        n = 0
        while n < self.k and not (terminated or truncated):
            n += 1
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            costs.append(float(info.get("cost", 0.0)))
            shield = info.get("shield")
            if shield is not None:
                interventions += int(shield["intervened"])
                infeasible += int(not shield["feasible"])
        info = dict(info)
        info["cost"] = max(costs)
        info["action_repeat"] = {
            "steps": n,
            "cost": max(costs),
            "cost_sum": float(np.sum(costs)),
            "interventions": interventions,
            "infeasible": infeasible,
        }
        return obs, total, terminated, truncated, info
