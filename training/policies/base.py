"""The interface every nominal law shares with Stable-Baselines3 models."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from safe_envs.types import Array

__all__ = ["NominalPolicy", "policy_actor"]


class NominalPolicy:
    """Base of the thesis's nominal laws.

    ``predict`` has Stable-Baselines3's signature, so evaluation code treats an
    SB3 model and a nominal law alike; a batch of observations (leading axis)
    gives a batch of actions. Laws with memory reset it in :meth:`reset` (and
    when ``episode_start`` is true).
    """

    def predict(
        self,
        observation: npt.ArrayLike,
        state: Any = None,
        episode_start: npt.ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, Any]:
        obs = np.asarray(observation, dtype=np.float64)
        if episode_start is not None and np.any(episode_start):
            self.reset()
        if obs.ndim == 2:
            return np.stack([self.act(o) for o in obs]), state
        return self.act(obs), state

    #: whether :meth:`act_batch` is vectorized and the law has no memory (one instance serves N envs)
    stateless_batch: bool = False

    def act(self, obs: Array) -> Array:
        """The action for one observation."""
        raise NotImplementedError

    def act_batch(self, obs: Array) -> Array:
        """The actions for a batch of observations (N, obs_dim) (default: :meth:`act` row by row)."""
        return np.stack([self.act(o) for o in obs])

    #: whether the law's only memory is its clock and :meth:`act_batch_at` is vectorized: one instance
    #: serves N envs that started together
    clocked_batch: bool = False

    def act_batch_at(self, obs: Array, k: int) -> Array:
        """The actions for N envs (N, obs_dim) at their ``k``-th call since reset, all at once."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the memory of the previous episode (none by default)."""


class policy_actor:  # noqa: N801  (used as a function)
    """A nominal law as an actor; its ``reset`` resets the law (and the lower level, if any).

    With ``lower`` (the ACC's pedal controller), the law's action is its desired
    acceleration handed to the lower level. ``accelerations`` records the desired
    acceleration a_h* (m/s^2) of each step when the law reports one.
    """

    def __init__(self, policy: Any, lower: Any = None) -> None:
        self.policy, self.lower = policy, lower
        self.accelerations: list[float] = []

    def reset(self) -> None:
        self.policy.reset()
        if self.lower is not None:
            self.lower.reset()
        self.accelerations = []

    def __call__(self, obs: Array) -> Any:
        u, _ = self.policy.predict(obs)
        if hasattr(self.policy, "desired_acceleration"):
            a_ref = self.policy.desired_acceleration(obs, u)
            self.accelerations.append(a_ref)
            if self.lower is not None:
                u = self.lower(float(obs[self.policy.n]), a_ref)
        return u
