"""rl-zoo3, the SB3 users' front end: the project's shield section works as an ``env_wrapper`` with the same
keys as the project's configs, and a shielded agent trains and is replayed with ``rl_zoo3.enjoy``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import safe_envs  # noqa: F401
from safe_envs.errors import ParameterError
from training.builders import shielded

rl_zoo3 = pytest.importorskip("rl_zoo3")  # a dev dependency: installed by `make test`
ENV = "safe_envs/ReactionWheelPendulum-v0"
#: the shield section of configs/train/rwp_ppo_ecbf.yaml, as rl-zoo3 hyperparameters
SHIELD = {"type": "ecbf", "barriers": "linear_pair", "gains": [2000, 100], "model": "linear", "margin": 0.001}
HYPERPARAMS = {
    ENV: {
        "policy": "MlpPolicy",
        "n_timesteps": 512,
        "n_steps": 256,
        "batch_size": 64,
        "env_kwargs": {"initial_state": "random"},
        "env_wrapper": [{"training.builders.shielded": SHIELD}],
    }
}


def test_the_wrapper_rl_zoo3_builds_is_the_configs_shield_and_holds_against_bang_bang() -> None:
    wrapper = rl_zoo3.utils.get_wrapper_class(HYPERPARAMS[ENV])
    env = wrapper(gym.make(ENV, initial_state="random"))
    assert type(env).__name__ == "ECBFShield" and env.model is env.unwrapped.linear_model
    env.reset(seed=0)
    worst = np.inf
    for k in range(2000):  # 2 s of full PWM, switching every 0.1 s
        _, _, terminated, _, info = env.step([1.0 if (k // 100) % 2 == 0 else -1.0])
        worst = min(worst, float(np.min(info["h"])))
        assert not terminated
    assert worst >= 0.0, worst


def test_a_shield_section_without_a_type_is_refused_with_the_valid_types() -> None:
    with pytest.raises(ParameterError, match="needs a 'type'.*ecbf"):
        shielded(gym.make(ENV), gains=[2000, 100])


@pytest.mark.slow
def test_rl_zoo3_trains_behind_the_shield_and_enjoy_replays_it(tmp_path: Path) -> None:
    (tmp_path / "hp.yml").write_text(yaml.safe_dump(HYPERPARAMS))
    common = ["--algo", "ppo", "--env", ENV, "--gym-packages", "safe_envs", "-f", "logs"]
    root = Path(__file__).resolve().parents[2]
    run = {"cwd": tmp_path, "capture_output": True, "text": True, "timeout": 600, "env": _env_with(root)}
    train = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.train", *common, "--conf-file", "hp.yml", "--seed", "0", "--eval-freq", "-1"],
        **run,
    )
    assert train.returncode == 0, train.stderr[-2000:]
    saved = tmp_path / "logs" / "ppo" / "safe_envs-ReactionWheelPendulum-v0_1"
    config = yaml.unsafe_load((saved / "safe_envs-ReactionWheelPendulum-v0" / "config.yml").read_text())
    assert dict(config)["env_wrapper"] == [{"training.builders.shielded": SHIELD}]
    enjoy = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.enjoy", *common, "--exp-id", "1", "-n", "300", "--no-render"], **run
    )
    assert enjoy.returncode == 0, enjoy.stderr[-2000:]


def _env_with(root: Path) -> dict[str, str]:
    """The environment of a child process that imports this source tree (as the installed package does)."""
    import os

    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
