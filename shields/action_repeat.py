"""ActionRepeat: the agent acts every k steps while the shield inside certifies at every step.

Wrapper order: agent -> ActionRepeat -> shield -> env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.errors import ParameterError, is_integer
from shields.wrapper import ShieldSteps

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
        #: a shield directly inside, stepped through its held steps: the action checked once, and the report
        #: built for the step returned only (the same trajectory, counts and last report as its plain steps)
        self._shield: ShieldSteps | None = (
            env if isinstance(env, ShieldSteps) and type(env).step is ShieldSteps.step else None
        )

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        shield = self._shield
        held = action if shield is None else shield.hold(action)
        total = 0.0
        costs: list[float] = []
        interventions = infeasible = 0
        obs, terminated, truncated = None, False, False
        info: dict[str, Any] = {}
        n = 0
        while n < self.k and not (terminated or truncated):
            n += 1
            if shield is None:
                obs, reward, terminated, truncated, info = self.env.step(action)
                report = info.get("shield")
                hit, ok = (False, True) if report is None else (report["intervened"], report["feasible"])
            else:
                obs, reward, terminated, truncated, info, hit, ok = shield.step_held(held, n == self.k)
            total += float(reward)
            costs.append(float(info.get("cost", 0.0)))
            interventions += int(hit)
            infeasible += int(not ok)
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
