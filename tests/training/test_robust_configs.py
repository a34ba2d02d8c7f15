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


@pytest.mark.slow  # (one PPO rollout of each shipped config behind its robust shield, then compare: minutes)
@pytest.mark.parametrize("name", CONFIGS)
def test_compare_rows_behind_a_shipped_backup_shield_hold_under_the_perturbed_dynamics(name: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """What `shieldgym compare` reports for a run of a shipped config: its learned policy (here after one PPO
    rollout: the shield certifies any agent) and its law, both behind the shield, under the nominal and the
    perturbed (real) dynamics: no violating step, no failure, and the shield's model holds the plant."""
    from training.commands.compare import COMPARE_HEADER, HOLDS, compare
    from training.learning import train

    cfg = load_train_config(shipped_configs("train") / f"{name}.yaml")
    one_rollout = cfg.hyperparams["n_steps"] * cfg.n_envs
    train(cfg.replace(n_timesteps=one_rollout), tmp_path / "run", progress_bar=False)
    rows = compare(tmp_path / "run", episodes=1, progress=False)
    col = {h: i for i, h in enumerate(COMPARE_HEADER)}
    shielded = [r for r in rows if r[col["policy"]].endswith("+ shield")]
    assert {(r[col["policy"]], r[col["dynamics"]]) for r in shielded} == {
        (p, d) for p in ("learned + shield", "nominal law + shield") for d in ("nominal", "real")
    }
    for r in shielded:
        assert float(r[col["violating steps / episode"]]) == 0.0 and float(r[col["failure rate"]]) == 0.0, r
        assert r[-1] == HOLDS, r
