"""How much the backup-set shield allows, beside the thesis shields.

1. Certified fraction: of ``--samples`` states drawn uniformly from each plant's
   safe set (the limited quantity over its whole safe range, the other states
   over the ranges of the env's random initial states), the fraction that lies
   in the backup shield's certified set, and the fraction inside the backup set
   itself (what a shield of one-step rows into that set would allow).
2. The thesis experiments of ``configs/thesis`` that have a shield, under
   nominal dynamics, run with the thesis's shield and again with the backup
   shield in its place (same law, same activation time), and with both: the
   thesis shield in front of the backup shield (the agent's action goes through
   the thesis shield, its output through the backup shield, whose guarantee
   holds: it acts last): peak of the limited quantity over its bound, tracking
   RMSE (and its ratio to the thesis shield's), the intervention rate and the
   mean correction of the shield that takes the agent's action (in the stacked
   row also the backup shield's intervention rate). In place of a robust thesis
   shield (SMCBF, RECBF: built to keep a margin from the bound) the backup
   shield runs a second time with a margin of its own: the limited quantity kept
   within ``SPARE`` (95 %) of its bound.

    python benchmarks/backup_permissiveness.py [--samples 20000] [--plants ID ...] [--only NAME ...] [--quick]
        [--no-fractions] [--no-experiments]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import gymnasium as gym
import numpy as np
import yaml

import safe_envs  # noqa: F401
from safe_envs.maglev import state_from_outputs
from safe_envs.registration import ENVS
from shields import BackupShield
from training.builders import experiment_env, make_shield
from training.commands.reproduce import run_experiment
from training.configs import load_experiments, shipped_configs


def backup_plants() -> tuple[str, ...]:
    """The env ids of the shipped verify configs of the backup-set shield under nominal dynamics (one per
    plant that has a backup law), in the order of ``ENVS``."""
    ids = set()
    for path in shipped_configs("verify").glob("*.yaml"):
        cfg = yaml.safe_load(path.read_text())
        if cfg["shield"]["type"] == "backup" and not cfg.get("mismatch"):
            ids.add(cfg["env"]["id"])
    return tuple(e for e in ENVS if e in ids)


PLANTS = backup_plants()
ROBUST_THESIS_SHIELDS = ("smcbf", "recbf")
SPARE = 0.95  # in place of a robust thesis shield, the backup shield keeps |q| <= SPARE q_max


def spare_margin(env_id: str, spare: float = SPARE) -> float:
    """The backup shield's ``margin`` (units of h) that keeps ``|q| <= spare q_max`` for the env's one quadratic
    barrier ``q_max^2 - q^2``: ``h(0) (1 - spare^2)``."""
    env = gym.make(env_id).unwrapped
    if len(env.barriers) != 1 or "limit" not in env.barriers[0].name:
        raise ValueError(f"{env_id}: spare_margin needs one quadratic limit barrier, got {env.barriers}")
    return float(env.barriers[0].value(np.zeros(len(env.model.states)))) * (1.0 - spare**2)


def safe_states(env_id: str, count: int, rng: np.random.Generator) -> np.ndarray:
    """States uniform in the safe set: the limited quantity over its safe range, the others over the env's
    random initial ranges."""
    base = gym.make(env_id).unwrapped
    if env_id.endswith("Maglev-v0"):
        p = base.nominal_params
        return state_from_outputs(np.array(p.r_rs) + rng.uniform(-p.r_b, p.r_b, size=(count, 3)), p)
    if hasattr(base, "angle_max"):
        _, low, high = base.initial_box()
        x = rng.uniform(low, high, size=(count, low.size))
        x[:, base.ANGLE_INDEX] = rng.uniform(-base.angle_max, base.angle_max, size=count)
        return x
    v_c = base.scenario.cruise_speed
    v = rng.uniform(0.0, v_c, size=count)
    x = np.zeros((count, base.state.size))  # the pedal car's lags at rest
    x[:, :3] = np.stack(
        [v, 1.8 * v + rng.uniform(0.0, 60.0, size=count), np.full(count, base.scenario.leader_speed(0))], 1
    )
    return x


def certified_fractions(samples: int, plants: tuple[str, ...] = PLANTS) -> None:
    print(f"{'plant':<28} {'certified fraction':>19} {'in the backup set':>18} {'check us/state':>15}")
    for env_id in plants:
        sh = BackupShield(gym.make(env_id))
        x = safe_states(env_id, samples, np.random.default_rng(0))
        pending = None if sh.pending_fn is None else np.zeros((samples, len(sh.pending_fn(sh.env)), 1))
        sh.certified(x[:2], None if pending is None else pending[:2])  # compile
        t0 = time.perf_counter()
        ok = sh.certified(x, pending)
        us = (time.perf_counter() - t0) / samples * 1e6
        in_set = np.all(sh.backup_set_values(x) >= 0.0, axis=1).mean()  # what one-step rows into it would allow
        print(f"{env_id.split('/')[1]:<28} {ok.mean():>19.3f} {in_set:>18.3f} {us:>15.1f}", flush=True)


def thesis_rows(only: list[str] | None, quick: bool) -> None:
    exps = [
        e
        for e in load_experiments(only=only)
        if e.shield and e.env_kwargs.get("dynamics", "nominal") == "nominal" and "Pedals" not in e.env_id
    ]
    head = (
        "experiment",
        "shield",
        "outcome",
        "peak / bound",
        "tracking RMSE",
        "x thesis",
        "intervention rate",
        "mean corr.",
    )
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for e in exps:
        backup = {"type": "backup", "active_after": float(e.shield.get("active_after", 0.0))}
        thesis, ours = (run_experiment(x, quick=quick) for x in (e, dataclasses.replace(e, shield=backup)))
        behind = experiment_env(dataclasses.replace(e, shield=backup))  # the plant behind the backup shield
        both = run_experiment(e, quick=quick, env=make_shield(e.shield, behind))
        name = "thesis " + e.shield["type"].upper()
        last = f"{name}, then backup (backup: {behind.total_interventions / len(both.t):.3f})"
        rows = [(name, thesis), ("backup", ours), (last, both)]
        if e.shield["type"] in ROBUST_THESIS_SHIELDS:
            spare = dataclasses.replace(e, shield={**backup, "margin": spare_margin(e.env_id)})
            rows.append((f"backup, margin: peak <= {SPARE:g}", run_experiment(spare, quick=quick)))
        for label, r in rows:
            ratio = r.tracking_rmse / thesis.tracking_rmse
            print(
                f"| {e.name} | {label} | {r.outcome} | {r.peak_ratio:.6f} | {r.tracking_rmse:.4g} | {ratio:.3f} | "
                f"{r.intervention_rate:.3f} | {r.mean_correction:.3g} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--only", nargs="+", default=None, help="thesis experiments to run (default: every one)")
    ap.add_argument("--quick", action="store_true", help="the experiments' quick horizons")
    ap.add_argument("--no-fractions", action="store_true", help="skip the certified fractions")
    ap.add_argument("--plants", nargs="+", default=list(PLANTS), help="plants of the certified fractions")
    ap.add_argument("--no-experiments", action="store_true", help="skip the thesis experiments")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if not args.no_fractions:
        certified_fractions(args.samples, tuple(args.plants))
        print()
    if not args.no_experiments:
        thesis_rows(args.only, args.quick)


if __name__ == "__main__":
    main()
