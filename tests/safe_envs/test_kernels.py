"""The compiled batch kernels give, row by row, what the scalar envs compute (dynamics, RK4, barriers)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.errors import ParameterError
from safe_envs.integrators import rk4
from safe_envs.kernels import affine_map, batch_function, rk4_function, stage_times
from safe_envs.registration import ENVS
from safe_envs.vector import barrier_values_batch

PLANTS = sorted(ENVS)


def vector_env(env_id: str, n: int) -> gym.vector.VectorEnv:
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", initial_state="random")


def random_rows(venv: gym.vector.VectorEnv, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States from the env's own random initial states, spread out, and random actions inside the bounds."""
    rng = np.random.default_rng(seed)
    venv.reset(seed=seed)
    x = venv.unwrapped.state * rng.uniform(0.5, 1.5, size=venv.unwrapped.state.shape)
    space = venv.single_action_space
    u = rng.uniform(space.low, space.high, size=(venv.num_envs,) + space.shape)
    return x, u, rng.uniform(0.7, 1.3, size=venv.num_envs)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", PLANTS)
@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 9))
def test_rk4_kernel_is_the_scalar_rk4_row_by_row(env_id: str, seed: int, n: int) -> None:
    """Per-env parameters: env i integrates the scalar model built with env i's parameters (to 1e-12), and
    gets the same numbers alone as in any batch (odd or even: the kernel's paired loop and its tail)."""
    venv = vector_env(env_id, n)
    base = venv.unwrapped
    x, u, scale = random_rows(venv, seed)
    name = base.param_names[0]
    base.set_params(**{name: base.params(name) * scale})
    h = base.dt / base.substeps
    d = base.dynamics
    theta = np.stack(
        [
            base.params(p) if p in base.param_names else np.full(n, v)
            for p, v in zip(d.names, d.values(base.template.params))
        ],
        axis=1,
    )
    step = rk4_function(d.x_dot_expr, d.states, d.inputs, d.symbols)
    got = step(x, u, theta, h, base.substeps)
    cls = type(base.template)
    for i in range(venv.num_envs):
        np.testing.assert_array_equal(got[i], step(x[i : i + 1], u[i : i + 1], theta[i : i + 1], h, base.substeps)[0])
        env = cls(params={name: float(base.params(name)[i])}, initial_state="random")
        model = env.true_model
        want = rk4(lambda _t, xx, uu, m=model: m.x_dot_fast(xx, uu), 0.0, tuple(x[i]), tuple(u[i]), h, base.substeps)
        np.testing.assert_allclose(got[i], want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(  # (to the project's 1e-9: the maglev's x' cancels to 1e-11 relative)
            d(x[i : i + 1], u[i : i + 1], theta[i : i + 1])[0],
            model.x_dot_fast(tuple(x[i]), tuple(u[i])),
            rtol=1e-9,
            atol=1e-9,
        )


@pytest.mark.parametrize("env_id", PLANTS)
def test_barrier_and_lie_derivative_kernels_match_the_scalar_functions(env_id: str) -> None:
    venv = vector_env(env_id, 16)
    base = venv.unwrapped
    x, _, _ = random_rows(venv, 3)
    xm = x[:, : base.model.n]
    h = barrier_values_batch(base.barriers)(xm)
    for i in range(len(x)):
        np.testing.assert_allclose(h[i], [b.value_fast(tuple(xm[i])) for b in base.barriers], rtol=1e-12, atol=1e-12)
    for b in base.barriers:
        d = b.derivatives(base.model)
        v = d.viol_batch(xm)
        for i in range(len(x)):
            np.testing.assert_allclose(v[i], d.viol_fast(*xm[i]), rtol=1e-12, atol=1e-12)


def test_kernels_refuse_free_symbols_and_keep_a_single_output_a_column() -> None:
    x, y, p = sp.symbols("x y p")
    with pytest.raises(ParameterError, match=r"symbols \['p'\] that are not arguments"):
        batch_function([x * p], [x])
    with pytest.raises(ParameterError, match="one derivative per state: 1 for 2 states"):
        rk4_function([x], [x, y], [p])
    f = batch_function([sp.sin(x) + y], [x], [y])
    z = np.array([[0.5], [1.0]])
    np.testing.assert_allclose(f(z, z), np.sin(z) + z)
    const = batch_function([sp.Integer(2)], [x])
    np.testing.assert_array_equal(const(z), [[2.0], [2.0]])


def test_rk4_kernel_on_a_linear_system_is_the_fourth_order_taylor_step() -> None:
    """x' = a x + u: one RK4 step is x (1 + ah + (ah)^2/2 + (ah)^3/6 + (ah)^4/24) + u-terms (exact arithmetic check)."""
    x, u = sp.symbols("x u")
    f = rk4_function([-2.0 * x + u], [x], [u])
    h, a = 0.1, -2.0
    got = f(np.array([[1.0], [0.0]]), np.array([[0.0], [1.0]]), np.empty((2, 0)), h, 1)
    ah = a * h
    phi = 1 + ah + ah**2 / 2 + ah**3 / 6 + ah**4 / 24
    gamma = h * (1 + ah / 2 + ah**2 / 6 + ah**3 / 24)
    np.testing.assert_allclose(got[:, 0], [phi, gamma], rtol=1e-14)


def test_rk4_kernel_reads_time_varying_signals_at_the_stage_times() -> None:
    """x' = w(t): one RK4 step is Simpson's rule, x + h/6 (w(t) + 4 w(t + h/2) + w(t + h))."""
    x, u, w = sp.symbols("x u w")
    f = rk4_function([w + 0 * u], [x], [u], signals=[w])
    t0, h, steps = np.array([0.0, 1.0]), 0.25, 2
    times = stage_times(t0, h, steps)
    np.testing.assert_array_equal(times[1], [1.0, 1.125, 1.25, 1.25, 1.375, 1.5])
    signal = np.cos(times)[..., None]
    got = f(np.zeros((2, 1)), np.zeros((2, 1)), np.empty((2, 0)), h, steps, signal)
    want = sum(h / 6 * (np.cos(t) + 4 * np.cos(t + h / 2) + np.cos(t + h)) for t in (t0, t0 + h))
    np.testing.assert_allclose(got[:, 0], want, rtol=1e-14)
    with pytest.raises(ParameterError, match=r"needs the values W of its signals \['w'\]"):
        f(np.zeros((2, 1)), np.zeros((2, 1)), np.empty((2, 0)), h, steps)


@pytest.mark.parametrize("env_id", ["safe_envs/AdaptiveCruise-v0", "safe_envs/AdaptiveCruisePedals-v0"])
def test_cruise_kernel_replays_the_leader_and_the_brakes_of_the_scalar_env(env_id: str) -> None:
    """The cars' derivative (leader acceleration, brakes holding a stopped car) compiled: the scalar env's
    trajectories to 1e-12 over 600 periods of a full-brake / random throttle that stops the car."""
    venv = gym.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point", initial_state="random")
    envs = [gym.make(env_id, initial_state="random") for _ in range(4)]
    venv.reset(seed=11)
    for i, e in enumerate(envs):
        e.reset(seed=11 + i)
    rng = np.random.default_rng(0)
    space = venv.single_action_space
    stopped = 0
    for k in range(600):
        a = np.tile(space.low, (4, 1)) if k < 300 else rng.uniform(space.low, space.high, size=(4,) + space.shape)
        venv.step(a)
        for i, e in enumerate(envs):
            e.step(a[i])
            np.testing.assert_allclose(venv.unwrapped.state[i], e.unwrapped.state, rtol=1e-12, atol=1e-12)
        stopped += int(np.sum(venv.unwrapped.state[:, 0] == 0.0))
    assert stopped > 0  # the brakes' branch ran


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.integers(1, 9), st.integers(0, 2**32 - 1))
def test_affine_map_is_m_x_plus_c_and_one_state_gets_the_batchs_arithmetic(k: int, n: int, B: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    M, x, c = rng.normal(size=(k, n)), rng.normal(size=(B, n)), rng.normal(size=k)
    y = affine_map(M, x, c)
    np.testing.assert_allclose(y, x @ M.T + c, rtol=1e-13, atol=1e-13)
    for b in range(B):  # bit for bit: a single state sums in the same order as its row of the batch
        np.testing.assert_array_equal(affine_map(M, x[b], c), y[b])
    per_state = rng.normal(size=(B, k))
    np.testing.assert_allclose(affine_map(M, x, per_state), x @ M.T + per_state, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(affine_map(M, x[None], per_state[None])[0], affine_map(M, x, per_state))


@pytest.mark.parametrize("env_id", PLANTS)
def test_batched_reward_is_the_scalar_reward_row_by_row(env_id: str) -> None:
    venv = vector_env(env_id, 16)
    tmpl = venv.unwrapped.template
    x, u, _ = random_rows(venv, 7)
    ref = np.random.default_rng(7).uniform(-0.1, 0.1, size=(16, len(tmpl.reference_names)))
    r = tmpl.reward_batch(x, u, ref)
    assert r.shape == (16,)
    for i in range(16):
        scalar = tmpl._reward(tuple(x[i]), tuple(u[i]), tuple(ref[i]))
        assert r[i] == pytest.approx(scalar, rel=1e-12, abs=1e-12)


def test_traced_reward_compiles_arithmetic_and_declines_the_rest() -> None:
    import math

    from safe_envs.base import traced_reward

    fn = traced_reward(lambda x, u, r: -((x[0] - r[0]) ** 2) - 0.01 * u[0] * u[0] + x[1] / 3, 2, 1, 1)
    assert fn is not None
    X, U, R = np.array([[0.5, 3.0], [-1.0, 0.0]]), np.array([[2.0], [0.1]]), np.array([[0.2], [0.0]])
    np.testing.assert_allclose(fn(X, U, R)[:, 0], [-0.09 - 0.04 + 1.0, -1.0 - 1e-4], rtol=1e-14)
    assert traced_reward(lambda x, u, r: math.cos(x[0]), 1, 1, 0) is None  # math on a symbol
    assert traced_reward(lambda x, u, r: 1.0 if x[0] > 0 else 0.0, 1, 1, 0) is None  # a branch on a symbol
