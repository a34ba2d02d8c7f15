"""The nominal laws on their own (issue: each law tested alone)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401
from safe_envs.model import zoh
from training.policies.cruise import SmithPIPolicy, SmithPredictor
from training.policies.lqr import LQRPolicy, dlqr_gain, lqr_gain
from training.policies.model_free import AlgebraicEstimator, ModelFreeController
from training.policies.smc import MaglevSMCPolicy


def test_lqr_stabilizes_its_linear_models() -> None:
    for env_id, Q, R in [
        ("safe_envs/ReactionWheelPendulum-v0", np.diag([4.5837, 3.2058, 0.0071]), [[30.0]]),
        ("safe_envs/FurutaPendulum-v0", np.diag([32.8281, 131.3123, 1.3131, 8.2070]), [[1000.0]]),
    ]:
        A, B = gym.make(env_id).unwrapped.model.linearize(np.zeros(len(Q)))
        K = lqr_gain(A, B, Q, R)
        assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
        assert np.any(np.linalg.eigvals(A).real > 0)  # open loop unstable
        G, H = zoh(A, B, 0.02)
        Kd = dlqr_gain(G, H, Q * 0.02, np.asarray(R) * 0.02)
        assert np.all(np.abs(np.linalg.eigvals(G - H @ Kd)) < 1)


def test_lqr_policy_is_6_13_with_a_reference() -> None:
    K = [-3.906, -0.599, -0.0569]
    pol = LQRPolicy(K, reference_states=(0,))
    obs = np.array([0.01, 0.2, 3.0, 0.14])
    a, _ = pol.predict(obs)
    assert a[0] == pytest.approx(-np.dot(K, obs[:3]) + K[0] * 0.14)
    batch, _ = pol.predict(np.stack([obs, obs]))
    assert batch.shape == (2, 1)


def test_maglev_smc_tracks_within_its_boundary_layer_on_the_nominal_plant() -> None:
    env = gym.make("safe_envs/Maglev-v0", reference="constant").unwrapped
    pol = MaglevSMCPolicy(env.reference_derivatives, env.dt)
    obs, _ = env.reset(seed=0)
    s_max_late = 0.0
    for k in range(4000):  # 2 s
        a, _ = pol.predict(obs)
        obs, _, terminated, _, _ = env.step(a)
        assert not terminated
        if k > 2000:
            r = env.outputs()
            rd, rd1, _ = env.reference_derivatives(env.t)
            ydot = pol._y(env.state[None, :])[0, 3:]  # (the compiled map takes a batch)
            s = (ydot - rd1) + 50.0 * (r - rd)
            s_max_late = max(s_max_late, float(np.max(np.abs(s))))
    assert s_max_late <= 0.05  # inside the boundary layer Phi (6.54)
    np.testing.assert_allclose(env.outputs(), env.nominal_params.r_rs, atol=1e-3)


def test_pi_with_smith_predictor_reaches_the_cruise_speed() -> None:
    env = gym.make("safe_envs/CruiseDelay-v0", scenario="sim1").unwrapped
    pol = SmithPIPolicy(env.model, env.dt, env.nominal_delay_steps)
    obs, _ = env.reset(seed=0)
    for _ in range(60):  # 30 s, the leader is faster than the cruise speed until 40 s
        a, _ = pol.predict(obs)
        obs, *_ = env.step(a)
    assert env.state[0] == pytest.approx(15.0, abs=0.05)


def test_smith_predictor_is_exact_on_the_nominal_plant() -> None:
    env = gym.make("safe_envs/CruiseDelay-v0", dt=0.1).unwrapped
    pred = SmithPredictor(env.model, env.dt, env.nominal_delay_steps)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, *_ = env.step(rng.uniform(0, 100, 1))
    x_hat = pred(env.measured_state, env.pending_inputs)
    for _ in range(env.nominal_delay_steps):  # apply what is already queued: zero-order hold on a linear plant
        obs, *_ = env.step([0.0])
    assert env.state[0] == pytest.approx(x_hat[0], rel=1e-9)


def test_algebraic_estimator_recovers_a_constant_disturbance() -> None:
    # ultra-local model y' = phi + alpha u with phi = -1.7 and a known input
    phi, alpha, dt = -1.7, 0.5, 0.01

    def estimate(inputs, window: int) -> float:
        est = AlgebraicEstimator(alpha, dt, window=window)
        y = 0.3
        for k in range(400):
            u = inputs(k)
            phi_hat = est.update(y, u)
            y += dt * (phi + alpha * u)  # exact for the input held over the step
        return phi_hat

    const = lambda k: 0.8  # noqa: E731
    e30, e120 = abs(estimate(const, 30) - phi), abs(estimate(const, 120) - phi)
    assert e30 < 5e-3 and e120 < e30 / 10  # the trapezoidal rule's O(1/N^2) error on quadratic integrands
    assert estimate(lambda k: np.sin(0.05 * k), 30) == pytest.approx(phi, abs=2e-2)
    ctrl = ModelFreeController(alpha, kp=5.0, dt=dt, window=30, u_range=(-100, 100))
    y, u = 0.0, 0.0
    for _ in range(1000):
        u = ctrl.control(y, 1.0, 0.0, u)
        y += dt * (phi + alpha * u)
    assert y == pytest.approx(1.0, abs=1e-2)  # the estimate cancels phi: no steady-state error


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=20, max_size=20))
def test_lqr_act_batch_is_act_row_by_row(values: list[float]) -> None:
    pol = LQRPolicy([[-3.906, -0.599, -0.0569]], reference_states=[0])
    obs = np.array(values).reshape(5, 4)
    np.testing.assert_allclose(pol.act_batch(obs), np.stack([pol.act(o) for o in obs]), rtol=1e-12, atol=1e-14)


def test_maglev_smc_clocked_batch_is_one_law_per_plate() -> None:
    """act_batch_at(obs, k) for N plates = N separate laws each at its k-th call (the clock is its only memory)."""
    env = gym.make("safe_envs/Maglev-v0", initial_state="random").unwrapped
    laws = [MaglevSMCPolicy(env.reference_derivatives, env.dt, params=env.nominal_params) for _ in range(6)]
    batch = MaglevSMCPolicy(env.reference_derivatives, env.dt, params=env.nominal_params)
    assert batch.clocked_batch
    rng = np.random.default_rng(4)
    obs = np.stack([env.reset(seed=i)[0] for i in range(6)])
    for k in range(4300):  # past the reference's start (2 s = 4000 periods), so the clock matters
        obs = obs + rng.normal(0.0, 1e-5, size=obs.shape)
        want = np.stack([law.act(o) for law, o in zip(laws, obs)])
        np.testing.assert_array_equal(batch.act_batch_at(obs, k), want)


def test_acc_law_act_batch_is_act_row_by_row_along_a_braking_episode() -> None:
    """The ACC's CLF-CBF law (6.69)-(6.72), batched: the states of a leader-braking episode, where the CBF row and
    the comfort bounds are active in turn, and states with a broken headway (infeasible: restored)."""
    from training.builders import make_policy

    env = gym.make("safe_envs/AdaptiveCruise-v0").unwrapped
    law = make_policy({"type": "acc_upper", "c_v": 5.0, "gamma": 1.0, "p_delta": 100.0, "comfort": 2.0}, env)[0]
    assert law.stateless_batch
    obs, _ = env.reset(seed=0)
    rows = []
    for _ in range(900):  # 90 s: cruise, close in, follow, the leader brakes at 30 s
        rows.append(obs)
        obs, *_ = env.step(law.act(obs))
    broken = np.array(rows[::50]) * np.array([1.0, 0.2, 1.0] + [1.0] * (len(obs) - 3))  # gap / 5: h < 0
    batch = np.concatenate([np.array(rows), broken])
    want = np.stack([law.act(o) for o in batch])
    np.testing.assert_allclose(law.act_batch(batch), want, rtol=0, atol=1e-9)
    assert min(law.qp.solve(o[:3]).feasible for o in broken) is False  # the restoration was exercised
