"""The SB3 algorithms a training config names, the certified-replay variant, and what a run folder saved."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm

__all__ = ["ALGOS", "with_certified_replay", "load_obs_rms"]

#: a config's ``algo`` -> the SB3 class (sb3-contrib's TQC, TRPO and ARS when it is installed)
ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3, "a2c": A2C, "ddpg": DDPG}
try:  # optional: sb3-contrib's algorithms when installed
    import sb3_contrib

    ALGOS.update({"tqc": sb3_contrib.TQC, "trpo": sb3_contrib.TRPO, "ars": sb3_contrib.ARS})
except ImportError:  # pragma: no cover - depends on the environment
    pass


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
