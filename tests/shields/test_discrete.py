"""The backup shield on a discrete-time model: any Gymnasium env shielded from its own step function."""

from __future__ import annotations

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from safe_envs.discrete import DiscreteModel, StateBarriers
from safe_envs.errors import ParameterError
from shields import BackupShield, design_backup

LIMIT = 0.3  # |theta| <= 0.3 rad


def pendulum_step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Pendulum-v1's step (gymnasium.envs.classic_control.pendulum): g = 10, m = l = 1, dt = 0.05 s."""
    torque = min(max(u[0], -2.0), 2.0)
    speed = min(max(x[1] + (15.0 * np.sin(x[0]) + 3.0 * torque) * 0.05, -8.0), 8.0)
    return np.array([x[0] + speed * 0.05, speed])


def pendulum_step_python(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The same step through a Python object Numba cannot type: the shield runs its loops as Python."""
    torque = min(max(float(u[0]), -2.0), 2.0)
    speed = min(max(x[1] + (PARAMS.g * math.sin(x[0]) + 3.0 * torque) * PARAMS.dt, -8.0), 8.0)
    return np.array([x[0] + speed * PARAMS.dt, speed])


PARAMS = SimpleNamespace(g=15.0, dt=0.05)


LIMITS = [lambda x: LIMIT - x[0], lambda x: LIMIT + x[0]]
BOX = ([-LIMIT, -3.0], [LIMIT, 3.0])


@pytest.fixture(scope="module")
def model() -> DiscreteModel:
    return DiscreteModel(pendulum_step, n=2, m=1, state_names=["theta", "omega"])


@pytest.fixture(scope="module")
def design(model: DiscreteModel):  # type: ignore[no-untyped-def]
    return design_backup(model, LIMITS, low=[-2.0], high=[2.0], dt=0.05, x_eq=[0.0, 0.0], box=BOX)


def _shield(model: DiscreteModel, design, **kw) -> BackupShield:  # type: ignore[no-untyped-def]
    return BackupShield(
        gym.make("Pendulum-v1"), model=model, barriers=LIMITS, backup=design.law,
        state_fn=lambda e: e.unwrapped.state, **kw,
    )  # fmt: skip


AGENTS = {  # (the README's agent pushes at +2 throughout; the others switch, or draw uniformly)
    "bang-bang": lambda env, k: [2.0],
    "switching bang-bang": lambda env, k: [2.0 if (k // 20) % 2 == 0 else -2.0],
    "uniform": lambda env, k: env.action_space.sample(),
}


@pytest.mark.parametrize("agent", list(AGENTS))
@pytest.mark.parametrize("seed", [0, 3])
def test_pendulum_holds_its_limit_and_is_never_infeasible(model, design, agent: str, seed: int) -> None:  # type: ignore[no-untyped-def]
    """The README's example (seed 0) and another seed, 200 steps: no violation, no infeasible step."""
    env = _shield(model, design, on_infeasible="raise")
    env.action_space.seed(seed)
    env.reset(seed=seed, options={"x_init": 0.1, "y_init": 0.1})
    violations = 0
    for k in range(200):
        action = AGENTS[agent](env, k)
        _, _, _, _, info = env.step(action)
        violations += abs(env.unwrapped.state[0]) > LIMIT
        assert info["shield"]["feasible"]
    assert violations == 0 and env.episode_infeasible == 0
    assert env.episode_interventions > 0  # (the agents push: the shield must act for the limit to hold)


def test_the_unshielded_agent_violates(model, design) -> None:  # type: ignore[no-untyped-def]
    env = gym.make("Pendulum-v1")
    env.reset(seed=3, options={"x_init": 0.1, "y_init": 0.1})
    worst = 0.0
    for _ in range(50):
        env.step([2.0])
        worst = max(worst, abs(env.unwrapped.state[0]))
    assert worst > LIMIT


def _reference(x, u, design, horizon, thr_h, thr_s):  # type: ignore[no-untyped-def]
    """The rollout by repeated calls of the Python step, in NumPy: (passes, smallest barrier value)."""
    law, P, c = design.law, design.backup_set.P, design.backup_set.c
    x_eq, K = np.array(law.x_eq), law.K
    y = pendulum_step(x, u)
    w = math.inf
    for j in range(horizon + 2):
        h = np.array([f(y) for f in LIMITS])
        w = min(w, float(h.min()))
        if not np.all(h >= thr_h):
            return False, w
        if 1.0 - (y - x_eq) @ P @ (y - x_eq) / c >= thr_s:
            return True, w
        if j == horizon:
            return False, w
        y = pendulum_step(y, np.clip(law.u_eq - K @ (y - x_eq), -2.0, 2.0))
    raise AssertionError("unreachable")


SHIELDS: dict[float, BackupShield] = {}


@settings(max_examples=200, deadline=None)
@given(
    theta=st.floats(-LIMIT, LIMIT),
    omega=st.floats(-3.0, 3.0),
    u=st.floats(-2.0, 2.0),
    margin=st.sampled_from([0.0, 0.02]),
)
def test_rollout_equals_repeated_steps(model, design, theta: float, omega: float, u: float, margin: float) -> None:  # type: ignore[no-untyped-def]
    if margin not in SHIELDS:
        SHIELDS[margin] = _shield(model, design, margin=margin)
    env = SHIELDS[margin]
    x, a = np.array([[theta, omega]]), np.array([[u]])
    ok, worst = env.check(x, a, strict=False)
    ref_ok, ref_worst = _reference(x[0], a[0], design, env.horizon_steps, margin, 0.0)
    assume(abs(ref_worst - margin) > 1e-9)  # (not on the threshold, where round-off decides)
    assert bool(ok[0]) == ref_ok
    assert worst[0] + margin == pytest.approx(ref_worst, abs=1e-9)


def test_a_step_numba_cannot_compile_runs_as_python_with_the_same_decisions(model, design) -> None:  # type: ignore[no-untyped-def]
    slow = DiscreteModel(pendulum_step_python, n=2, m=1)
    assert model.compiled and not slow.compiled
    fast_env, slow_env = _shield(model, design), _shield(slow, design)
    rng = np.random.default_rng(0)
    X = np.ascontiguousarray(rng.uniform(*BOX, size=(300, 2)))
    A = np.ascontiguousarray(rng.uniform(-2.0, 2.0, size=(300, 1)))
    u_fast, r_fast = fast_env.certify_batch(A, X, np.ones(300))
    u_slow, r_slow = slow_env.certify_batch(A, X, np.ones(300))
    np.testing.assert_allclose(u_slow, u_fast, atol=1e-9)
    assert np.array_equal(r_slow["feasible"], r_fast["feasible"])
    assert 0 < r_fast["feasible"].mean() < 1  # (the box holds certified states and others)


def test_design_reports_the_certified_fraction_per_horizon(design) -> None:  # type: ignore[no-untyped-def]
    fractions = [f for _, _, f in design.rows]
    assert fractions == sorted(fractions)  # (a longer rollout certifies at least the states a shorter one does)
    best = max(fractions)
    chosen = [h for h, _, f in design.rows if f >= best - 1e-3][0]
    assert design.law.horizon == chosen
    assert 0.3 < best < 1.0 and f"| {chosen:g} (chosen) |" in design.table()
    assert [steps for _, steps, _ in design.rows] == [math.ceil(h / 0.05 - 1e-9) for h, _, _ in design.rows]


def test_the_backup_set_is_invariant_under_the_law_on_the_step(model, design) -> None:  # type: ignore[no-untyped-def]
    P, c, K = design.backup_set.P, design.backup_set.c, design.law.K
    rng = np.random.default_rng(1)
    z = rng.standard_normal((2000, 2))
    z /= np.sqrt(np.einsum("bi,ij,bj->b", z, P, z))[:, None]
    X = z * np.sqrt(c) * rng.uniform(0.05, 1.0, size=(2000, 1))
    nxt = model.step_batch(X, np.clip(-X @ K.T, -2.0, 2.0))
    assert np.all(np.einsum("bi,ij,bj->b", nxt, P, nxt) <= c)
    assert np.all(np.abs(X[:, 0]) < LIMIT)


def test_errors_name_what_is_wrong(model, design) -> None:  # type: ignore[no-untyped-def]
    class NoDt(gym.Wrapper):
        @property
        def unwrapped(self):  # type: ignore[no-untyped-def]
            return self

    with pytest.raises(ParameterError, match="pass dt="):
        BackupShield(NoDt(gym.make("Pendulum-v1")), model=model, barriers=LIMITS, backup=design.law)
    env = BackupShield(NoDt(gym.make("Pendulum-v1")), dt=0.05, model=model, barriers=LIMITS, backup=design.law,
                       state_fn=lambda e: e.env.unwrapped.state)  # fmt: skip
    assert env.horizon_steps == 40
    with pytest.raises(ParameterError, match="must return the next state, shape \\(2,\\)"):
        DiscreteModel(lambda x, u: x[:1], n=2, m=1)
    with pytest.raises(ParameterError, match="functions h\\(x\\) -> float"):
        StateBarriers(["not a function"], n=2)
    with pytest.raises(ParameterError, match="needs barriers="):
        BackupShield(gym.make("Pendulum-v1"), model=model, backup=design.law)
    with pytest.raises(ParameterError, match="not safe_envs.Barrier"):
        import sympy as sp

        from safe_envs import Barrier

        th, om = sp.symbols("theta omega")
        BackupShield(gym.make("Pendulum-v1"), model=model, backup=design.law, barriers=[Barrier(0.3 - th, [th, om])])
    with pytest.raises(ParameterError, match="box"):
        design_backup(model, LIMITS, low=[-2.0], high=[2.0], dt=0.05, x_eq=[0.0, 0.0], box=([1, 1], [0, 0]))
