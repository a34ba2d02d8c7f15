"""The Lagrangian baseline (PPO-Lagrangian) on its own: the multiplier's update, the penalized rewards, a run."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs import ParameterError
from training.builders import make_vec_env
from training.configs import TrainConfig, load_train_config
from training.learning import train
from training.sb3.lagrangian import LagrangeMultiplier, LagrangianPenalty, step_costs

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "train" / "rwp_ppo_noshield.yaml"
costs = st.lists(st.floats(0.0, 50.0, allow_nan=False), max_size=6)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 10.0), st.floats(1e-3, 1.0), st.floats(0.0, 5.0), st.lists(costs, min_size=1, max_size=20))
def test_the_multiplier_rises_above_the_limit_falls_below_it_and_stays_nonnegative(
    limit: float, lr: float, initial: float, rollouts: list[list[float]]
) -> None:
    lam = LagrangeMultiplier(cost_limit=limit, lr=lr, initial=initial)
    for episode_costs in rollouts:
        before = lam.value
        after = lam.update(episode_costs)
        if not episode_costs:
            assert after == before  # no episode ended: nothing to learn from
            continue
        excess = float(np.mean(episode_costs)) - limit
        assert after == pytest.approx(max(0.0, before + lr * excess), abs=1e-12)
        if abs(lr * excess) <= 1e-12 * max(1.0, before):
            continue  # (a step below the multiplier's resolution)
        if excess > 0:
            assert after > before
        elif before + lr * excess <= 0.0:  # (below the limit long enough: no reward for cost, the multiplier is 0)
            assert after == 0.0
        else:
            assert 0.0 < after < before


@pytest.mark.parametrize("bad", [{"lr": 0.0}, {"cost_limit": -1.0}, {"initial": float("nan")}, {"rate": 0.1}])
def test_bad_lagrangian_settings_are_refused_by_name(bad: dict) -> None:
    with pytest.raises(ParameterError, match=next(iter(bad))):
        TrainConfig.from_dict({"env": {"id": "safe_envs/ReactionWheelPendulum-v0"}, "lagrangian": bad}, source="test")


def test_the_penalty_is_the_multiplier_times_the_violating_plant_steps() -> None:
    cfg = dataclasses.replace(load_train_config(CONFIG), n_envs=2, max_episode_seconds=0.3)
    plain, wrapped = make_vec_env(cfg), LagrangianPenalty(make_vec_env(cfg), LagrangeMultiplier(initial=2.5))
    plain.reset(), wrapped.reset()
    seen_cost, ended = 0.0, 0
    for k in range(60):  # full PWM one way: the pendulum leaves its limit
        a = np.full((2, 1), 1.0 if k < 30 else -1.0, dtype=np.float32)
        _, r0, d0, i0 = plain.step(a)
        _, r1, d1, i1 = wrapped.step(a)
        c = step_costs(i0)
        np.testing.assert_allclose(r1, r0 - 2.5 * c, rtol=1e-6)  # (float32 rewards)
        seen_cost += c.sum()
        ended += int(d1.sum())
    assert seen_cost > 0 and ended > 0
    finished = wrapped.pop_finished()
    assert len(finished) == ended and sum(finished) > 0 and wrapped.pop_finished() == []


def test_a_lagrangian_run_raises_its_multiplier_exactly_when_episodes_violate(tmp_path: Path) -> None:
    cfg = dataclasses.replace(
        load_train_config(CONFIG), n_timesteps=1024, n_envs=2, max_episode_seconds=0.5,
        lagrangian={"cost_limit": 0.0, "lr": 0.01},
        hyperparams={"n_steps": 128, "batch_size": 64},
    )  # fmt: skip
    summary = train(cfg, tmp_path / "run", progress_bar=False)
    violated = summary["training"]["episodes_with_violation"] > 0
    assert (summary["lagrangian_multiplier"] > 0.0) == violated
    assert violated  # an untrained agent on the unshielded plant leaves the limit
