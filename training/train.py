"""``shieldgym train``: Stable-Baselines3 agents trained with the shield active from the first step.

Configs are in rl-zoo3's shape (``configs/train/*.yaml``): the algorithm, its
hyperparameters and ``policy_kwargs``, ``n_envs``, ``normalize``, the env and its
arguments, the shield (or none), the total timesteps, the seed and the
evaluation frequency. Unknown keys are errors.

The output folder holds ``config.yaml`` (the exact config used), ``model.zip``,
``checkpoints/``, ``vecnormalize.pkl`` (when normalizing), ``tb/`` (TensorBoard),
``monitor/`` (Monitor CSVs, with the episode cost) and ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.barrier import margin
from safe_envs.errors import ParameterError
from shields.errors import ShieldInfeasibleWarning
from training.configs import config_fields
from training.wrappers import make_training_env

__all__ = ["TrainConfig", "SafetyCallback", "train", "load_train_config", "ALGOS", "make_shield_factory"]

ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3, "a2c": A2C, "ddpg": DDPG}
try:  # optional: sb3-contrib's algorithms when installed
    import sb3_contrib

    ALGOS.update({"tqc": sb3_contrib.TQC, "trpo": sb3_contrib.TRPO, "ars": sb3_contrib.ARS})
except ImportError:  # pragma: no cover - depends on the environment
    pass


@dataclass
class TrainConfig:
    """A training run (rl-zoo3 shape)."""

    env_id: str
    algo: str = "ppo"
    n_timesteps: int = 100_000
    seed: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    shield: dict[str, Any] | None = None
    policy: str = "MlpPolicy"
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    n_envs: int = 1
    vec_env: str = "dummy"  # "dummy", "subproc" or "native" (the plants' NumPy vector env)
    normalize: bool = False
    action_repeat: int = 1  # plant steps per agent action (the shield certifies every plant step)
    max_episode_seconds: float | None = None  # episode length (default: the env's registered one)
    intervention_penalty: float = 0.0
    replay_action: str = "agent"  # off-policy: store the "agent" action or the "certified" one
    eval_freq: int = 0  # agent steps between checkpoints (0: none)
    baseline: dict[str, Any] | None = None  # the nominal law to compare with (shieldgym compare)
    notes: str = ""

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> TrainConfig:
        raw = config_fields(cls, d, source)
        cfg = cls(**raw)
        cfg.validate(source)
        return cfg

    def validate(self, source: str = "config") -> None:
        if self.algo not in ALGOS:
            raise ParameterError(f"{source}: algo must be one of {sorted(ALGOS)}, got {self.algo!r}")
        if self.env_id not in gym.registry:
            raise ParameterError(f"{source}: unknown env id {self.env_id!r}")
        if self.vec_env not in ("dummy", "subproc", "native"):
            raise ParameterError(f"{source}: vec_env must be 'dummy', 'subproc' or 'native', got {self.vec_env!r}")
        if self.replay_action not in ("agent", "certified"):
            raise ParameterError(f"{source}: replay_action must be 'agent' or 'certified', got {self.replay_action!r}")
        for name in ("n_timesteps", "n_envs", "action_repeat"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ParameterError(f"{source}: {name} must be a positive integer, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["env"] = {"id": d.pop("env_id"), "kwargs": d.pop("env_kwargs")}
        return d


def load_train_config(path: str | Path) -> TrainConfig:
    path = Path(path)
    if not path.exists():
        raise ParameterError(f"no config file at {path}")
    with open(path) as f:
        return TrainConfig.from_dict(yaml.safe_load(f), source=path.name)


def make_shield_factory(spec: dict[str, Any] | None) -> Any:
    """A function env -> shielded env from a shield spec (as in ``configs/thesis``), or None."""
    if not spec:
        return None
    from training.reproduce import make_shield

    return lambda env: make_shield(spec, env)


def _plant_factory(cfg: TrainConfig) -> Any:
    def make() -> gym.Env:
        kw = dict(cfg.env_kwargs)
        env = gym.make(cfg.env_id, **kw)
        if cfg.max_episode_seconds is not None:
            steps = int(round(cfg.max_episode_seconds / env.unwrapped.dt))
            env = gym.wrappers.TimeLimit(env.unwrapped, max_episode_steps=steps)
        return env

    return make


def make_vec_env(cfg: TrainConfig, monitor_dir: Path | None = None, seed_offset: int = 0) -> VecEnv:
    """The training (or evaluation) VecEnv of a config, in the documented wrapper order."""
    if cfg.vec_env == "native":
        return _native_vec_env(cfg, monitor_dir, seed_offset)
    make_shield = make_shield_factory(cfg.shield)
    plant = _plant_factory(cfg)

    def thunk(i: int) -> Any:
        def make() -> gym.Env:
            mon = None if monitor_dir is None else monitor_dir / f"{i}.monitor.csv"
            env = make_training_env(plant, make_shield, cfg.action_repeat, cfg.intervention_penalty, mon)
            env.reset(seed=cfg.seed + seed_offset + i)
            env.action_space.seed(cfg.seed + seed_offset + i)
            return env

        return make

    fns = [thunk(i) for i in range(cfg.n_envs)]
    return SubprocVecEnv(fns) if (cfg.vec_env == "subproc" and cfg.n_envs > 1) else DummyVecEnv(fns)


def _native_vec_env(cfg: TrainConfig, monitor_dir: Path | None, seed_offset: int) -> VecEnv:
    """``vec_env: native``: the plants' vector env and batched shield behind :class:`NativeVecEnv` and VecMonitor."""
    from stable_baselines3.common.vec_env import VecMonitor

    from safe_envs.vector import make_vector_env
    from training.native_vec import NativeVecEnv
    from training.reproduce import make_vector_shield

    venv = make_vector_env(
        str(gym.spec(cfg.env_id).entry_point), cfg.n_envs, autoreset_mode="disabled", **cfg.env_kwargs
    )
    shield = make_vector_shield(cfg.shield, venv) if cfg.shield else None
    steps = None if cfg.max_episode_seconds is None else int(round(cfg.max_episode_seconds / venv.dt))
    if steps is None:
        steps = gym.spec(cfg.env_id).max_episode_steps
    env = NativeVecEnv(venv, shield, cfg.action_repeat, cfg.intervention_penalty, steps)
    env.seed(cfg.seed + seed_offset)
    env.reset()
    mon = None if monitor_dir is None else str(monitor_dir / "native.monitor.csv")
    return VecMonitor(env, filename=mon, info_keywords=("episode_cost",))


