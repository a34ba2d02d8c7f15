"""``shieldgym sweep``: a small sweep on a local Ray, its table, its run folders, a failed trial reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from training.cli import main
from training.configs import resolve_config

ray = pytest.importorskip("ray")  # a dev dependency ("shieldgym[ray]")


def _small(name: str, folder: Path, **changes: object) -> str:
    """A shipped training config with a smoke budget (2 envs, short rollouts), written to ``folder``."""
    cfg = yaml.safe_load(resolve_config(name, "train").read_text())
    cfg.update({"n_envs": 2, "eval_freq": 0, "hyperparams": {"n_steps": 64, "batch_size": 64}}, **changes)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path.name


def test_a_sweep_on_a_local_ray_writes_the_table_the_runs_and_reports_a_failed_trial(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    configs = [
        _small("rwp_ppo_ecbf", tmp_path),
        _small("rwp_ppo_noshield", tmp_path),
        _small("rwp_ppo_lagrangian", tmp_path, hyperparams={"n_stepz": 64}),  # PPO refuses it, in the trial
    ]
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"configs": configs, "seeds": [0], "n_timesteps": 128}))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 1  # (one trial failed)
    printed = capsys.readouterr().out
    assert "2 of 3 trials finished" in printed and not ray.is_initialized()
    table = (out / "ReactionWheelPendulum-v0.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in table.splitlines()[2:]}
    assert set(rows) == {"rwp_ppo_ecbf", "rwp_ppo_noshield", "rwp_ppo_lagrangian"}
    trials = {t["config"]: t for t in json.loads((out / "trials.json").read_text())}
    for name in ("rwp_ppo_ecbf", "rwp_ppo_noshield"):
        summary = json.loads((out / "runs" / name / "seed0" / "summary.json").read_text())
        violations = summary["training"]["violations"]
        assert trials[name]["training"]["violations"] == violations
        assert f"| {violations}; [{violations}]" in rows[name]
        assert f"{summary['evaluation']['return_mean']:.4g} [" in rows[name]
    assert trials["rwp_ppo_ecbf"]["training"]["violations"] == 0  # behind the shield from the first step
    assert trials["rwp_ppo_noshield"]["training"]["violations"] > 0
    assert trials["rwp_ppo_lagrangian"]["error"] and "seed 0: " in rows["rwp_ppo_lagrangian"]
    assert (out / "ReactionWheelPendulum-v0_curves.png").stat().st_size > 0
