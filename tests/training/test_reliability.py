"""Runs that cannot lie: bad configs and arguments end in one line and exit 2, run folders are atomic,
Ctrl-C saves the model and says so, and ``--resume`` continues to the budget."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from stable_baselines3 import PPO

from training.cli import main

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "train" / "rwp_ppo_ecbf.yaml"
VERIFY = ROOT / "configs" / "verify" / "rwp_ecbf.yaml"
TINY = {  # a run of seconds: PPO without a shield, short episodes
    "algo": "ppo",
    "env": {"id": "safe_envs/ReactionWheelPendulum-v0", "kwargs": {"initial_state": "random"}},
    "max_episode_seconds": 0.5,
    "n_envs": 1,
    "n_timesteps": 256,
    "seed": 0,
    "hyperparams": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
}


def _config(tmp_path: Path, base: Path | dict, name: str, **changes: object) -> Path:
    d = yaml.safe_load(base.read_text()) if isinstance(base, Path) else json.loads(json.dumps(base))
    for key, value in changes.items():
        *parents, leaf = key.split(".")
        node = d
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


BAD_TRAIN = {  # key -> (change, words the error must hold)
    "shield key": ({"shield.gainz": [1, 2]}, "gainz"),
    "env kwarg": ({"env.kwargs.initial_stat": "random"}, "initial_stat"),
    "hyperparams": ({"hyperparams.n_steps": -5}, "n_steps"),
    "episode seconds": ({"max_episode_seconds": -1}, "max_episode_seconds"),
    "penalty": ({"intervention_penalty": float("inf")}, "intervention_penalty"),
    "policy key": ({"baseline.policy.reference_state": [0]}, "reference_state"),
    "normalize": ({"normalize": "yes"}, "normalize"),
    "noise type": ({"hyperparams.noise_type": "gaussian", "hyperparams.noise_std": 0.1}, "'gaussian'"),
    "noise std": ({"hyperparams.noise_type": "normal", "hyperparams.noise_std": -1}, "noise_std"),
}


@pytest.mark.parametrize("case", sorted(BAD_TRAIN))
def test_a_bad_train_config_ends_in_one_line_and_exit_2(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    changes, words = BAD_TRAIN[case]
    path = _config(tmp_path, CONFIG, "bad", **changes)
    out = tmp_path / "run"
    assert main(["train", str(path), "--timesteps", "64", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("shieldgym train: error:") and words in err, err
    assert not out.exists() and not list(tmp_path.glob(".run.partial-*"))  # nothing left behind


@pytest.mark.parametrize(
    "argv",
    [
        ["train", str(CONFIG), "--seed", "-1"],
        ["train", str(CONFIG), "--timesteps", "0"],
        ["train", str(CONFIG), "--timesteps", "-5"],
        ["demo", "--seconds", "nan"],
        ["demo", "--seconds", "-1"],
        ["verify", str(VERIFY), "--episodes", "0"],
        ["train"],
    ],
    ids=lambda a: " ".join(a[:1] + a[2:]),
)
def test_bad_arguments_end_in_one_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(argv)
    except SystemExit as stop:  # (argparse's own errors)
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"shieldgym {argv[0]}: error:"), err


def test_a_misspelt_shield_key_in_a_verify_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _config(tmp_path, VERIFY, "bad", **{"shield.gainz": [1, 2]}, episodes=4, batch=4)
    assert main(["verify", str(path), "--out", str(tmp_path / "v"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "gainz" in err


def test_an_existing_run_is_refused_and_overwrite_replaces_it_only_when_done(tmp_path: Path) -> None:
    path = _config(tmp_path, TINY, "tiny")
    out = tmp_path / "run"
    out.mkdir()
    (out / "model.zip").write_text("an older run")
    assert main(["train", str(path), "--out", str(out), "--no-progress"]) == 2
    assert (out / "model.zip").read_text() == "an older run"
    bad = _config(tmp_path, TINY, "bad", **{"hyperparams.n_steps": -5})
    assert main(["train", str(bad), "--out", str(out), "--overwrite", "--no-progress"]) == 2
    assert (out / "model.zip").read_text() == "an older run"  # a failed run replaces nothing
    assert main(["train", str(path), "--out", str(out), "--overwrite", "--no-progress"]) == 0
    assert PPO.load(out / "model.zip").num_timesteps >= 256
    assert json.loads((out / "summary.json").read_text())["interrupted"] is False
    assert not list(tmp_path.glob(".run.*"))


def _episode_logged(tmp_path: Path) -> bool:
    """Whether a monitor file of the run has a finished episode (its two header lines and a row). The file
    itself exists from the env's creation, before the model is built and learning starts."""
    for f in tmp_path.glob(".run.partial-*/monitor/*.csv"):
        if len(f.read_text().splitlines()) >= 3:
            return True
    return False


@pytest.mark.slow
def test_ctrl_c_saves_a_loadable_model_marked_interrupted_and_resume_reaches_the_budget(tmp_path: Path) -> None:
    path = _config(tmp_path, TINY, "long", n_timesteps=10_000_000)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "training.cli", "train", str(path), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not _episode_logged(tmp_path):  # learning has started: an episode ended in the training loop
        assert proc.poll() is None and time.monotonic() - t0 < 300, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "--resume" in err.strip().splitlines()[-1] and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and 0 < summary["timesteps"] < 10_000_000
    assert PPO.load(out / "model.zip").num_timesteps == summary["timesteps"]
    budget = summary["timesteps"] + 1024  # (two episodes of 500 steps)
    assert main(["train", "--resume", str(out), "--timesteps", str(budget), "--no-progress"]) == 0
    resumed = json.loads((out / "summary.json").read_text())
    assert resumed["interrupted"] is False and resumed["parts"] == 2 and resumed["timesteps"] >= budget
    assert resumed["training"]["episodes"] > summary["training"]["episodes"]
    assert "evaluation" in resumed and list((out / "monitor" / "part1").glob("*.monitor.csv"))
