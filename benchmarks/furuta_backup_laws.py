"""The Furuta pendulum's backup-set shield with two backup laws, side by side: the shipped one, the
thesis's LQR (6.39) without its arm-angle term, and the full-state (6.39).

The arm angle theta_0 appears neither in the dynamics (6.25)-(6.35) nor in the barrier (6.40)
(|theta_1| <= 0.061 rad): it is a cyclic coordinate. The shipped law leaves it free
(``BackupLaw.free``), and its backup set is a cylinder over theta_0: the level set of
:func:`shields.backup.lqr_level_set` on theta_1 and the two rates, exact for the full model. The
full-state law's slow arm mode (closed-loop poles about -1.12 +/- 1.06j) makes its rollouts long.

Printed for each law:

- the backup set's source;
- the closed loop's slowest pole (continuous time, 1/s; the free state's pole at 0 left out);
- the scalar step in us and as a multiple of Pendulum-v1 under a uniformly random agent (interleaved
  repeats, medians);
- the certified fraction of states drawn uniformly from the safe set (those of
  ``benchmarks/backup_permissiveness.py``);
- the violations and infeasible steps of short runs of uniform and bang-bang agents;
- the native vector env's env-steps per second at N = ``--n`` behind the shield, as a multiple of
  ``CartPoleVectorEnv``'s (``benchmarks/vector_throughput.py``'s measure, medians of ``--rounds``).

    python benchmarks/furuta_backup_laws.py [--steps 400] [--repeats 3] [--samples 20000] [--episodes 20]
        [--n 1024] [--rounds 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import warnings
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from backup_permissiveness import safe_states
from shield_overhead import time_steps
from vector_throughput import rate

import safe_envs  # noqa: F401
from safe_envs.backup import BackupLaw
from shields import BackupShield, VectorShield

FUR = "safe_envs/FurutaPendulum-v0"


def full_state_law(shield: BackupShield) -> BackupLaw:
    """The shield's backup law with the thesis's gain on every state (the arm angle not left free)."""
    base = shield.env.unwrapped
    return dataclasses.replace(
        shield.backup, gain=(tuple(base.BACKUP_GAIN),), free=(), source="LQR (6.39) on the full state, saturated"
    )


def slowest_pole(shield: BackupShield) -> float:
    """The largest real part (1/s) of the poles of the shield's backup loop, linearized, the arm angle's
    mode (a pole at 0 when the law leaves it free) left out."""
    law = shield.backup
    A, B = shield.model.linearize(np.asarray(law.x_eq), np.asarray(law.u_eq))
    poles = np.linalg.eigvals(A - B @ law.K)
    moving = poles[np.abs(poles) > 1e-9]
    return float(np.max(moving.real))


def safety_runs(env: gym.Env, episodes: int, steps: int) -> tuple[int, int, int]:
    """Violating steps, infeasible steps and plant steps of ``episodes`` episodes of ``steps`` steps each
    of uniform and of bang-bang agents (half each) in the shielded ``env``, from its random initial states."""
    rng = np.random.default_rng(1)
    low, high = env.action_space.low, env.action_space.high
    violations = infeasible = total = 0
    for e in range(episodes):
        env.reset(seed=100 + e)
        for _ in range(steps):
            a = rng.uniform(low, high) if e % 2 == 0 else np.where(rng.random(low.shape) < 0.5, low, high)
            _, _, terminated, truncated, info = env.step(a)
            violations += int(info["cost"] > 0)
            infeasible += int(not info["shield"]["feasible"])
            total += 1
            if terminated or truncated:
                break
    return violations, infeasible, total


def vector_ratio(options: dict[str, BackupLaw], n: int, rounds: int, seconds: float = 0.3) -> float:
    """Env-steps per second of ``n`` Furuta pendulums behind the backup shield (``options``: its keyword
    arguments) over CartPoleVectorEnv's, the median of ``rounds`` interleaved rounds."""
    venv = gym.make_vec(FUR, num_envs=n, vectorization_mode="vector_entry_point", initial_state="random")
    shielded = VectorShield(venv, "backup", on_infeasible="ignore", **options)
    cart = gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
    return statistics.median(rate(shielded, seconds, r) / rate(cart, seconds, r) for r in range(rounds))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--episode-steps", type=int, default=1000)
    parser.add_argument("--n", type=int, default=1024, help="vector envs")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    full = full_state_law(BackupShield(gym.make(FUR)))
    options: dict[str, dict[str, BackupLaw]] = {
        "no theta_0 term, shipped": {},
        "LQR (6.39), full state": {"backup": full},
    }
    makes: dict[str, Callable[[], gym.Env]] = {"Pendulum-v1": lambda: gym.make("Pendulum-v1")}
    for name, kw in options.items():
        makes[name] = lambda kw=kw: BackupShield(gym.make(FUR, initial_state="random"), **kw)
    samples: dict[str, list[float]] = {name: [] for name in makes}
    for make in makes.values():  # (warm-up: compiled kernels)
        time_steps(make, 20)
    for _ in range(args.repeats):
        for name, make in makes.items():
            samples[name].append(time_steps(make, args.steps))
    base = statistics.median(samples["Pendulum-v1"])
    x = safe_states(FUR, args.samples, np.random.default_rng(0))
    print(f"Furuta backup laws, {args.repeats} repeats of {args.steps} steps; Pendulum-v1 {base * 1e6:.1f} us")
    head = ("slowest pole 1/s", "step us", "x Pendulum-v1", "certified", "violations", "infeasible", "steps")
    head += (f"N={args.n} x CartPole",)
    widths = (16, 8, 13, 9, 10, 10, 7, 18)
    print(f"{'law':<22} " + " ".join(f"{h:>{w}}" for h, w in zip(head, widths)))
    for name, kw in options.items():
        shield = makes[name]()
        assert isinstance(shield, BackupShield)
        step, pole = statistics.median(samples[name]), slowest_pole(shield)
        certified = float(shield.certified(x).mean())
        bad, infeasible, total = safety_runs(shield, args.episodes, args.episode_steps)
        vec = vector_ratio(kw, args.n, args.rounds)
        print(
            f"{name:<22} {pole:>16.3f} {step * 1e6:>8.1f} {step / base:>13.1f} {certified:>9.3f} {bad:>10d}"
            f" {infeasible:>10d} {total:>7d} {vec:>18.4f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
