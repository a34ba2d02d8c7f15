"""Training throughput with and without the shield, same algorithm, env, envs and budget, in one run.

PPO on the reaction wheel pendulum (``configs/train/rwp_ppo_ecbf.yaml``: 10 plant steps per agent step,
the shield certifying every plant step), on the DummyVecEnv path (one Gymnasium env per copy, the scalar
shield) and on the native vector env path (the plant's NumPy vector env, the batched shield), with the same
number of envs. Shields: none, the thesis's ECBF (6.15) with its explicit solution (the env's barrier, one
row) and the config's two linear barriers by OSQP and by the closed form (the config's), and the backup-set shield.

Every model is built once and warmed up; then, in each round, every model learns ``--timesteps`` more
agent steps (default: one PPO rollout of the config, 512 steps per env) in turn, so that the rows of a
round see the same machine. Printed: the median agent steps per second over the rounds; the medians over
the rounds of each round's ratio to the same path without a shield and to DummyVecEnv without a shield (a
ratio taken within a round cancels the host's drift between rounds); and the ratio of the best rounds
(the rounds least disturbed by other work on the host). Then the envs alone, stepped with random actions
(no learner): microseconds per agent step, the best of many short interleaved runs, and its ratio.

    python benchmarks/training_overhead.py [--timesteps N] [--rounds 9] [--envs 4 [16 ...]]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from training.builders import make_vec_env
from training.configs import load_train_config
from training.sb3.algorithms import ALGOS

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train" / "rwp_ppo_ecbf.yaml"
ECBF = {"type": "ecbf", "gains": [2000, 100], "margin": 0.001}
SHIELDS: dict[str, dict[str, Any] | None] = {
    "no shield": None,
    # the env's one barrier, one row: the explicit solution (2.20) applies
    "ECBF explicit": {**ECBF, "solver": "explicit"},
    # the two linear barriers, a QP of two rows: by the default exact solver, and by OSQP
    "ECBF pair active_set": {**ECBF, "barriers": "linear_pair", "solver": "active_set"},
    "ECBF osqp": {**ECBF, "barriers": "linear_pair", "solver": "osqp"},
    # the training config's shield: the same two rows by the closed form of a scalar input (the rows'
    # intervals intersected)
    "ECBF pair explicit": {**ECBF, "barriers": "linear_pair", "solver": "explicit"},
    "backup-set": {"type": "backup"},
    # the same without its proved cells (shields.proved_set), beside it
    "backup-set, no proved cells": {"type": "backup", "proved_cells": False},
}


def learner(vec_env: str, shield: dict[str, Any] | None, envs: int) -> Any:
    """The config's PPO on ``envs`` envs of the path ``vec_env`` behind ``shield``, warmed up (compiled kernels,
    a first rollout buffer)."""
    cfg = load_train_config(CONFIG)
    cfg = dataclasses.replace(cfg, shield=shield, vec_env=vec_env, n_envs=envs, eval_freq=0)
    venv = make_vec_env(cfg)
    model = ALGOS[cfg.algo](cfg.policy, venv, seed=0, policy_kwargs=cfg.policy_kwargs, verbose=0, **cfg.hyperparams)
    model.learn(512)
    return model


def fps(model: Any, timesteps: int) -> float:
    """Agent steps per second of ``timesteps`` more steps of ``model.learn`` (PPO learns whole rollouts: the
    steps it took are counted, not the steps asked for)."""
    start, t0 = model.num_timesteps, time.perf_counter()
    model.learn(timesteps, reset_num_timesteps=False)
    return (model.num_timesteps - start) / (time.perf_counter() - t0)


def env_steps(venv: Any, actions: Any) -> float:
    """Microseconds per agent step of the VecEnv ``venv`` alone (no learner) over the agent actions
    ``actions`` (steps, envs, 1)."""
    t0 = time.perf_counter()
    for a in actions:
        venv.step(a)
    return (time.perf_counter() - t0) / len(actions) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--timesteps", type=int, default=None, help="agent steps per row and round (default: one rollout)"
    )
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--env-runs", type=int, default=100, help="runs of 20 agent steps of the envs alone")
    parser.add_argument("--envs", type=int, nargs="+", default=[4], help="numbers of envs (default: 4, the config's)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    rows = [(envs, path, name) for envs in args.envs for path in ("dummy", "native") for name in SHIELDS]
    models = {r: learner(r[1], SHIELDS[r[2]], r[0]) for r in rows}
    steps = {r: args.timesteps or models[r].n_steps * r[0] for r in rows}
    samples: dict[tuple[int, str, str], list[float]] = {r: [] for r in rows}
    for _ in range(args.rounds):  # interleaved, so that machine noise hits every row alike
        for r in rows:
            samples[r].append(fps(models[r], steps[r]))

    def ratio(r: tuple[int, str, str], to: tuple[int, str, str]) -> float:  # the median of the rounds' ratios
        return statistics.median(a / b for a, b in zip(samples[r], samples[to], strict=True))

    print(f"PPO on ReactionWheelPendulum-v0, 10 plant steps per agent step, {args.rounds} rounds")
    head = ("envs", "path", "shield", "agent steps/s", "x same path, no shield", "best of rounds", "x dummy, no shield")
    print(f"{head[0]:>4s} {head[1]:8s} {head[2]:15s} {head[3]:>14s} {head[4]:>23s} {head[5]:>15s} {head[6]:>19s}")
    for envs, path, name in rows:
        r, bare = (envs, path, name), (envs, path, "no shield")
        same, dummy = ratio(r, bare), ratio(r, (envs, "dummy", "no shield"))
        best_rounds = max(samples[r]) / max(samples[bare])  # (the rounds least disturbed by the host)
        rate = statistics.median(samples[r])
        print(f"{envs:4d} {path:8s} {name:15s} {rate:14.0f} {same:23.2f} {best_rounds:15.2f} {dummy:19.2f}")

    # The envs alone, random actions: what the shield costs without the learner's share of the noise. The best
    # of many short interleaved runs (the run least disturbed by the host), as timeit reports.
    rng = np.random.default_rng(0)
    best_us = dict.fromkeys(rows, np.inf)
    for _ in range(args.env_runs):
        for r in rows:
            a = rng.uniform(-1.0, 1.0, size=(20, r[0], 1)).astype(np.float32)
            best_us[r] = min(best_us[r], env_steps(models[r].get_env(), a))
    print(f"The envs alone (random actions), best of {args.env_runs} runs of 20 agent steps")
    print(f"{'envs':>4s} {'path':8s} {'shield':15s} {'us/agent step':>14s} {'x same path, no shield':>23s}")
    for envs, path, name in rows:
        us = best_us[(envs, path, name)]
        print(f"{envs:4d} {path:8s} {name:15s} {us:14.0f} {best_us[(envs, path, 'no shield')] / us:23.2f}")


if __name__ == "__main__":
    main()
