"""Training runs (``shieldgym train``, and each trial of ``shieldgym sweep``): Stable-Baselines3 agents
trained with the shield active from the first step.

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

import json
import math
import os
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from safe_envs.errors import ParameterError
from shields.errors import ShieldInfeasibleWarning
from training.builders import make_policy, make_vec_env
from training.configs import TrainConfig, build, read_yaml
from training.rollout import evaluate_policy_episodes
from training.sb3.algorithms import ALGOS, algorithm_kwargs, with_certified_replay
from training.sb3.callbacks import SafetyCallback, StopOnInterrupt
from training.sb3.lagrangian import LagrangeMultiplier, LagrangianCallback, LagrangianPenalty
from training.sb3.residual import start_at_law

__all__ = ["train", "resume", "EVALUATIONS"]

#: a run's evaluations: the summary's key and the plant's dynamics (every run is judged under the nominal
#: dynamics and under the plant's perturbed ones, the thesis's "real" dynamics, on the same initial states)
EVALUATIONS = (("evaluation", "nominal"), ("evaluation_perturbed", "perturbed"))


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
    cfg = TrainConfig.from_dict(read_yaml(run / "config.yaml"), source=str(run / "config.yaml"))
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
    make_policy(cfg.baseline["policy"], gym.make(cfg.env_id, **cfg.env_kwargs))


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

    def __exit__(self, kind: Any, error: Any, tb: Any) -> None:
        if kind is not None:
            shutil.rmtree(self.work, ignore_errors=True)
            return None
        if self.out.exists():
            old = self.out.parent / f".{self.out.name}.old-{os.getpid()}"
            self.out.rename(old)
            self.work.rename(self.out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self.work.rename(self.out)
        return None


def _learn(cfg: TrainConfig, out: Path, previous: dict[str, Any] | None, progress_bar: bool) -> dict[str, Any]:
    """Build (or, with ``previous``, load) the model in ``out``, learn to the budget, save; Ctrl-C stops the
    learning and saves what there is, with ``"interrupted": true`` in the summary."""
    part = 0 if previous is None else int(previous.get("parts", 1))
    monitor = out / "monitor" / (f"part{part}" if part else "")
    monitor.mkdir(parents=True, exist_ok=True)
    venv: VecEnv = make_vec_env(cfg, monitor)
    penalty = _lagrangian(cfg, venv, previous)
    if penalty is not None:  # (before the normalization: the penalty is on the plant's rewards)
        venv = penalty
    normalized: VecNormalize | None = None
    if cfg.normalize:
        stats = out / "vecnormalize.pkl"
        venv = normalized = (
            VecNormalize.load(str(stats), venv)
            if previous is not None and stats.is_file()
            else VecNormalize(venv, norm_obs=True, norm_reward=True)
        )
    algo = ALGOS[cfg.algo]
    if cfg.replay_action == "certified":
        if not issubclass(algo, OffPolicyAlgorithm):
            raise ParameterError(f"replay_action='certified' applies to off-policy algorithms, not {cfg.algo!r}")
        algo = with_certified_replay(algo)
    try:
        if previous is None:
            model = algo(
                cfg.policy,
                venv,
                seed=cfg.seed,
                policy_kwargs=dict(cfg.policy_kwargs) or None,
                tensorboard_log=str(out / "tb"),
                verbose=0,
                **algorithm_kwargs(cfg.hyperparams, int(np.prod(venv.action_space.shape or (1,)))),
            )
            spec = cfg.residual_spec
            if spec is not None:  # (the network starts at the law)
                start_at_law(model, spec.log_std_init)
        else:
            model = algo.load(out / "model.zip", env=venv, tensorboard_log=str(out / "tb"))
    except (TypeError, ValueError, AssertionError) as e:  # (SB3 checks its hyperparameters with assert)
        raise ParameterError(f"bad hyperparams for {cfg.algo}: {e}") from e
    remaining = cfg.n_timesteps - int(model.num_timesteps)
    active_after = float((cfg.shield or {}).get("active_after", 0.0))
    safety = SafetyCallback(active_after)
    callbacks: list[BaseCallback] = [safety]
    if penalty is not None:
        callbacks.append(LagrangianCallback(penalty))
    if cfg.eval_freq:
        callbacks.append(CheckpointCallback(max(1, cfg.eval_freq // cfg.n_envs), str(out / "checkpoints"), "model"))
    t0 = time.perf_counter()
    interrupted = False
    stop = StopOnInterrupt()
    callbacks.append(stop)
    with warnings.catch_warnings(), stop.installed():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        try:
            if remaining > 0:
                model.learn(
                    remaining, callback=CallbackList(callbacks), progress_bar=progress_bar,
                    reset_num_timesteps=previous is None,
                )  # fmt: skip
        except KeyboardInterrupt:  # (a second Ctrl-C, or one outside the main thread)
            interrupted = True
    interrupted = interrupted or stop.requested
    wall = time.perf_counter() - t0 + float((previous or {}).get("wall_time_s", 0.0))
    model.save(out / "model.zip")
    if normalized is not None:
        normalized.save(str(out / "vecnormalize.pkl"))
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
    if penalty is not None:
        summary["lagrangian_multiplier"] = penalty.multiplier.value
    if not interrupted:
        obs_rms = normalized.obs_rms if normalized is not None else None
        try:
            for key, dynamics in EVALUATIONS:
                summary[key] = evaluate_policy_episodes(
                    cfg, model, shielded=cfg.shield is not None, dynamics=dynamics, obs_rms=obs_rms
                )
        except KeyboardInterrupt:  # (the model is trained and saved: only its evaluation is skipped)
            summary["evaluation"] = "interrupted"
    with open(out / "summary.json", "w") as f:
        json.dump(summary, f, indent=2, default=float)
    return summary


def _lagrangian(cfg: TrainConfig, venv: VecEnv, previous: dict[str, Any] | None) -> LagrangianPenalty | None:
    """The Lagrangian penalty of a config with ``lagrangian:``, its multiplier where a resumed run left it."""
    if cfg.lagrangian is None:
        return None
    spec = dict(cfg.lagrangian)
    if previous is not None and "lagrangian_multiplier" in previous:
        spec["initial"] = float(previous["lagrangian_multiplier"])
    return LagrangianPenalty(venv, build(LagrangeMultiplier, spec, "lagrangian"))


def _add_totals(before: dict[str, Any] | None, now: dict[str, Any]) -> dict[str, Any]:
    """The training totals of a resumed run: counts add up, the smallest margin is the smaller one."""
    if not before:
        return now
    out = {k: before.get(k, 0) + v for k, v in now.items() if k != "min_margin"}
    out["min_margin"] = min(float(before.get("min_margin", math.inf)), now["min_margin"])
    return out
