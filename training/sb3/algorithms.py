"""The SB3 algorithms a training config names, the certified-replay variant, and what a run folder saved."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from safe_envs.errors import ParameterError, is_real

__all__ = ["ALGOS", "NOISE_TYPES", "algorithm_kwargs", "with_certified_replay", "load_obs_rms"]

#: a config's ``algo`` -> the SB3 class (sb3-contrib's TQC, TRPO and ARS when it is installed)
ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3, "a2c": A2C, "ddpg": DDPG}
try:  # optional: sb3-contrib's algorithms when installed
    import sb3_contrib

    ALGOS.update({"tqc": sb3_contrib.TQC, "trpo": sb3_contrib.TRPO, "ars": sb3_contrib.ARS})
except ImportError:  # pragma: no cover - depends on the environment
    pass


#: rl-zoo3's ``noise_type`` values: the exploration noise added to an off-policy agent's actions (TD3, DDPG)
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")


def algorithm_kwargs(hyperparams: dict[str, Any], action_dim: int) -> dict[str, Any]:
    """The keyword arguments of the SB3 class from a config's ``hyperparams``: rl-zoo3's ``noise_type`` and
    ``noise_std`` (the same std for every action entry, in the agent's [-1, 1] units) become
    ``action_noise``; every other key is passed as it is."""
    kw = dict(hyperparams)
    kind, std = kw.pop("noise_type", None), kw.pop("noise_std", None)
    if kind is None:
        if std is not None:
            raise ParameterError(f"noise_std {std!r} needs a noise_type, one of {list(NOISE_TYPES)}")
        return kw
    if kind not in NOISE_TYPES:
        raise ParameterError(f"noise_type must be one of {list(NOISE_TYPES)}, got {kind!r}")
    if not (is_real(std) and std > 0):
        raise ParameterError(f"noise_std must be a positive number with noise_type {kind!r}, got {std!r}")
    noise = NormalActionNoise if kind == "normal" else OrnsteinUhlenbeckActionNoise
    kw["action_noise"] = noise(mean=np.zeros(action_dim), sigma=float(std) * np.ones(action_dim))
    return kw


def with_certified_replay(algo: type[BaseAlgorithm]) -> type[BaseAlgorithm]:
    """An off-policy algorithm whose replay buffer stores the certified action instead of the agent's."""

    class Certified(algo):  # type: ignore[misc, valid-type]
        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):  # type: ignore[no-untyped-def]
            certified = [info.get("certified_action_scaled") for info in infos]
            if all(c is not None for c in certified):
                buffer_action = np.stack(certified).astype(buffer_action.dtype)
            return super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    Certified.__name__ = f"Certified{algo.__name__}"
    return Certified


def load_obs_rms(run_dir: Path) -> Any:
    """The observation statistics saved with a normalized run (None when it was not normalized)."""
    path = Path(run_dir) / "vecnormalize.pkl"
    if not path.exists():
        return None
    with open(path, "rb") as f:
        return pickle.load(f).obs_rms
