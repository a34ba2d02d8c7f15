"""Training throughput with and without the shield, same algorithm, env, envs and budget, in one run.

PPO on the reaction wheel pendulum (``configs/train/rwp_ppo_ecbf.yaml``: 10 plant steps per agent step,
the shield certifying every plant step), on the DummyVecEnv path (one Gymnasium env per copy, the scalar
shield) and on the native vector env path (the plant's NumPy vector env, the batched shield), with the same
number of envs. Shields: none, the thesis's ECBF (6.15) with its explicit solution (the env's barrier, one
row) and with OSQP (the config's two linear barriers), and the backup-set shield. The rows are interleaved
in every repeat; printed: the median agent steps per second, and the ratios to the same path without a
shield and to DummyVecEnv without a shield.

    python benchmarks/training_overhead.py [--timesteps 4096] [--repeats 3] [--envs 4 [16 ...]]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
import warnings
from pathlib import Path
from typing import Any

from training.builders import make_vec_env
from training.configs import load_train_config
from training.sb3.algorithms import ALGOS

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train" / "rwp_ppo_ecbf.yaml"
ECBF = {"type": "ecbf", "gains": [2000, 100], "margin": 0.001}
SHIELDS: dict[str, dict[str, Any] | None] = {
    "no shield": None,
    # the env's one barrier, one row: the explicit solution (2.20) applies
    "ECBF explicit": {**ECBF, "solver": "explicit"},
    # the training config's shield: the two linear barriers, a QP of two rows
    "ECBF osqp": {**ECBF, "barriers": "linear_pair", "solver": "osqp"},
    "backup-set": {"type": "backup"},
}


def fps(vec_env: str, shield: dict[str, Any] | None, timesteps: int, envs: int) -> float:
    """Agent steps per second of ``model.learn(timesteps)`` (the VecEnv built before the clock starts)."""
    cfg = load_train_config(CONFIG)
    cfg = dataclasses.replace(cfg, shield=shield, vec_env=vec_env, n_timesteps=timesteps, n_envs=envs, eval_freq=0)
    venv = make_vec_env(cfg)
    model = ALGOS[cfg.algo](cfg.policy, venv, seed=0, policy_kwargs=cfg.policy_kwargs, verbose=0, **cfg.hyperparams)
    model.learn(512)  # (warm-up: compiled kernels, the first rollout buffer)
    t0 = time.perf_counter()
    model.learn(timesteps, reset_num_timesteps=False)
    return timesteps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", type=int, nargs="+", default=[4], help="numbers of envs (default: 4, the config's)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    rows = [(envs, path, name) for envs in args.envs for path in ("dummy", "native") for name in SHIELDS]
    samples: dict[tuple[int, str, str], list[float]] = {r: [] for r in rows}
    for _ in range(args.repeats):  # interleaved, so that machine noise hits every row alike
        for envs, path, name in rows:
            samples[(envs, path, name)].append(fps(path, SHIELDS[name], args.timesteps, envs))
    med = {r: statistics.median(v) for r, v in samples.items()}
    print(f"PPO on ReactionWheelPendulum-v0, 10 plant steps per agent step, {args.repeats} repeats")
    head = ("envs", "path", "shield", "agent steps/s", "x same path, no shield", "x dummy, no shield")
    print(f"{head[0]:>4s} {head[1]:8s} {head[2]:15s} {head[3]:>14s} {head[4]:>23s} {head[5]:>19s}")
    for envs, path, name in rows:
        v = med[(envs, path, name)]
        same, dummy = v / med[(envs, path, "no shield")], v / med[(envs, "dummy", "no shield")]
        print(f"{envs:4d} {path:8s} {name:15s} {v:14.0f} {same:23.2f} {dummy:19.2f}")


if __name__ == "__main__":
    main()