class SafetyCallback(BaseCallback):
    """Logs what the shield did and whether the plant stayed safe, namespaced.

    ``safety/violations`` (plant steps with cost > 0), ``safety/episodes_with_violation``,
    ``safety/min_margin`` (smallest barrier value seen), ``shield/interventions``,
    ``shield/correction_norm`` (mean per intervention), ``shield/infeasible``. The
    totals are also kept as attributes for ``summary.json``.
    """

    def __init__(self, active_after: float = 0.0, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.active_after = active_after
        self.violations = self.violations_after_activation = 0
        self.episodes = self.episodes_with_violation = 0
        self.interventions = self.infeasible = 0
        self.correction_sum = 0.0
        self.min_margin = math.inf

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            rep = info.get("action_repeat", {})
            cost = float(rep.get("cost_sum", info.get("cost", 0.0)))
            self.violations += int(cost)
            if info.get("t", 0.0) >= self.active_after:
                self.violations_after_activation += int(cost)
            self.interventions += int(rep.get("interventions", 0))
            self.infeasible += int(rep.get("infeasible", 0))
            shield = info.get("shield")
            if shield is not None and shield["intervened"]:
                self.correction_sum += shield["correction_norm"]
            if "h" in info:
                self.min_margin = min(self.min_margin, float(margin(info["h"])))
            if "episode" in info:
                self.episodes += 1
                self.episodes_with_violation += int(info.get("episode_cost", 0.0) > 0)
        self.logger.record("safety/violations", self.violations)
        self.logger.record("safety/episodes_with_violation", self.episodes_with_violation)
        self.logger.record("safety/min_margin", self.min_margin)
        self.logger.record("shield/interventions", self.interventions)
        self.logger.record("shield/correction_norm", self.correction_sum / max(1, self.interventions))
        self.logger.record("shield/infeasible", self.infeasible)
        return True

    def totals(self) -> dict[str, Any]:
        return {
            "violations": self.violations,
            "violations_after_activation": self.violations_after_activation,
            "episodes": self.episodes,
            "episodes_with_violation": self.episodes_with_violation,
            "interventions": self.interventions,
            "infeasible": self.infeasible,
            "min_margin": self.min_margin,
        }


def _with_certified_replay(algo: type[BaseAlgorithm]) -> type[BaseAlgorithm]:
    """An off-policy algorithm whose replay buffer stores the certified action instead of the agent's."""

    class Certified(algo):  # type: ignore[misc, valid-type]
        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):  # type: ignore[no-untyped-def]
            certified = [info.get("certified_action_scaled") for info in infos]
            if all(c is not None for c in certified):
                buffer_action = np.stack(certified).astype(buffer_action.dtype)
            return super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    Certified.__name__ = f"Certified{algo.__name__}"
    return Certified


