"""What the commands print at the end: a table, and where they wrote their files (a replay hint that can be
copied and run)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from training.cli import main
from training.learning import EVALUATIONS
from training.report import TRAIN_HEADER, format_train_summary

from .test_reliability import TINY, _config


def test_train_ends_with_a_table_and_its_folder_not_raw_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _config(tmp_path, TINY, "tiny")
    out = tmp_path / "run"
    assert main(["train", str(path), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert not any(line.lstrip().startswith(("{", '"')) for line in printed)  # (no JSON dump)
    assert all(h in printed[0] for h in TRAIN_HEADER)
    assert printed[2].startswith("| training") and "evaluation, nominal dynamics" in printed[3]
    assert "evaluation, perturbed dynamics" in printed[4]
    assert printed[-1].startswith(f"saved in {out}")
    summary = json.loads((out / "summary.json").read_text())
    rate = summary["training"]["interventions"] / summary["plant_steps"]
    assert f"{rate:.3g}" in printed[2] and f"{summary['timesteps']} / {summary['plant_steps']}" in printed[2]


def test_the_train_table_counts_interventions_per_plant_step() -> None:
    """5392 interventions over 2048 agent steps of 10 plant steps: 0.263 per plant step, not "5392"."""
    summary = {
        "timesteps": 2048, "plant_steps": 20480, "interrupted": False,
        "training": {"episodes": 4, "violations": 0, "episodes_with_violation": 0, "interventions": 5392},
        "evaluation": {"violating_steps": 0.0, "failure_rate": 0.0, "intervention_rate": 0.25, "return_mean": -12.5,
                       "return_std": 1.5},
        "evaluation_perturbed": "interrupted",
    }  # fmt: skip
    rows = format_train_summary(summary, EVALUATIONS).splitlines()
    assert "0.263" in rows[2] and "5392" not in rows[2]
    assert "-12.5 +/- 1.5" in rows[3] and "0% of episodes" in rows[3]
    assert "interrupted" in rows[4]


def test_verify_prints_a_replay_hint_by_the_name_typed_and_its_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "v"
    assert main(["verify", "rwp_ecbf", "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    hint = next(line for line in lines if line.startswith("replay the worst episode"))
    assert hint.split(": ", 1)[1].startswith("shieldgym verify rwp_ecbf --replay ")
    assert lines[-1] == f"saved in {out}"


def test_verify_counts_episodes_as_one_batch_runs() -> None:
    """The bar is over episodes, and one batch moves it as its steps run, not only when it ends."""
    import numpy as np

    from training.commands.verify import run_batch
    from training.configs import VerifyConfig, resolve_config

    cfg = VerifyConfig.load(resolve_config("rwp_ecbf", "verify")).replace(episode_seconds=0.2)
    seen: list[int] = []
    run_batch(cfg, np.arange(8), seen.append)
    assert len(seen) >= 50 and seen == sorted(seen) and seen[0] == 0 and 0 < seen[-1] < 8


def test_run_jobs_moves_the_bar_by_each_jobs_reported_units() -> None:
    from training.parallel import Backend, run_jobs

    moves: list[int] = []

    def job(size: int, progress=None) -> int:  # type: ignore[no-untyped-def]
        for done in range(size):
            progress(done)
            moves.append(done)
        return size

    assert run_jobs(job, [(3,), (5,)], Backend(1), progress=False, sizes=[3, 5]) == [3, 5]
    assert moves == [0, 1, 2, 0, 1, 2, 3, 4]
    assert run_jobs(lambda size: size, [(2,)], Backend(1), progress=False) == [2]  # (no sizes: no progress=)
