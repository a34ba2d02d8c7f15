"""The compiled RK4 kernel beside the same RK4 in NumPy, per plant, on one batch of states.

For every plant: ``ControlAffineModel.rk4_batch`` (one Numba loop, the model
fused in) and ``integrators.rk4_batch`` on ``ControlAffineModel.x_dot_batch``
(NumPy, the model a lambdified function), on the same N random states and
actions, with the plant's step (``dt``, ``substeps``). Each time is the median
of ``--rounds`` interleaved rounds; the ratio is NumPy's time over the kernel's.

    python benchmarks/kernels.py [--n 1024] [--rounds 5] [--reps 200]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from safe_envs.integrators import rk4_batch
from safe_envs.registration import ENVS


def per_call(fn: object, reps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()  # type: ignore[operator]
    return (time.perf_counter() - t0) / reps


def measure(env_id: str, n: int, rounds: int, reps: int) -> tuple[float, float, float]:
    """(NumPy s, kernel s, ratio) per RK4 period of ``n`` envs of ``env_id``."""
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", initial_state="random")
    venv.reset(seed=0)
    base = venv.unwrapped
    model, h, steps = base.template.true_model, base.dt / base.substeps, base.substeps
    x = base.state
    space = venv.single_action_space
    u = np.random.default_rng(0).uniform(space.low, space.high, size=(n, model.m))
    t0 = np.zeros(n)

    def numpy_step() -> None:
        rk4_batch(lambda _t, xx, uu: model.x_dot_batch(xx, uu), t0, x, u, h, steps)

    def kernel_step() -> None:
        model.rk4_batch(x, u, h, steps)

    kernel_step()  # compile
    a, b = [], []
    for _ in range(rounds):  # interleaved
        a.append(per_call(numpy_step, reps))
        b.append(per_call(kernel_step, reps))
    return statistics.median(a), statistics.median(b), statistics.median(p / q for p, q in zip(a, b))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=200)
    args = ap.parse_args()
    print(f"{'env':<28} {'NumPy us':>10} {'kernel us':>10} {'ratio':>7}   (N = {args.n}, one RK4 period)")
    for env_id in ENVS:
        a, b, ratio = measure(env_id, args.n, args.rounds, args.reps)
        print(f"{env_id.split('/')[-1]:<28} {a * 1e6:>10.1f} {b * 1e6:>10.1f} {ratio:>6.1f}x")


if __name__ == "__main__":
    main()