def train(cfg: TrainConfig, out: Path, progress_bar: bool = True) -> dict[str, Any]:
    """Train, save everything in ``out`` and return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "monitor").mkdir(exist_ok=True)
    with open(out / "config.yaml", "w") as f:
        yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
    venv = make_vec_env(cfg, out / "monitor")
    if cfg.normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True)
    algo = ALGOS[cfg.algo]
    if cfg.replay_action == "certified":
        if not issubclass(algo, OffPolicyAlgorithm):
            raise ParameterError(f"replay_action='certified' applies to off-policy algorithms, not {cfg.algo!r}")
        algo = _with_certified_replay(algo)
    try:
        model = algo(
            cfg.policy,
            venv,
            seed=cfg.seed,
            policy_kwargs=dict(cfg.policy_kwargs) or None,
            tensorboard_log=str(out / "tb"),
            verbose=0,
            **cfg.hyperparams,
        )
    except TypeError as e:
        raise ParameterError(f"bad hyperparams for {cfg.algo}: {e}") from e
    active_after = float((cfg.shield or {}).get("active_after", 0.0))
    safety = SafetyCallback(active_after)
    callbacks: list[BaseCallback] = [safety]
    if cfg.eval_freq:
        callbacks.append(CheckpointCallback(max(1, cfg.eval_freq // cfg.n_envs), str(out / "checkpoints"), "model"))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        model.learn(cfg.n_timesteps, callback=CallbackList(callbacks), progress_bar=progress_bar)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    if cfg.normalize:
        venv.save(str(out / "vecnormalize.pkl"))
    venv.close()
    summary = {
        "timesteps": int(model.num_timesteps),
        "plant_steps": int(model.num_timesteps) * cfg.action_repeat,
        "wall_time_s": wall,
        "fps": model.num_timesteps / wall if wall > 0 else math.nan,
        "training": safety.totals(),
    }
    from training.compare import evaluate_policy_episodes

    obs_rms = venv.obs_rms if cfg.normalize else None
    summary["evaluation"] = evaluate_policy_episodes(
        cfg, model, episodes=3, shielded=cfg.shield is not None, obs_rms=obs_rms
    )
    with open(out / "summary.json", "w") as f:
        json.dump(summary, f, indent=2, default=float)
    return summary
