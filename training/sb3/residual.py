r"""Residual policies: the agent learns a bounded correction of the config's nominal law (``baseline``).

Residual policy learning (Silver et al. 2018, arXiv:1812.06298; Johannink et al. 2019, arXiv:1812.03201).
At every plant step the action sent to the shield is

.. math::

    u = \mathrm{clip}\big(u_{law}(o) + s \, \tfrac{u_{max} - u_{min}}{2} \, a,\; u_{min},\; u_{max}\big)

with :math:`o` the plant's observation at that step, :math:`a \in [-1, 1]^m` the agent's action (held over
the action repeat) and :math:`s` the residual's ``scale`` (a fraction of the half range). The law runs at
every plant step with its own memory (the Smith predictor's PI, the SMC's clock), reset with the episode.
The agent observes the plant's observation unchanged: every law here is a function of it (and of its own
memory), so the law's action adds nothing the network could not compute, and the observation keeps the
same meaning with and without a residual.

The network starts at the law: :func:`start_at_law` zeroes the last layer of the actor's mean, so that its
deterministic action is 0 (the first evaluation is the law's), and sets a small initial spread
(``log_std_init``) so that exploration starts near the law.

* :class:`ResidualSpec`: the config's ``residual: {scale, log_std_init}``;
* :class:`ResidualAction`: the scalar wrapper (plant -> shield -> ResidualAction -> ActionRepeat);
* :class:`LawBatch`: the law for the N envs of the native vector env (:class:`NativeVecEnv`);
* :func:`start_at_law`: the SB3 model's actor set to output the law.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from safe_envs.errors import ActionError, ParameterError, checked_number, unknown_names
from safe_envs.types import Array, BoolArray, IntArray
from training.policies.base import policy_actor

__all__ = ["ResidualSpec", "ResidualAction", "LawBatch", "residual_action", "start_at_law"]

#: the largest ``scale``: at 2 the residual alone spans the whole action range from any law action
MAX_SCALE = 2.0


@dataclass(frozen=True)
class ResidualSpec:
    """A config's ``residual:`` section.

    ``scale``: the residual's reach, a fraction of each input's half range, in (0, 2];
    ``log_std_init``: the initial log standard deviation of the agent's exploration (PPO, A2C, SAC), in the
    agent's [-1, 1] units, in [-20, 2]."""

    scale: float = 0.2
    log_std_init: float = -1.5  # (the shipped configs' value: the one measured)

    @classmethod
    def from_dict(cls, d: Any, source: str = "residual") -> ResidualSpec:
        if not isinstance(d, Mapping):
            raise ParameterError(f"{source}: residual must be a mapping {{scale: ..., log_std_init: ...}}, got {d!r}")
        names = [f.name for f in dataclasses.fields(cls)]
        if set(d) - set(names):
            raise unknown_names(f"residual key(s) in {source}:", set(d) - set(names), names)
        spec = cls(**d)
        scale = checked_number(spec.scale, f"{source}: residual scale", low=0.0, open_low=True, high=MAX_SCALE)
        log_std = checked_number(spec.log_std_init, f"{source}: residual log_std_init", low=-20.0, high=2.0)
        return dataclasses.replace(spec, scale=scale, log_std_init=log_std)


def residual_action(u_law: Array, a: Array, low: Array, high: Array, scale: float) -> Array:
    """The action sent to the shield: ``clip(u_law + scale * (high - low) / 2 * a, low, high)`` (the module's
    equation), elementwise; ``u_law`` and ``a`` of the same shape, (m,) or (N, m)."""
    return np.minimum(np.maximum(u_law + (0.5 * scale) * (high - low) * a, low), high)


