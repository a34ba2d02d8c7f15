"""The Furuta pendulum's backup-set shield with two backup laws, side by side: the shipped one and one
without the arm-angle term.

The shipped law is the thesis's LQR (6.39) on the full state, saturated. Its slow arm mode (closed-loop
poles about -1.12 +/- 1.06j) makes the rollouts long, so its scalar step misses the 10x Pendulum-v1
target. The arm angle theta_0 appears neither in the dynamics (6.25)-(6.35) nor in the barrier (6.40)
(|theta_1| <= 0.061 rad): it is a cyclic coordinate. The same gain without its theta_0 term therefore
leaves theta_0 free, and its backup set can be a cylinder over theta_0. That set is the level set of
:func:`shields.backup.lqr_level_set` on the reduced model (theta_1 and the two rates), checked on that
model's nonlinear dynamics. Because theta_0 is cyclic, the check is exact for the full model.

Printed for each law:

- the backup set's source;
- the closed loop's slowest pole (continuous time, 1/s);
- the scalar step in us and as a multiple of Pendulum-v1 under a uniformly random agent (interleaved
  repeats, medians);
- the certified fraction of states drawn uniformly from the safe set (those of
  ``benchmarks/backup_permissiveness.py``);
- the violations and infeasible steps of short runs of uniform and bang-bang agents;
- the native vector env's env-steps per second at N = ``--n`` behind the shield, as a multiple of
  ``CartPoleVectorEnv``'s (``benchmarks/vector_throughput.py``'s measure, medians of ``--rounds``).

This is a measurement, not a shipped option: the issue that specifies the backup laws fixes the full-state
LQR (docs/speed.md).

    python benchmarks/furuta_backup_laws.py [--steps 400] [--repeats 3] [--samples 20000] [--episodes 20]
        [--barrier-fraction 0.5] [--n 1024] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import warnings
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from backup_permissiveness import safe_states
from shield_overhead import time_steps
from vector_throughput import rate

import safe_envs  # noqa: F401
from safe_envs import ControlAffineModel
from safe_envs.backup import BackupLaw
from shields import BackupShield, VectorShield
from shields.backup import lqr_level_set

FUR = "safe_envs/FurutaPendulum-v0"


def cyclic_law(shield: BackupShield, barrier_fraction: float = 0.5) -> tuple[BackupLaw, str]:
    """The shield's backup law without the term of its first state (the arm angle), with the cylinder level
    set of the reduced model as its backup set (``barrier_fraction`` of :func:`lqr_level_set`, on the
    shield's bounds, period and substeps), and that set's source."""
    model, law = shield.model, shield.backup
    arm = model.states[0]
    exprs = [*model.f_expr, *model.g_expr, *(b.h_expr for b in shield.barriers)]
    if any(arm in e.free_symbols for e in exprs):
        raise ValueError(f"{arm} appears in the dynamics or the barriers: it is not cyclic")
    reduced = ControlAffineModel(model.states[1:], model.inputs, model.f_expr[1:, :], model.g_expr[1:, :])
    gain = tuple(row[1:] for row in law.K.tolist())
    weights = None if law.weights is None else law.weights[1:]
    sub = BackupLaw(law.x_eq[1:], law.u_eq, gain, law.horizon, weights=weights)
    level = lqr_level_set(
        reduced,
        sub,
        shield.barriers,
        shield.low,
        shield.high,
        shield.dt,
        shield.substeps,
        barrier_fraction=barrier_fraction,
    )
    full_gain = tuple((0.0, *row) for row in gain)
    source = f"{level.source} of the reduced model (theta_1 and the rates; c = {level.c:.4g}): a cylinder over theta_0"
    return BackupLaw(law.x_eq, law.u_eq, full_gain, law.horizon, level.terminal, source=source), source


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
    parser.add_argument("--barrier-fraction", type=float, default=0.5, help="of the reduced level set (lqr_level_set)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    law, source = cyclic_law(BackupShield(gym.make(FUR)), args.barrier_fraction)
    options: dict[str, dict[str, BackupLaw]] = {"LQR (6.39), shipped": {}, "without theta_0 term": {"backup": law}}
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
    print(f"the reduced law's backup set: {source}")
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
