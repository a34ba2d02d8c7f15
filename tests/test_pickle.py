"""``pickle.loads(pickle.dumps(env))`` for every env id, every verify config's shield and its vector form:
the copy continues the trajectory bitwise (Ray workers, multiprocessing pools and saved runs pickle envs)."""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import safe_envs
from training.builders import make_shield, make_vector_shield

VERIFY = Path(__file__).resolve().parents[1] / "configs" / "verify"
SHIELDED = [p for p in sorted(VERIFY.glob("*.yaml")) if not yaml.safe_load(p.read_text()).get("mismatch")]


def _continues_bitwise(env: gym.Env, actions: list[np.ndarray]) -> None:
    copy = pickle.loads(pickle.dumps(env))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for a in actions:
            one, two = env.step(a), copy.step(a)
            np.testing.assert_array_equal(one[0], two[0])
            np.testing.assert_array_equal(one[1], two[1])


@pytest.mark.parametrize("env_id", list(safe_envs.ENVS))
def test_every_env_pickles_and_continues_bitwise(env_id: str) -> None:
    env = gym.make(env_id, initial_state="random")
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(5):
        env.step(env.action_space.sample())
    _continues_bitwise(env, [env.action_space.sample() for _ in range(30)])


@pytest.mark.slow
@pytest.mark.parametrize("path", SHIELDED, ids=lambda p: p.stem)
def test_every_shield_and_vector_shield_pickles_and_continues_bitwise(path: Path) -> None:
    cfg = yaml.safe_load(path.read_text())
    env = make_shield({**cfg["shield"], "on_infeasible": "ignore"}, gym.make(cfg["env"]["id"], initial_state="random"))
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(5):
        env.step(env.action_space.sample())
    _continues_bitwise(env, [env.action_space.sample() for _ in range(30)])
    venv = gym.make_vec(cfg["env"]["id"], num_envs=3, vectorization_mode="vector_entry_point", initial_state="random")
    vs = make_vector_shield(cfg["shield"], venv, on_infeasible="ignore")
    vs.reset(seed=0)
    rng = np.random.default_rng(0)
    space = vs.single_action_space
    _continues_bitwise(vs, [rng.uniform(space.low, space.high, size=(3,) + space.shape) for _ in range(30)])
