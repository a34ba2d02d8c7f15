"""Per-step time of every shield and solver on the thesis plants, beside the unshielded env and Pendulum-v1.

All measured in the same run, interleaved, medians over repeats; printed as
microseconds per step and as ratios to the unshielded env and to Pendulum-v1.
The ``osqp-setup-every-step`` row builds a fresh OSQP workspace at every step,
to show what the warm workspace saves.

    python benchmarks/shield_overhead.py [--steps 400] [--repeats 3] [--match backup]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
import warnings
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from shields import BackupShield, CBFShield, DCBFShield, ECBFShield, OSQPSolver, RECBFShield, SMCBFShield

RWP, FUR, MAG, ACC, PED, DEL = (
    "safe_envs/ReactionWheelPendulum-v0",
    "safe_envs/FurutaPendulum-v0",
    "safe_envs/Maglev-v0",
    "safe_envs/AdaptiveCruise-v0",
    "safe_envs/AdaptiveCruisePedals-v0",
    "safe_envs/CruiseDelay-v0",
)
MAG_GAINS = [[2000, 200], [2000, 200], [2000, 500]]
BASE = {
    "Pendulum-v1": "Pendulum-v1",
    "RWP": "ReactionWheelPendulum-v0 (no shield)",
    "Furuta": "FurutaPendulum-v0 (no shield)",
    "Maglev": "Maglev-v0 (no shield)",
    "ACC": "AdaptiveCruise-v0 (no shield)",
    "Pedals": "AdaptiveCruisePedals-v0 (no shield)",
    "Delay": "CruiseDelay-v0 (no shield)",
}


def configs() -> dict[str, Callable[[], gym.Env]]:
    c: dict[str, Callable[[], gym.Env]] = {"Pendulum-v1": lambda: gym.make("Pendulum-v1")}
    for env_id in (RWP, FUR, MAG, ACC, PED, DEL):
        c[f"{env_id.split('/')[1]} (no shield)"] = lambda e=env_id: gym.make(e, initial_state="random")
    for solver in ("active_set", "osqp", "hildreth", "explicit"):
        c[f"RWP CBF (6.14) {solver}"] = lambda s=solver: CBFShield(
            gym.make(RWP, initial_state="random"), barriers="cbf", gamma=55.0, solver=s
        )
        c[f"RWP ECBF (6.15) {solver}"] = lambda s=solver: ECBFShield(
            gym.make(RWP, initial_state="random"), gains=[2000, 100], solver=s
        )
        c[f"Furuta ECBF {solver}"] = lambda s=solver: ECBFShield(
            gym.make(FUR, initial_state="random"), gains=[1100, 50], solver=s
        )
        c[f"Furuta SMCBF {solver}"] = lambda s=solver: SMCBFShield(
            gym.make(FUR, initial_state="random"), lam=10, eta=5, phi=0.1, delta_max=1, solver=s
        )
        c[f"ACC CBF {solver}"] = lambda s=solver: CBFShield(gym.make(ACC, initial_state="random"), gamma=1.0, solver=s)
        c[f"RWP ECBF pair (6.21) {solver}"] = lambda s=solver: ECBFShield(
            gym.make(RWP, initial_state="random"), barriers="linear_pair", gains=[2000, 100], solver=s
        )
    c["RWP ECBF (6.15) osqp-setup-every-step"] = lambda: ECBFShield(
        gym.make(RWP, initial_state="random"), gains=[2000, 100], solver=OSQPSolver(setup_every_step=True)
    )
    for solver in ("active_set", "osqp", "hildreth"):
        c[f"RWP DCBF (6.21) dt=0.02 {solver}"] = lambda s=solver: DCBFShield(
            gym.make(RWP, dt=0.02, substeps=20, initial_state="random"), barriers="dcbf", gamma_d=0.25, solver=s
        )
        c[f"Maglev ECBF x3 {solver}"] = lambda s=solver: ECBFShield(
            gym.make(MAG, initial_state="random"), gains=MAG_GAINS, solver=s
        )
        c[f"Maglev RECBF x3 {solver}"] = lambda s=solver: RECBFShield(
            gym.make(MAG, initial_state="random"), gains=MAG_GAINS, delta1_max=0.05, delta2_max=0.9, solver=s
        )
    for name, env_id in (("RWP", RWP), ("Furuta", FUR), ("Maglev", MAG), ("ACC", ACC), ("Pedals", PED), ("Delay", DEL)):
        c[f"{name} backup-set shield"] = lambda e=env_id: BackupShield(gym.make(e, initial_state="random"))
    # a Gymnasium env shielded from its own step (safe_envs.discrete, docs/your-env.md)
    c["Pendulum-v1 backup-set shield, its own step"] = _pendulum_shield
    # the rollout without its proved cells (shields.proved_set), beside the shield with them
    c["RWP backup-set shield, no proved cells"] = lambda: BackupShield(
        gym.make(RWP, initial_state="random"), proved_cells=False
    )
    return c


def _pendulum_step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Pendulum-v1's step (g = 10, m = l = 1, dt = 0.05 s)."""
    torque = min(max(u[0], -2.0), 2.0)
    speed = min(max(x[1] + (15.0 * np.sin(x[0]) + 3.0 * torque) * 0.05, -8.0), 8.0)
    return np.array([x[0] + speed * 0.05, speed])


