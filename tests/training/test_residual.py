"""Residual policies on the nominal laws: a zero residual is the law behind the shield, on every plant and on
both vector-env paths; a freshly built residual agent evaluates as the law; bad residual sections are named
errors (exit status 2 from the CLI)."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs.errors import ActionError, ParameterError
from training.builders import baseline_env, learned_env, make_vec_env
from training.configs import TrainConfig, load_train_config
from training.policies.base import policy_actor
from training.rollout import evaluate_baseline_episodes, evaluate_policy_episodes
from training.sb3.algorithms import ALGOS
from training.sb3.residual import ResidualAction, ResidualSpec, residual_action, start_at_law

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "train"
RESIDUAL = sorted(CONFIGS.glob("*_residual*.yaml"))
#: plant steps compared per plant (within one episode of every plant)
STEPS = 60


def _config(path: Path, **changes: object) -> TrainConfig:
    return dataclasses.replace(load_train_config(path), **changes)  # type: ignore[arg-type]


def _law_observations(cfg: TrainConfig, dynamics: str, seed: int, steps: int) -> np.ndarray:
    """The observations of the config's law behind its shield, one per plant step (the baseline's loop)."""
    env, policy = baseline_env(cfg, dynamics, shielded=True)
    law = policy_actor(policy)
    obs, _ = env.reset(seed=seed)
    law.reset()
    out = []
    for _ in range(steps):
        obs, *_ = env.step(law(obs))
        out.append(np.asarray(obs, dtype=np.float64))
    return np.array(out)


def test_every_plant_has_a_shipped_residual_config() -> None:
    plants = {load_train_config(p).env_id for p in RESIDUAL}
    assert plants >= {
        "safe_envs/ReactionWheelPendulum-v0",
        "safe_envs/FurutaPendulum-v0",
        "safe_envs/Maglev-v0",
        "safe_envs/AdaptiveCruise-v0",
        "safe_envs/CruiseDelay-v0",
    }
    for p in RESIDUAL:
        cfg = load_train_config(p)
        assert cfg.residual_spec is not None and cfg.shield is not None and cfg.shield["type"] == "backup"
        assert cfg.shield.get("robust"), f"{p.name}: trained on perturbed dynamics behind a non-robust shield"


@pytest.mark.slow
@pytest.mark.parametrize("path", RESIDUAL, ids=lambda p: p.stem)
def test_a_zero_residual_is_the_law_behind_the_shield_on_both_vec_env_paths(path: Path) -> None:
    """Scalar path (the training wrappers, the law at every plant step under the action repeat): the law's
    observations to 1e-12; native vector env (the law batched): to 1e-9, as the vector envs replay the
    scalar ones. Under the perturbed dynamics the configs train on (the law's own memory and the robust
    shield's vertices both in play)."""
    dynamics = "perturbed"
    cfg = _config(
        path, n_envs=2, normalize=False, env_kwargs={**load_train_config(path).env_kwargs, "dynamics": dynamics}
    )
    k = cfg.action_repeat
    agent_steps = STEPS // k
    ref = {s: _law_observations(cfg, dynamics, cfg.seed + s, agent_steps * k) for s in range(2)}
    env = learned_env(cfg, shielded=True, dynamics=dynamics)
    zero = np.zeros(env.action_space.shape)
    for s in range(2):
        env.reset(seed=cfg.seed + s)
        got = [env.step(zero)[0] for _ in range(agent_steps)]
        np.testing.assert_allclose(np.array(got), ref[s][k - 1 :: k], rtol=0, atol=1e-12)
    venv = make_vec_env(dataclasses.replace(cfg, vec_env="native"))
    venv.seed(cfg.seed)  # (env i from the seed cfg.seed + i, as the scalar episodes above)
    venv.reset()
    zeros = np.zeros((2,) + venv.action_space.shape, dtype=np.float32)
    got = np.array([venv.step(zeros)[0] for _ in range(agent_steps)])
    for s in range(2):
        np.testing.assert_allclose(got[:, s], ref[s][k - 1 :: k], rtol=0, atol=1e-9)


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_a_freshly_built_residual_agent_evaluates_as_the_law(algo: str) -> None:
    """The network starts at the law: its deterministic action is a zero residual, so its evaluation is the
    law's behind the same shield, under both dynamics (a model without start_at_law is not)."""
    path = CONFIGS / "rwp_ppo_residual.yaml"
    cfg = _config(path, algo=algo, n_envs=1, normalize=False, hyperparams={}, max_episode_seconds=0.5)
    venv = make_vec_env(dataclasses.replace(cfg, vec_env="dummy"))
    model = ALGOS[algo]("MlpPolicy", venv, seed=0, policy_kwargs={"net_arch": [16, 16]})
    before = evaluate_policy_episodes(cfg, model, episodes=1)
    start_at_law(model, -2.0)
    for dynamics in ("nominal", "perturbed"):
        learned = evaluate_policy_episodes(cfg, model, episodes=2, dynamics=dynamics)
        law = evaluate_baseline_episodes(cfg, shielded=True, episodes=2, dynamics=dynamics)
        assert learned["return_mean"] == pytest.approx(law["return_mean"], rel=1e-9)
        # (the tracking RMSE is sampled per agent step for a learned policy, per plant step for the law)
        assert learned["violating_steps"] == law["violating_steps"] == 0
    assert before["return_mean"] != pytest.approx(law["return_mean"], rel=1e-6)


def test_the_residual_is_clipped_to_its_reach_and_the_bounds() -> None:
    """The action sent: the law plus at most scale times the half range, within the bounds."""

    @given(st.floats(-5, 5), st.floats(-2, 2), st.floats(0.01, 2.0))
    @settings(max_examples=200, deadline=None)
    def check(u_law: float, a: float, scale: float) -> None:
        low, high = np.array([-1.0]), np.array([3.0])
        u = residual_action(np.array([u_law]), np.clip(np.array([a]), -1, 1), low, high, scale)
        assert low[0] <= u[0] <= high[0]
        assert abs(u[0] - np.clip(u_law, low[0], high[0])) <= scale * 2.0 + 1e-12
        if low[0] <= u_law + scale * 2.0 * np.clip(a, -1, 1) <= high[0]:
            assert u[0] == pytest.approx(u_law + scale * 2.0 * np.clip(a, -1, 1), abs=1e-12)

    check()


@pytest.mark.parametrize(
    "section, message",
    [
        ({"scale": 0.0}, "residual scale must be a finite number > 0 and <= 2"),
        ({"scale": -0.1}, "got -0.1"),
        ({"scale": 2.5}, "got 2.5"),
        ({"scale": float("nan")}, "residual scale"),
        ({"scale": float("inf")}, "residual scale"),
        ({"scale": True}, "got True"),
        ({"scale": "big"}, "got 'big'"),
        ({"scal": 0.2}, "valid names are ['log_std_init', 'scale']"),
        ({"log_std_init": 5}, "log_std_init must be a finite number >= -20 and <= 2"),
        (0.2, "residual must be a mapping"),
    ],
)
def test_a_bad_residual_section_is_a_named_error(section: object, message: str) -> None:
    d = load_train_config(CONFIGS / "rwp_ppo_residual.yaml").to_dict()
    d["residual"] = section
    with pytest.raises(ParameterError) as e:
        TrainConfig.from_dict(d, source="cfg.yaml")
    assert message in str(e.value)


def test_a_residual_without_a_baseline_or_with_certified_replay_is_refused() -> None:
    d = load_train_config(CONFIGS / "rwp_ppo_residual.yaml").to_dict()
    with pytest.raises(ParameterError, match="residual needs a 'baseline"):
        TrainConfig.from_dict({**d, "baseline": None}, source="cfg.yaml")
    with pytest.raises(ParameterError, match="replay_action 'certified' has no meaning for a residual"):
        TrainConfig.from_dict({**d, "algo": "sac", "replay_action": "certified"}, source="cfg.yaml")


def test_the_wrapper_refuses_bad_arguments_and_actions() -> None:
    env = gym.make("safe_envs/ReactionWheelPendulum-v0")
    law = policy_actor(*__import__("training.builders", fromlist=["make_policy"]).make_policy(
        {"type": "lqr", "K": [-3.906, -0.599, -0.0569], "reference_states": [0]}, env
    ))  # fmt: skip
    for scale in (0, -1, 3, float("nan"), None):
        with pytest.raises(ParameterError, match="residual scale"):
            ResidualAction(env, law, scale)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="callable with reset"):
        ResidualAction(env, object(), 0.2)
    wrapped = ResidualAction(env, law, 0.2)
    with pytest.raises(gym.error.ResetNeeded):
        wrapped.step(np.zeros(1))
    wrapped.reset(seed=0)
    for bad in (np.zeros(2), [np.nan], [np.inf]):
        with pytest.raises(ActionError, match="the residual must be 1 finite numbers"):
            wrapped.step(bad)
    assert ResidualSpec.from_dict({}).scale == 0.2


