"""Registration of the thesis plants with Gymnasium (namespace ``safe_envs``)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym

__all__ = ["EnvEntry", "ENVS", "register_envs"]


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


def register_envs() -> None:
    """Register every plant once (idempotent), with its native vector env as ``vector_entry_point``."""
    from safe_envs.vector import make_vector_env

    for env_id, e in ENVS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=e.entry_point,
                vector_entry_point=functools.partial(make_vector_env, e.entry_point),
                max_episode_steps=e.max_episode_steps,
            )
