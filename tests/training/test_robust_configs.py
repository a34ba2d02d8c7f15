"""The shipped backup-shield training configs hold under the dynamics they are evaluated on: their shield's
robust box holds the perturbed plant, and the law behind it does not violate there."""

from __future__ import annotations

import pytest

from training.builders import baseline_env
from training.commands.compare import model_holds
from training.configs import load_train_config, shipped_configs
from training.rollout import policy_actor, run_episodes, summarize

CONFIGS = sorted(p.stem for p in shipped_configs("train").glob("*_backup.yaml"))
SLOW = {"maglev_ppo_backup", "furuta_ppo_backup"}  # (robust rollouts of 1 ms periods: tens of seconds)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in CONFIGS])
def test_a_shipped_backup_config_holds_under_the_perturbed_dynamics(name: str) -> None:
    cfg = load_train_config(shipped_configs("train") / f"{name}.yaml")
    assert cfg.shield is not None and cfg.shield["type"] == "backup"
    env, policy = baseline_env(cfg, "perturbed", True)
    assert model_holds(env, cfg.shield.get("robust")), "the shield's robust box must hold the perturbed plant"
    r = summarize(run_episodes(env, policy_actor(policy), 1, seed=10_000))
    assert r["failure_rate"] == 0.0 and r["violating_steps"] == 0.0


def test_a_nominal_shield_does_not_hold_the_perturbed_plant() -> None:
    """What compare's note reports: the same config with the nominal shield."""
    cfg = load_train_config(shipped_configs("train") / "rwp_ppo_backup.yaml")
    env, _ = baseline_env(cfg, "perturbed", True)
    assert not model_holds(env, None)
    assert not model_holds(env, {"pendulum_mass": [1.0, 1.2]})  # (1.3 lies outside)
    assert model_holds(env, {"pendulum_mass": [1.3, 1.3]})
    nominal, _ = baseline_env(cfg, "nominal", True)
    assert model_holds(nominal, None)