def _residual_of(action: Any, m: int) -> Array:
    """The agent's residual as an (m,) float array in [-1, 1]; another size or a non-finite entry raises
    :class:`ActionError` naming it."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.size != m or not np.all(np.isfinite(a)):
        raise ActionError(f"the residual must be {m} finite numbers in [-1, 1], got {np.asarray(action).tolist()!r}")
    return np.clip(a, -1.0, 1.0)


class ResidualAction(gym.Wrapper[Any, Any, Any, Any]):
    """The agent's action in [-1, 1]^m as a residual on ``law`` (see the module docstring).

    ``law``: a callable observation -> action with ``reset()`` (:class:`training.policies.base.policy_actor`
    of a nominal law); it is called at every step on the observation the wrapped env returned last, and
    reset with the env. ``info["residual"]`` holds the law's action and the action sent (plant units)."""

    def __init__(self, env: gym.Env, law: Any, scale: float) -> None:
        box = env.action_space
        if not isinstance(box, gym.spaces.Box):
            raise ParameterError(f"a residual needs a Box action space, got {box}")
        scale = checked_number(scale, "residual scale", low=0.0, open_low=True, high=MAX_SCALE)
        if not (callable(law) and callable(getattr(law, "reset", None))):
            raise ParameterError(f"the residual's law must be a callable with reset(), got {law!r}")
        super().__init__(env)
        self.law, self.scale = law, float(scale)
        self._low = np.asarray(box.low, dtype=np.float64).reshape(-1)
        self._high = np.asarray(box.high, dtype=np.float64).reshape(-1)
        self._shape = box.shape
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=box.shape, dtype=np.float64)  # (as the plants)
        self._obs: Any = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.law.reset()
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step(): the law acts on the last observation")
        a = _residual_of(action, self._low.size)
        u_law = np.asarray(self.law(self._obs), dtype=np.float64).reshape(-1)
        u = residual_action(u_law, a, self._low, self._high, self.scale)
        obs, reward, terminated, truncated, info = self.env.step(u.reshape(self._shape))
        self._obs = obs
        info = dict(info)
        info["residual"] = {"law_action": u_law, "action": u}
        return obs, reward, terminated, truncated, info


class LawBatch:
    """A nominal law for the N envs of a vector env whose episodes end one by one.

    ``make()`` builds one :class:`policy_actor`. A law with no memory and a vectorized ``act_batch``
    (``stateless_batch``, no lower level) serves every env as one instance; any other has one instance per
    env, reset with that env's episode."""

    def __init__(self, make: Callable[[], policy_actor], n: int) -> None:
        first = make()
        self.shared = first.policy if first.lower is None and first.policy.stateless_batch else None
        self.laws = [] if self.shared is not None else [first] + [make() for _ in range(n - 1)]
        self.n = int(n)

    def __call__(self, obs: Array, rows: IntArray) -> Array:
        """The law's actions (len(rows), m) for the envs ``rows`` from their observations ``obs`` (N, obs_dim)."""
        if self.shared is not None:
            return np.asarray(self.shared.act_batch(np.asarray(obs[rows], dtype=np.float64)), dtype=np.float64)
        return np.stack([np.asarray(self.laws[i](obs[i]), dtype=np.float64).reshape(-1) for i in rows])

    def reset(self, mask: BoolArray | None = None) -> None:
        """Reset the memory of the envs where ``mask`` is true (every env without a mask)."""
        for i, law in enumerate(self.laws):
            if mask is None or mask[i]:
                law.reset()


def start_at_law(model: BaseAlgorithm, log_std_init: float) -> None:
    """Set the actor of ``model`` so that its deterministic action is 0 (the residual starts at the law):
    the last linear layer of the action mean zeroed (weights and bias; its gradients are not zero, so it
    learns), and the exploration's log standard deviation set to ``log_std_init`` where the policy has one
    (PPO and A2C's state-independent ``log_std``; SAC's ``log_std`` layer: zero weights, that bias). TD3 and
    DDPG explore by their action noise; their target actor is copied from the actor."""
    policy: Any = model.policy
    with th.no_grad():
        if hasattr(policy, "action_net"):  # on-policy ActorCriticPolicy
            _zero(_last_linear(policy.action_net))
            log_std = getattr(policy, "log_std", None)
            if isinstance(log_std, th.nn.Parameter):
                log_std.fill_(log_std_init)
            return
        actor = getattr(policy, "actor", None)
        if actor is None or not hasattr(actor, "mu"):
            raise ParameterError(f"a residual needs an actor with a mean output; {type(model).__name__} has none")
        _zero(_last_linear(actor.mu))
        log_std = getattr(actor, "log_std", None)
        if isinstance(log_std, th.nn.Linear):
            log_std.weight.zero_()
            log_std.bias.fill_(log_std_init)
        target = getattr(policy, "actor_target", None)
        if target is not None:
            target.load_state_dict(actor.state_dict())


def _last_linear(module: th.nn.Module) -> th.nn.Linear:
    layers = [m for m in module.modules() if isinstance(m, th.nn.Linear)]
    if not layers:
        raise ParameterError(f"the actor's mean has no linear layer: {module}")
    return layers[-1]


def _zero(layer: th.nn.Linear) -> None:
    layer.weight.zero_()
    if layer.bias is not None:
        layer.bias.zero_()
