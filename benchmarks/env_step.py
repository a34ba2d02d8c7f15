"""Step time of every plant beside gymnasium's Pendulum-v1, measured in the same run.

Prints the median over repeats of the time per step (gym.make with its default
wrappers for both) and the ratio to Pendulum-v1. Target: at most 1.5x with RK4
at the default substeps.

    python benchmarks/env_step.py [--steps 2000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import safe_envs


def time_steps(env_id: str, steps: int, repeats: int) -> float:
    """Median seconds per step over ``repeats`` runs of ``steps`` steps (fixed action, resets excluded)."""
    env = gym.make(env_id)
    env.reset(seed=0)
    space = env.action_space
    action = np.asarray(space.low + 0.5 * (space.high - space.low), dtype=space.dtype)
    if env_id == "Pendulum-v1":
        action = np.zeros(1, dtype=np.float32)
    samples = []
    for _ in range(repeats):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset(seed=0)
        samples.append((time.perf_counter() - t0) / steps)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    ids = ["Pendulum-v1", *safe_envs.ENVS]
    # interleaved rounds so that machine noise hits every env alike; the ratio is taken within each round
    results: dict[str, list[float]] = {i: [] for i in ids}
    ratios: dict[str, list[float]] = {i: [] for i in ids}
    for _ in range(args.rounds):
        times = {env_id: time_steps(env_id, args.steps, args.repeats) for env_id in ids}
        for env_id, t in times.items():
            results[env_id].append(t)
            ratios[env_id].append(t / times["Pendulum-v1"])
    print(f"{'env':38s} {'us/step':>9s} {'x Pendulum-v1 (median of rounds)':>34s}")
    for env_id in ids:
        t = statistics.median(results[env_id])
        print(f"{env_id:38s} {t * 1e6:9.1f} {statistics.median(ratios[env_id]):34.2f}")


if __name__ == "__main__":
    main()
