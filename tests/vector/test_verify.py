"""shieldgym verify: the confidence bound, replayable episodes, what it finds."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs.errors import ParameterError
from training.cli import main
from training.commands.verify import clopper_pearson_upper, replay, verify
from training.configs import VerifyConfig
from training.policies.adversaries import episode_uniform

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "verify"


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 100_000))
def test_zero_events_bound_is_the_closed_form(n: int) -> None:
    assert clopper_pearson_upper(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)


def test_bound_with_events_covers_the_rate() -> None:
    assert 0.1 < clopper_pearson_upper(10, 100) < 0.2
    assert clopper_pearson_upper(5, 5) == 1.0


def test_counter_based_numbers_are_uniform_and_depend_on_the_seed_only() -> None:
    u = episode_uniform(np.arange(20_000), 1, 3)
    assert 0.0 <= u.min() and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.01
    assert episode_uniform([7], 1, 3)[0] == u[7]
    assert episode_uniform([7], 2, 3)[0] != u[7]


def test_shipped_configs_load() -> None:
    paths = sorted(CONFIGS.glob("*.yaml"))
    assert len(paths) >= 5
    for p in paths:
        VerifyConfig.load(p)


@pytest.mark.slow
def test_heavy_arm_violations_are_found_and_replay_in_the_scalar_env(tmp_path: Path) -> None:
    cfg = VerifyConfig.load(CONFIGS / "furuta_ecbf_heavy_arm.yaml")
    report = verify(cfg, episodes=60, out=tmp_path, progress=False)
    assert report["episodes_with_violation"] > 0 and report["worst_margin"] < 0
    assert report["violation_rate_upper_95"] > report["violation_rate"]
    seed = report["worst_episode"]["seed"]
    assert 1.3 * 0.393 <= report["worst_episode"]["params"]["arm_mass"] <= 1.6514 * 0.393
    again = replay(cfg, seed)
    assert again["worst_margin"] == pytest.approx(report["worst_margin"], rel=1e-6, abs=1e-9)
    assert again["violating_steps"] > 0
    assert {"report.json", "report.md", "worst_margins.png"} <= {p.name for p in tmp_path.iterdir()}
    assert json.loads((tmp_path / "report.json").read_text())["episodes"] == 60


def test_a_safe_agent_and_shield_report_zero_with_the_bound(tmp_path: Path) -> None:
    cfg = dataclasses.replace(VerifyConfig.load(CONFIGS / "rwp_ecbf.yaml"), agents=("uniform", "policy"), batch=100)
    report = verify(cfg, episodes=200, progress=False)
    assert report["episodes_with_violation"] == 0 and report["worst_margin"] > 0
    assert report["agents"] == {"uniform": 100, "policy": 100}
    assert report["violation_rate_upper_95"] == pytest.approx(1 - 0.05 ** (1 / 200))


@pytest.mark.slow
def test_the_backup_shield_holds_against_every_agent_and_the_workers_give_the_same_report() -> None:
    """Zero violations and zero infeasible steps with the pushing agents; initial states outside the certified
    set are redrawn (here: a horizon too short for some of the maglev's random starts), replayably."""
    cfg = dataclasses.replace(
        VerifyConfig.load(CONFIGS / "maglev_backup.yaml"),
        shield={"type": "backup", "horizon": 0.05},
        agents=("uniform", "bang_bang", "greedy"),
        batch=24,
        episode_seconds=0.05,
    )
    report = verify(cfg, episodes=48, progress=False)
    assert report["episodes_with_violation"] == 0 and report["infeasible_steps"] == 0
    assert report["initial_state_redraws"] > 0 and report["worst_margin"] > 0
    assert verify(cfg, episodes=48, progress=False, workers=2) == report
    seed = report["worst_episode"]["seed"]
    again = replay(cfg, seed)
    assert again["worst_margin"] == pytest.approx(report["worst_margin"], rel=1e-6, abs=1e-12)
    assert again["infeasible_steps"] == 0


def test_cli_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["verify", str(CONFIGS / "acc_cbf.yaml"), "--episodes", "20", "--out", str(tmp_path), "--no-progress"])
        == 0
    )
    assert "violation rate" in capsys.readouterr().out
    # a bad value or file: one line naming it, exit status 2, no traceback
    assert main(["verify", str(CONFIGS / "acc_cbf.yaml"), "--episodes", "0", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert (
        err.strip().splitlines()[-1] == "shieldgym verify: error: argument --episodes: must be an integer >= 1, got '0'"
    )
    assert "Traceback" not in err
    assert main(["verify", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    base = {"env": {"id": "safe_envs/AdaptiveCruise-v0"}, "shield": {"type": "cbf"}}
    with pytest.raises(ParameterError, match="agents"):
        VerifyConfig.from_dict({**base, "agents": ["uniformm"]})
    with pytest.raises(ParameterError, match="policy"):
        VerifyConfig.from_dict({**base, "agents": ["policy"]})
    with pytest.raises(ParameterError, match="unknown keys"):
        VerifyConfig.from_dict({**base, "episode": 3})
    with pytest.raises(ParameterError, match="shield"):
        VerifyConfig.from_dict({"env": {"id": "safe_envs/AdaptiveCruise-v0"}})