class _NearUpright(gym.Wrapper):  # type: ignore[type-arg]
    """Pendulum-v1 reset near upright (|theta|, |omega| <= 0.1), inside the shield's certified set."""

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        return self.env.reset(seed=seed, options={"x_init": 0.1, "y_init": 0.1})


@functools.lru_cache(maxsize=1)
def _pendulum_design():  # type: ignore[no-untyped-def]
    from safe_envs.discrete import DiscreteModel
    from shields import design_backup

    model = DiscreteModel(_pendulum_step, n=2, m=1)
    limits = [lambda x: 0.3 - x[0], lambda x: 0.3 + x[0]]
    design = design_backup(model, limits, [-2.0], [2.0], 0.05, [0.0, 0.0], box=([-0.3, -3.0], [0.3, 3.0]))
    return model, limits, design


def _pendulum_shield() -> gym.Env:
    model, limits, design = _pendulum_design()
    return BackupShield(
        _NearUpright(gym.make("Pendulum-v1")), model=model, barriers=limits, backup=design.law,
        state_fn=lambda e: e.unwrapped.state,
    )  # fmt: skip


def time_steps(make: Callable[[], gym.Env], steps: int, law: bool = False) -> float:
    """Seconds per step under a uniformly random agent; ``law``: the plant's backup gain as a saturated linear
    law (``u = clip(-K x)``, the pendulums' thesis LQR) where the plant has one."""
    env = make()
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    gain = getattr(env.unwrapped, "BACKUP_GAIN", None) if law else None
    K = None if gain is None else np.asarray(gain, dtype=float)
    low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    for a in actions:
        if K is not None:
            a = np.clip(-K @ env.unwrapped.measured_state, low, high)  # type: ignore[attr-defined]
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset(seed=0)
    return (time.perf_counter() - t0) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--match", default=None, help="only the shields whose name contains this (and the bases)")
    parser.add_argument("--agent", choices=("uniform", "law"), default="uniform", help="law: the plant's LQR")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    cs = {
        k: v
        for k, v in configs().items()
        if args.match is None or args.match in k or k == "Pendulum-v1" or k in BASE.values()
    }
    samples: dict[str, list[float]] = {k: [] for k in cs}
    for _ in range(args.repeats):  # interleaved so that machine noise hits every row alike
        for name, make in cs.items():
            samples[name].append(time_steps(make, args.steps, args.agent == "law"))
    med = {k: statistics.median(v) for k, v in samples.items()}
    pend = med["Pendulum-v1"]
    print(f"{'configuration':42s} {'us/step':>9s} {'x env':>7s} {'x Pendulum-v1':>14s}")
    for name, t in med.items():
        env_key = BASE.get(name.split()[0])
        ratio_env = t / med[env_key] if env_key and env_key != name else float("nan")
        print(f"{name:42s} {t * 1e6:9.1f} {ratio_env:7.1f} {t / pend:14.1f}")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
