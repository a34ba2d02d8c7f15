"""Training throughput with and without the shield, same algorithm, env and budget, in one run.

Prints the median agent-steps per second over repeats and their ratio.

    python benchmarks/training_overhead.py [--timesteps 4096] [--repeats 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

from training.builders import make_vec_env
from training.configs import load_train_config
from training.sb3.algorithms import ALGOS

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train" / "rwp_ppo_ecbf.yaml"


def fps(shielded: bool, timesteps: int) -> float:
    cfg = load_train_config(CONFIG)
    cfg = dataclasses.replace(cfg, shield=cfg.shield if shielded else None, n_timesteps=timesteps, n_envs=2)
    venv = make_vec_env(cfg)
    model = ALGOS[cfg.algo](cfg.policy, venv, seed=0, policy_kwargs=cfg.policy_kwargs, verbose=0, **cfg.hyperparams)
    t0 = time.perf_counter()
    model.learn(timesteps)
    return timesteps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory():
        on, off = [], []
        for _ in range(args.repeats):  # interleaved
            off.append(fps(False, args.timesteps))
            on.append(fps(True, args.timesteps))
    m_on, m_off = statistics.median(on), statistics.median(off)
    print("PPO on ReactionWheelPendulum-v0, 10 plant steps per agent step, 2 envs")
    print(f"{'without shield':20s} {m_off:10.0f} agent steps/s")
    print(f"{'with ECBF shield':20s} {m_on:10.0f} agent steps/s")
    print(f"{'ratio (with / without)':20s} {m_on / m_off:10.2f}")


if __name__ == "__main__":
    main()
