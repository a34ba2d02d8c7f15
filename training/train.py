"""``shieldgym train``: Stable-Baselines3 agents trained with the shield active from the first step.

Configs are in rl-zoo3's shape (``configs/train/*.yaml``): the algorithm, its
hyperparameters and ``policy_kwargs``, ``n_envs``, ``normalize``, the env and its
arguments, the shield (or none), the total timesteps, the seed and the
evaluation frequency. Unknown keys are errors.

The output folder holds ``config.yaml`` (the exact config used), ``model.zip``,
``checkpoints/``, ``vecnormalize.pkl`` (when normalizing), ``tb/`` (TensorBoard),
``monitor/`` (Monitor CSVs, with the episode cost) and ``summary.json``.

Run folders are atomic: a run is written into a hidden ``.<name>.partial-<pid>``
folder beside it and moved into place only once complete, so a run that fails
leaves no folder that ``shieldgym compare`` would read. An existing folder is
refused unless ``overwrite`` (it is then replaced at the end, not before).
Ctrl-C saves the model and a ``summary.json`` with ``"interrupted": true``;
:func:`resume` continues such a run (or any run) to its budget.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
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

__all__ = ["TrainConfig", "SafetyCallback", "train", "resume", "load_train_config", "ALGOS", "make_shield_factory"]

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
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"{source}: {name} must be a positive integer, got {v!r}")
        for name in ("seed", "eval_freq"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ParameterError(f"{source}: {name} must be an integer >= 0, got {v!r}")
        if not isinstance(self.normalize, bool):
            raise ParameterError(f"{source}: normalize must be true or false, got {self.normalize!r}")
        s = self.max_episode_seconds
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, float)) or not 0 < s < math.inf):
            raise ParameterError(f"{source}: max_episode_seconds must be a positive number of seconds, got {s!r}")
        p = self.intervention_penalty
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 <= p < math.inf:
            raise ParameterError(f"{source}: intervention_penalty must be a finite number >= 0, got {p!r}")
        for name in ("hyperparams", "policy_kwargs", "env_kwargs"):
            if not isinstance(getattr(self, name), dict):
                raise ParameterError(f"{source}: {name} must be a mapping, got {getattr(self, name)!r}")

    def replace(self, source: str = "config", **changes: Any) -> TrainConfig:
        """A copy with ``changes`` (e.g. a command line's ``--seed``), validated again."""
        cfg = dataclasses.replace(self, **changes)
        cfg.validate(source)
        return cfg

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


def train(cfg: TrainConfig, out: Path, progress_bar: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Train, save everything in ``out`` (atomically: see the module docstring) and return the summary."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:  # (an empty folder holds nothing)
        raise ParameterError(
            f"{out} exists: give another --out, --overwrite to replace it, or --resume {out} to continue it"
        )
    _check_baseline(cfg)
    work = _partial(out)
    work.mkdir(parents=True)
    with _published(work, out):
        with open(work / "config.yaml", "w") as f:
            yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
        return _learn(cfg, work, None, progress_bar)


def resume(run: Path, n_timesteps: int | None = None, progress_bar: bool = True) -> dict[str, Any]:
    """Continue the run in ``run`` (its ``config.yaml`` and ``model.zip``) to its budget, or to
    ``n_timesteps`` in all; the new episodes' monitor files go to ``monitor/part<k>/``, the training
    totals add up, and the folder is replaced atomically when done."""
    run = Path(run)
    for name in ("config.yaml", "model.zip"):
        if not (run / name).is_file():
            raise ParameterError(f"--resume {run}: no {name} there (not a run folder of shieldgym train)")
    with open(run / "config.yaml") as f:
        cfg = TrainConfig.from_dict(yaml.safe_load(f), source=str(run / "config.yaml"))
    if n_timesteps is not None:
        cfg = cfg.replace("--timesteps", n_timesteps=n_timesteps)
    previous = json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
    work = _partial(run)
    shutil.copytree(run, work)
    with _published(work, run):
        with open(work / "config.yaml", "w") as f:  # (the budget may have changed)
            yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
        return _learn(cfg, work, previous, progress_bar)


def _check_baseline(cfg: TrainConfig) -> None:
    """Build the config's nominal law once, so that a misspelt key fails now, not in ``shieldgym compare``."""
    if not cfg.baseline:
        return
    if not isinstance(cfg.baseline, dict) or set(cfg.baseline) != {"policy"}:
        raise ParameterError(f"baseline must be a mapping {{policy: {{type: ..., ...}}}}, got {cfg.baseline!r}")
    from training.reproduce import _make_policy

    _make_policy(cfg.baseline["policy"], gym.make(cfg.env_id, **cfg.env_kwargs))


def _partial(out: Path) -> Path:
    """The hidden folder a run is written into before it is moved to ``out``."""
    work = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)
    return work


class _published:
    """Move ``work`` to ``out`` when the block ends (an interrupted run included: it has its model and a
    summary that says so), or delete it when the block raises."""

    def __init__(self, work: Path, out: Path) -> None:
        self.work, self.out = work, out

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: Any, error: Any, tb: Any) -> bool:
        if kind is not None:
            shutil.rmtree(self.work, ignore_errors=True)
            return False
        if self.out.exists():
            old = self.out.parent / f".{self.out.name}.old-{os.getpid()}"
            self.out.rename(old)
            self.work.rename(self.out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self.work.rename(self.out)
        return False


def _learn(cfg: TrainConfig, out: Path, previous: dict[str, Any] | None, progress_bar: bool) -> dict[str, Any]:
    """Build (or, with ``previous``, load) the model in ``out``, learn to the budget, save; Ctrl-C stops the
    learning and saves what there is, with ``"interrupted": true`` in the summary."""
    part = 0 if previous is None else int(previous.get("parts", 1))
    monitor = out / "monitor" / (f"part{part}" if part else "")
    monitor.mkdir(parents=True, exist_ok=True)
    venv = make_vec_env(cfg, monitor)
    if cfg.normalize:
        stats = out / "vecnormalize.pkl"
        venv = (
            VecNormalize.load(str(stats), venv)
            if previous is not None and stats.is_file()
            else VecNormalize(venv, norm_obs=True, norm_reward=True)
        )
    algo = ALGOS[cfg.algo]
    if cfg.replay_action == "certified":
        if not issubclass(algo, OffPolicyAlgorithm):
            raise ParameterError(f"replay_action='certified' applies to off-policy algorithms, not {cfg.algo!r}")
        algo = _with_certified_replay(algo)
    try:
        if previous is None:
            model = algo(
                cfg.policy,
                venv,
                seed=cfg.seed,
                policy_kwargs=dict(cfg.policy_kwargs) or None,
                tensorboard_log=str(out / "tb"),
                verbose=0,
                **cfg.hyperparams,
            )
        else:
            model = algo.load(out / "model.zip", env=venv, tensorboard_log=str(out / "tb"))
    except (TypeError, ValueError, AssertionError) as e:  # (SB3 checks its hyperparameters with assert)
        raise ParameterError(f"bad hyperparams for {cfg.algo}: {e}") from e
    remaining = cfg.n_timesteps - int(model.num_timesteps)
    active_after = float((cfg.shield or {}).get("active_after", 0.0))
    safety = SafetyCallback(active_after)
    callbacks: list[BaseCallback] = [safety]
    if cfg.eval_freq:
        callbacks.append(CheckpointCallback(max(1, cfg.eval_freq // cfg.n_envs), str(out / "checkpoints"), "model"))
    t0 = time.perf_counter()
    interrupted = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        try:
            if remaining > 0:
                model.learn(
                    remaining, callback=CallbackList(callbacks), progress_bar=progress_bar,
                    reset_num_timesteps=previous is None,
                )  # fmt: skip
        except KeyboardInterrupt:
            interrupted = True
    wall = time.perf_counter() - t0 + float((previous or {}).get("wall_time_s", 0.0))
    model.save(out / "model.zip")
    if cfg.normalize:
        venv.save(str(out / "vecnormalize.pkl"))
    venv.close()
    summary = {
        "timesteps": int(model.num_timesteps),
        "budget": cfg.n_timesteps,
        "interrupted": interrupted,
        "parts": part + 1,
        "plant_steps": int(model.num_timesteps) * cfg.action_repeat,
        "wall_time_s": wall,
        "fps": model.num_timesteps / wall if wall > 0 else math.nan,
        "training": _add_totals((previous or {}).get("training"), safety.totals()),
    }
    if not interrupted:
        from training.compare import evaluate_policy_episodes

        obs_rms = venv.obs_rms if cfg.normalize else None
        try:
            summary["evaluation"] = evaluate_policy_episodes(
                cfg, model, episodes=3, shielded=cfg.shield is not None, obs_rms=obs_rms
            )
        except KeyboardInterrupt:  # (the model is trained and saved: only its evaluation is skipped)
            summary["evaluation"] = "interrupted"
    with open(out / "summary.json", "w") as f:
        json.dump(summary, f, indent=2, default=float)
    return summary


def _add_totals(before: dict[str, Any] | None, now: dict[str, Any]) -> dict[str, Any]:
    """The training totals of a resumed run: counts add up, the smallest margin is the smaller one."""
    if not before:
        return now
    out = {k: before.get(k, 0) + v for k, v in now.items() if k != "min_margin"}
    out["min_margin"] = min(float(before.get("min_margin", math.inf)), now["min_margin"])
    return out
