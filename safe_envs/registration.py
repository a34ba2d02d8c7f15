"""Registration of the thesis plants with Gymnasium (namespace ``safe_envs``)."""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from safe_envs.errors import ParameterError

__all__ = ["EnvEntry", "ENVS", "register_envs", "register_plant", "env_spec"]


@dataclass(frozen=True)
class EnvEntry:
    """One registered environment: entry point, episode length and what the README table shows."""

    entry_point: str
    max_episode_steps: int
    section: str
    limit: str


ENVS: dict[str, EnvEntry] = {
    "safe_envs/ReactionWheelPendulum-v0": EnvEntry(
        "safe_envs.reaction_wheel:ReactionWheelPendulumEnv", 10_000, "6.1", "|alpha| <= 0.087 rad"
    ),
    "safe_envs/FurutaPendulum-v0": EnvEntry(
        "safe_envs.furuta:FurutaPendulumEnv", 10_000, "6.2", "|theta1| <= 0.061 rad"
    ),
    "safe_envs/Maglev-v0": EnvEntry("safe_envs.maglev:MaglevEnv", 20_000, "6.3", "r_j in r_jrs +/- 0.01 m, j = 1..3"),
    "safe_envs/AdaptiveCruise-v0": EnvEntry(
        "safe_envs.adaptive_cruise:AdaptiveCruiseEnv", 6_000, "6.4.3", "x_r - 1.8 v_h >= 0"
    ),
    "safe_envs/AdaptiveCruisePedals-v0": EnvEntry(
        "safe_envs.cruise_pedals:AdaptiveCruisePedalsEnv", 6_000, "6.4.3", "x_r - 1.8 v_h >= 0"
    ),
    "safe_envs/CruiseDelay-v0": EnvEntry("safe_envs.cruise_delay:CruiseDelayEnv", 240, "6.4.2", "x_r - 1.8 v_h >= 0"),
}


def register_plant(env_id: str, entry_point: str, max_episode_steps: int | None = None, **kwargs: Any) -> None:
    """Register a :class:`safe_envs.base.SafeControlEnv` subclass at ``entry_point`` (``"module:Class"``) with
    Gymnasium, with its native vector env as ``vector_entry_point`` (``gym.make_vec(env_id, n,
    vectorization_mode="vector_entry_point")``); once (an id already registered is left as it is). ``kwargs``
    go to ``gym.register`` (e.g. ``kwargs`` of the env's constructor)."""
    from safe_envs.vector import make_vector_env

    if env_id not in gym.registry:
        gym.register(
            id=env_id,
            entry_point=entry_point,
            vector_entry_point=functools.partial(make_vector_env, entry_point),
            max_episode_steps=max_episode_steps,
            **kwargs,
        )


def env_spec(env_id: str) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, which may name the module that registers it as ``gym.make`` allows
    (``"cart_pole_track:examples/CartPoleTrack-v0"``: the module is imported first); a
    :class:`ParameterError` naming the id when it is not registered."""
    module, _, name = env_id.rpartition(":") if ":" in env_id else ("", "", env_id)
    if module:
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise ParameterError(f"env id {env_id!r}: cannot import its module {module!r} ({e})") from e
    spec = gym.registry.get(name)
    if spec is None:
        raise ParameterError(f"unknown env id {env_id!r} (not registered with Gymnasium)")
    return spec


def register_envs() -> None:
    """Register every plant of :data:`ENVS` once (idempotent), with its native vector env."""
    for env_id, e in ENVS.items():
        register_plant(env_id, e.entry_point, e.max_episode_steps)