@pytest.mark.slow
def test_the_cli_reports_a_bad_residual_in_one_line_with_status_2(tmp_path: Path) -> None:
    d = load_train_config(CONFIGS / "rwp_ppo_residual.yaml").to_dict()
    for section in ({"scale": 0}, None):
        bad = dict(d, residual={"scale": 0}) if section else dict(d, baseline=None)
        path = tmp_path / "bad.yaml"
        path.write_text(yaml.safe_dump(bad))
        r = subprocess.run(
            [sys.executable, "-m", "training.cli", "train", str(path), "--out", str(tmp_path / "run")],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert r.returncode == 2, r.stderr
        lines = [line for line in r.stderr.strip().splitlines() if line]
        assert len(lines) == 1 and "residual" in lines[0] and "Traceback" not in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("vec_env", ["dummy", "native"])
@pytest.mark.parametrize(
    "algo, extra",
    [
        ("ppo", {"hyperparams": {"n_steps": 64, "batch_size": 64}}),
        ("ppo", {"hyperparams": {"n_steps": 64, "batch_size": 64}, "lagrangian": {"cost_limit": 0.0}}),
        ("sac", {"hyperparams": {"learning_starts": 32, "batch_size": 32}}),
        ("td3", {"hyperparams": {"learning_starts": 32, "batch_size": 32, "noise_type": "normal", "noise_std": 0.1}}),
    ],
    ids=["ppo", "lagrangian", "sac", "td3"],
)
def test_every_algorithm_trains_a_residual_on_both_paths_with_no_violation(
    tmp_path: Path, vec_env: str, algo: str, extra: dict
) -> None:
    """A short residual training of each algorithm (and the Lagrangian baseline) behind the robust backup
    shield under the perturbed dynamics: no violation from the first plant step, evaluated under both
    dynamics."""
    from training.learning import train

    d = load_train_config(CONFIGS / "rwp_ppo_residual.yaml").to_dict()
    d.update(algo=algo, n_envs=2, vec_env=vec_env, n_timesteps=128, max_episode_seconds=0.5, **extra)
    if algo != "ppo":
        d["policy_kwargs"] = {"net_arch": [16, 16]}
    summary = train(TrainConfig.from_dict(d), tmp_path / "run", progress_bar=False)
    assert summary["timesteps"] >= 128 and summary["training"]["violations"] == 0
    for key in ("evaluation", "evaluation_perturbed"):
        assert summary[key]["violating_steps"] == 0 and math.isfinite(summary[key]["return_mean"])
