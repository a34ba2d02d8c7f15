"""The backup shield's robust form with the plant at a vertex of its box: from certified states it never
reports a state uncertified and never leaves the safe set (the guarantee of the module docstring of
:mod:`shields.backup`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from shields import BackupShield
from shields.backup import STATUS
from shields.rollout import CODE_SOME_VERTICES
from training.commands.verify import run_batch
from training.configs import VerifyConfig

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "verify"

#: the shipped robust verify configs and the parameter of their box
ROBUST = {
    "rwp_backup_heavy.yaml": "pendulum_mass",
    "furuta_backup_heavy_arm.yaml": "arm_mass",
    "maglev_backup_heavy.yaml": "mass",
}


def _vertex_cases() -> list[tuple[str, str, float]]:
    cases = []
    for name, param in ROBUST.items():
        box = VerifyConfig.load(CONFIGS / name).shield["robust"][param]
        cases += [(name, param, float(v)) for v in box]
    return cases


@pytest.mark.slow
@pytest.mark.parametrize(("name", "param", "vertex"), _vertex_cases())
def test_the_plant_at_a_vertex_is_never_uncertified_nor_unsafe(name: str, param: str, vertex: float) -> None:
    cfg = VerifyConfig.load(CONFIGS / name)
    agents = ("uniform", "bang_bang", "greedy")
    episodes = 10 * len(agents)  # (10 episodes of 1000 control periods per agent: 10 000 steps each)
    cfg = dataclasses.replace(cfg, agents=agents, mismatch={param: (vertex, vertex)}, batch=episodes)
    res = run_batch(cfg, np.arange(episodes))
    assert not res["terminated"].any()
    assert int(res["violating"].sum()) == 0
    assert int(res["infeasible"].sum()) == 0


def test_the_backup_plan_of_the_plants_own_vertex_keeps_the_state_certified() -> None:
    """The reaction wheel over pendulum mass [1.0, 1.6], the plant at the nominal vertex, from a certified state
    under a bang-bang agent. The backup action's plan fails at the heavy vertex at some steps and passes at the plant's
    own: those steps are feasible, with the status that says so."""
    env = gym.make("safe_envs/ReactionWheelPendulum-v0", initial_state="random")
    shield = BackupShield(env, robust={"pendulum_mass": [1.0, 1.6]})
    seed = 0
    while not (shield.reset(seed=seed) and shield.certified(shield.state_fn(shield.env))[0]):
        seed += 1
    rng = np.random.default_rng(0)
    statuses, own = [], shield._theta[:1]
    for _ in range(2000):
        x = shield.state_fn(shield.env)
        _, _, _, _, info = shield.step(np.where(rng.random(1) < 0.5, shield.low, shield.high))
        report = info["shield"]
        assert report["feasible"] and info["cost"] == 0.0
        statuses.append(report["solver_status"])
        if report["solver_status"] == STATUS[CODE_SOME_VERTICES]:
            ub = shield.backup_action(x[None])
            args = shield._rollout_args(0.0)
            assert shield._rollout.check(x[None].copy(), ub, np.ascontiguousarray(own), np.zeros((1, 0, 1)), *args)[0][
                0
            ]
            assert not shield.check(x[None], ub, strict=False)[0][0]
    assert statuses.count(STATUS[CODE_SOME_VERTICES]) > 0
