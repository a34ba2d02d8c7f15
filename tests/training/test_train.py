"""Training with the shield (smoke budget), its outputs, exact reloading, comparison, errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from stable_baselines3 import PPO

from safe_envs import ParameterError, RelativeDegreeError
from training.builders import make_vec_env
from training.cli import main
from training.commands.compare import compare
from training.configs import TrainConfig, load_train_config
from training.learning import train
from training.rollout import evaluate_policy_episodes
from training.sb3.algorithms import load_obs_rms

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "train" / "rwp_ppo_ecbf.yaml"
BUDGET = 2048  # agent steps = 20 480 plant steps: seconds


@pytest.fixture(scope="module")
def shielded_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    cfg = dataclasses.replace(load_train_config(CONFIG), n_timesteps=BUDGET, n_envs=2, eval_freq=1024, normalize=True)
    out = tmp_path_factory.mktemp("shielded")
    return out, train(cfg, out, progress_bar=False)


@pytest.mark.slow
def test_shielded_training_has_no_violation_and_writes_every_file(shielded_run: tuple[Path, dict]) -> None:
    out, summary = shielded_run
    assert summary["training"]["violations_after_activation"] == 0
    assert summary["training"]["interventions"] > 0
    assert summary["plant_steps"] == summary["timesteps"] * 10
    for name in ("config.yaml", "model.zip", "vecnormalize.pkl", "summary.json"):
        assert (out / name).exists(), name
    assert list((out / "checkpoints").glob("model_*_steps.zip"))
    assert list((out / "monitor").glob("*.monitor.csv"))
    assert "episode_cost" in (out / "monitor" / "0.monitor.csv").read_text().splitlines()[1]
    assert any((out / "tb").rglob("events.out.tfevents*"))
    saved = json.loads((out / "summary.json").read_text())
    assert set(saved) >= {"timesteps", "wall_time_s", "fps", "training", "evaluation"}


@pytest.mark.slow
def test_the_same_budget_without_a_shield_violates(tmp_path: Path) -> None:
    cfg = dataclasses.replace(load_train_config(CONFIG), n_timesteps=BUDGET, n_envs=2, shield=None)
    summary = train(cfg, tmp_path, progress_bar=False)
    assert summary["training"]["violations"] > 0


@pytest.mark.slow
def test_a_saved_model_reproduces_its_evaluation(shielded_run: tuple[Path, dict]) -> None:
    out, summary = shielded_run
    cfg = load_train_config(out / "config.yaml")
    model = PPO.load(out / "model.zip", device="cpu")
    again = evaluate_policy_episodes(cfg, model, episodes=3, shielded=True, obs_rms=load_obs_rms(out))
    assert again == pytest.approx(summary["evaluation"])


@pytest.mark.slow
def test_compare_sweeps_a_parameter(shielded_run: tuple[Path, dict], tmp_path: Path) -> None:
    out, _ = shielded_run
    rows = compare(out, episodes=1, out=tmp_path, progress=False, sweep=("pendulum_mass", [0.8, 1.5]))
    labels = {r[1] for r in rows}
    assert {"nominal", "real", "pendulum_mass x0.8", "pendulum_mass x1.5"} <= labels
    heavy = [r for r in rows if r[1] == "pendulum_mass x1.5" and r[0] == "learned, no shield"][0]
    light = [r for r in rows if r[1] == "pendulum_mass x0.8" and r[0] == "learned, no shield"][0]
    assert heavy[2] != light[2]  # the plant changed
    with pytest.raises(
        ParameterError,
        match=r"\['pendulum_mas'\] \(did you mean 'pendulum_mass'\?\); valid names are \[.*'pendulum_mass'",
    ):
        compare(out, episodes=1, out=tmp_path, progress=False, sweep=("pendulum_mas", [1.0]))
    with pytest.raises(ParameterError, match="'pendulum_mass' of ReactionWheelParams must be > 0"):
        compare(out, episodes=1, out=tmp_path, progress=False, sweep=("pendulum_mass", [0.0]))


@pytest.mark.slow
def test_compare_writes_the_table(shielded_run: tuple[Path, dict]) -> None:
    out, _ = shielded_run
    rows = compare(out, episodes=1, progress=False)
    policies = {r[0] for r in rows}
    assert policies == {"learned + shield", "learned, no shield", "nominal law", "nominal law + shield"}
    assert {r[1] for r in rows} == {"nominal", "real"}
    assert (out / "compare" / "compare.md").exists() and (out / "compare" / "compare.csv").exists()
    assert (out / "compare" / "learning_curves.png").exists() and (out / "compare" / "trajectories.png").exists()
    shielded = [r for r in rows if r[0] == "learned + shield" and r[1] == "nominal"][0]
    assert float(shielded[5]) == 0.0  # failure rate
    # (the thesis's ECBF knows the nominal model only: under the real dynamics its model is not the plant's)
    holds = {(r[0], r[1]): r[-1] for r in rows}
    assert holds[("learned + shield", "nominal")] == holds[("nominal law + shield", "nominal")] == "yes"
    assert holds[("learned + shield", "real")] == holds[("nominal law + shield", "real")] == "no: use robust"
    assert holds[("learned, no shield", "real")] == holds[("nominal law", "nominal")] == "-"
    assert (
        "under the real dynamics the shield's model is not the plant's" in (out / "compare" / "compare.md").read_text()
    )


@pytest.mark.slow
def test_the_compare_command_ends_by_printing_its_folder(
    shielded_run: tuple[Path, dict], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = shielded_run
    assert main(["compare", str(out), "--episodes", "1", "--out", str(tmp_path / "c"), "--no-progress"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == f"saved in {tmp_path / 'c'}"
    assert lines[-2].startswith("note: under the real dynamics the shield's model is not the plant's") and (
        "robust: {parameter: [low, high]}" in lines[-2]
    )


def test_errors(tmp_path: Path) -> None:
    base = {"env": {"id": "safe_envs/ReactionWheelPendulum-v0"}, "algo": "ppo"}
    with pytest.raises(ParameterError, match=r"unknown keys \['n_timestep'\]"):
        TrainConfig.from_dict({**base, "n_timestep": 10})
    with pytest.raises(ParameterError, match="algo must be one of"):
        TrainConfig.from_dict({**base, "algo": "dqn2"})
    with pytest.raises(ParameterError, match="no config file"):
        load_train_config(tmp_path / "missing.yaml")
    cfg = TrainConfig.from_dict({**base, "n_timesteps": 64, "shield": {"type": "cbf", "gamma": 1.0}})
    with pytest.raises(RelativeDegreeError, match="use ECBFShield"):
        train(cfg, tmp_path / "bad", progress_bar=False)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text("env: {id: safe_envs/ReactionWheelPendulum-v0}\n")
    with pytest.raises(ParameterError, match="model.zip is missing"):
        compare(tmp_path / "run")


@pytest.mark.parametrize("path", sorted((CONFIG.parent).glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_training_configs_load_and_build(path: Path) -> None:
    cfg = load_train_config(path)
    venv = make_vec_env(dataclasses.replace(cfg, n_envs=1))
    obs = venv.reset()
    assert obs.shape[0] == 1
    venv.close()


@pytest.mark.slow
@pytest.mark.parametrize("shield", ["config", "explicit", None], ids=["shield", "fused-shield", "no-shield"])
def test_native_vector_env_trains_with_the_same_safety_counts(tmp_path: Path, shield: str | None) -> None:
    """The native vector env (brief reports; for the explicit ECBF, built from the compiled loop's outputs)
    counts what DummyVecEnv's scalar wrappers count."""
    base = load_train_config(CONFIG)
    shielded = shield is not None
    given = {
        "config": base.shield,
        "explicit": {"type": "ecbf", "gains": [2000, 100], "solver": "explicit"},
        None: None,
    }
    counts = {}
    for vec_env in ("dummy", "native"):
        cfg = dataclasses.replace(
            base, n_timesteps=1024, n_envs=2, eval_freq=10**6, vec_env=vec_env, shield=given[shield]
        )
        summary = train(cfg, tmp_path / vec_env, progress_bar=False)
        t = summary["training"]
        counts[vec_env] = (
            t["violations"],
            t["episodes"],
            t["episodes_with_violation"],
            t["interventions"],
            t["infeasible"],
        )
        assert list((tmp_path / vec_env / "monitor").glob("*.monitor.csv"))
    assert counts["native"] == counts["dummy"]
    assert (counts["dummy"][3] > 0) if shielded else (counts["dummy"][0] > 0)


def test_native_vector_env_takes_sb3_reset_options_as_dummy_vec_env_does() -> None:
    """SB3's ``set_options`` (one dict for all, or one per env) reaches each env's next reset, once."""
    import numpy as np

    cfg = dataclasses.replace(load_train_config(CONFIG), n_envs=3, shield=None)
    dummy, native = make_vec_env(cfg), make_vec_env(dataclasses.replace(cfg, vec_env="native"))
    states = [{"state": [0.01 * i, 0.0, 0.0]} for i in range(3)]
    for options in ({"initial_state": "thesis"}, states, [states[0], {}, states[0]]):
        obs = []
        for venv in (dummy, native):
            venv.seed(4)
            venv.set_options(options)
            obs.append(venv.reset())
        np.testing.assert_allclose(obs[1], obs[0], rtol=0, atol=1e-12)
        if options is states:
            np.testing.assert_allclose(obs[1][:, 0], [0.0, 0.01, 0.02], atol=1e-12)  # observations: alpha first
    native.set_options({"initial_state": "thesis"})
    native.reset()
    native.seed(5)
    a, b = native.reset(), native.reset()  # the options were used once: random initial states again
    assert not np.allclose(a, b) and not np.allclose(a[0], obs[1][0])


@pytest.mark.parametrize(
    "path", sorted((Path(__file__).resolve().parents[2] / "configs" / "train").glob("*.yaml")), ids=lambda p: p.stem
)
def test_every_shipped_training_config_loads_and_builds_its_nominal_law(path: Path) -> None:
    import gymnasium as gym

    from training.builders import make_policy

    cfg = load_train_config(path)
    assert cfg.baseline is not None, "every shipped config names the nominal law it is compared with"
    policy, _ = make_policy(cfg.baseline["policy"], gym.make(cfg.env_id, **cfg.env_kwargs))
    assert hasattr(policy, "predict")
