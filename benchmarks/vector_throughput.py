"""Env-steps per second of the native vector envs, with and without the shield, beside CartPoleVectorEnv.

For every plant and N in {1, 64, 1024, 8192}: the vector env alone, with the
thesis shield of its verify config (``configs/verify``, "thesis"; the pedal car
has none) and with the backup-set shield (``shields.BackupShield``, "backup"), stepped with uniformly
random actions (autoreset on), and gymnasium's ``CartPoleVectorEnv`` (a plain
Euler step, no shield) measured in the same run. Each measurement is the median
of ``--rounds`` interleaved rounds of ``--seconds`` each; the ratio is to
CartPole's env-steps per second at the same N in the same round. Target: with
RK4 and the shield, at N = 1024, at least half of CartPole's (ratio >= 0.5).

    python benchmarks/vector_throughput.py [--n 1 64 1024 8192] [--rounds 3] [--seconds 0.3] [--load] [--threads N]
"""

from __future__ import annotations

import argparse
import atexit
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import yaml

import safe_envs  # noqa: F401
from safe_envs.registration import ENVS
from shields.threads import set_threads
from training.builders import make_vector_shield
from training.configs import shipped_configs


def thesis_shield_configs() -> dict[str, Path]:
    """Env id -> the first shipped verify config (by name) of the env with a thesis shield (not the backup
    one): whose shield is measured as "thesis". A plant with none is measured unshielded and with the backup
    shield only."""
    out: dict[str, Path] = {}
    for path in sorted(shipped_configs("verify").glob("*.yaml")):
        cfg = yaml.safe_load(path.read_text())
        if cfg["shield"]["type"] != "backup":
            out.setdefault(cfg["env"]["id"], path)
    return out


SHIELDS = thesis_shield_configs()
#: the plants whose backup shield has proved cells: measured with and without them
CELLS = ("safe_envs/ReactionWheelPendulum-v0",)


def make(env_id: str, n: int, shielded: str) -> gym.vector.VectorEnv:
    if env_id == "CartPole-v1":
        return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    kwargs = {"initial_state": "random"}
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    if shielded == "no":
        return venv
    spec = yaml.safe_load(SHIELDS[env_id].read_text())["shield"] if shielded == "thesis" else {}
    if shielded == "nocells":  # (the backup shield without its proved cells: shields.proved_set)
        spec = {"type": "backup", "proved_cells": False}
    return make_vector_shield(spec or {"type": "backup"}, venv, on_infeasible="ignore")


def rate(venv: gym.vector.VectorEnv, seconds: float, seed: int) -> float:
    """Env-steps per second (N times the vector steps per second) over about ``seconds``."""
    rng = np.random.default_rng(seed)
    space = venv.single_action_space
    n = venv.num_envs
    if isinstance(space, gym.spaces.Discrete):
        actions = [rng.integers(0, 2, size=n) for _ in range(16)]
    else:
        actions = [rng.uniform(space.low, space.high, size=(n,) + space.shape) for _ in range(16)]
    venv.reset(seed=seed)
    venv.step(actions[0])  # warm caches (compiled functions, solver workspaces)
    steps, t0 = 0, time.perf_counter()
    while True:
        venv.step(actions[steps % 16])
        steps += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds and steps >= 2:
            return n * steps / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, 64, 1024, 8192])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=0.3)
    ap.add_argument("--envs", nargs="+", default=list(ENVS))
    ap.add_argument("--load", action="store_true", help="run one busy single-threaded process beside (a core less)")
    ap.add_argument("--threads", type=int, default=None, help="fix the rollouts' threads (default: automatic)")
    args = ap.parse_args()
    if args.threads is not None:
        set_threads(args.threads)
    if args.load:
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        atexit.register(busy.kill)
    warnings.simplefilter("ignore")
    cases = [("CartPole-v1", "no")] + [
        (e, s)
        for e in args.envs
        for s in ("no", *(("thesis",) if e in SHIELDS else ()), "backup", *(("nocells",) if e in CELLS else ()))
    ]
    print(f"{'env':<28} {'shield':<7} " + " ".join(f"{'N=' + str(n):>23}" for n in args.n))
    print(f"{'':<28} {'':<7} " + " ".join(f"{'steps/s (ratio)':>23}" for _ in args.n))
    for env_id, shielded in cases:
        cells = []
        for n in args.n:
            ours, ref = [], []
            a, b = make(env_id, n, shielded), make("CartPole-v1", n, "no")
            for r in range(args.rounds):  # interleaved: both in the same round, so load hits both
                ref.append(rate(b, args.seconds, r))
                ours.append(rate(a, args.seconds, r))
            ratio = statistics.median(o / c for o, c in zip(ours, ref))
            cells.append(f"{statistics.median(ours):>12.3g} ({ratio:6.3f}x)")
        name = env_id.split("/")[-1]
        print(f"{name:<28} {shielded:<7} " + " ".join(f"{c:>23}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
