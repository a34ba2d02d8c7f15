"""Every registered plant: API checks, determinism, physics sanity, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_envs
from safe_envs import ActionError, ParameterError
from safe_envs.cruise_common import SCENARIOS, TIME_HEADWAY

IDS = sorted(safe_envs.ENVS)


def _make(env_id: str, **kw: object) -> gym.Env:
    return gym.make(env_id, **kw)


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # infinite obs bounds, asymmetric actions
        gym_check_env(_make(env_id).unwrapped)
        sb3_check_env(_make(env_id).unwrapped, warn=False)


@pytest.mark.parametrize("env_id", IDS)
def test_make_exposes_models_barriers_and_info(env_id: str) -> None:
    env = _make(env_id)
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert u.model.n == len(u.measured_state)
    assert u.true_model.n >= u.model.n
    assert len(u.barriers) >= 1 and isinstance(u.candidate_barriers, dict)
    for bs in u.candidate_barriers.values():
        for b in bs:
            b.relative_degree(u.model)
    assert env.spec is not None and env.spec.max_episode_steps == safe_envs.ENVS[env_id].max_episode_steps
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert {"cost", "h", "reference", "saturated", "t", "state"} <= set(info)
    assert info["cost"] in (0.0, 1.0)
    assert info["cost"] == float(np.any(info["h"] < 0))
    assert np.isfinite(reward) and not truncated
    assert u.t == pytest.approx(u.dt)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_actions_same_trajectory(env_id: str) -> None:
    def rollout(seed: int) -> np.ndarray:
        env = _make(env_id, initial_state="random")
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(50):
            obs, *_ = env.step(env.action_space.sample())
            out.append(obs)
        return np.array(out)

    a, b, c = rollout(1), rollout(1), rollout(2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0], c[0])


def test_encoder_noise_depends_on_seed_only() -> None:
    kw = dict(encoder_noise=True, velocity_estimate="backward_euler")

    def run(seed: int) -> np.ndarray:
        env = _make("safe_envs/ReactionWheelPendulum-v0", **kw)
        env.reset(seed=seed)
        return np.array([env.step([0.1])[0] for _ in range(20)])

    np.testing.assert_array_equal(run(4), run(4))
    assert not np.allclose(run(4), run(5))
    # noise is the encoders' quantization: the measured angle is within half a count of the truth
    env = _make("safe_envs/ReactionWheelPendulum-v0", **kw)
    env.reset(seed=0)
    for _ in range(20):
        obs, *_, info = env.step([0.1])
        assert abs(obs[0] - info["state"][0]) <= np.pi / 2048 + 1e-15


def _free_run(env_id: str, action: list[float], steps: int, **kw: object) -> tuple[np.ndarray, np.ndarray]:
    env = _make(env_id, **kw)
    env.reset(seed=0)
    first = env.unwrapped.state
    for _ in range(steps):
        _, _, terminated, _, _ = env.step(action)
        if terminated:
            break
    return first, env.unwrapped.state


@pytest.mark.parametrize(
    ("env_id", "index"), [("safe_envs/ReactionWheelPendulum-v0", 0), ("safe_envs/FurutaPendulum-v0", 1)]
)
def test_unforced_pendulums_fall_from_a_small_angle(env_id: str, index: int) -> None:
    x0 = np.zeros(3 if "Reaction" in env_id else 4)
    x0[index] = 0.01
    env = _make(env_id, reference="none")
    env.reset(seed=0, options={"state": x0})
    angles = []
    for _ in range(3000):
        _, _, terminated, _, _ = env.step([0.0])
        angles.append(abs(env.unwrapped.state[index]))
        if terminated:
            break
    assert max(angles) > 0.5  # it fell far from upright
    assert np.all(np.diff(angles[:200]) > 0)  # and moved away monotonically at first


def test_unpowered_maglev_plate_falls() -> None:
    first, last = _free_run("safe_envs/Maglev-v0", [0.0, 0.0, 0.0], 150)
    # x_v grows in the direction of gravity: after t seconds it moved by g t^2 / 2
    t = 150 * 0.0005
    assert last[0] - first[0] == pytest.approx(0.5 * 9.81 * t**2, rel=1e-9)
    env = _make("safe_envs/Maglev-v0")
    env.reset(seed=0)
    step = 1
    while not env.step([0.0, 0.0, 0.0])[2]:
        step += 1
    # it reaches a magnet (|r_j| < 5 mm) after falling 45 mm: sqrt(2 * 0.045 / g) = 0.096 s
    assert step * 0.0005 == pytest.approx(np.sqrt(2 * 0.045 / 9.81), abs=0.001)


def test_maglev_equilibrium_voltages_hold_the_plate() -> None:
    # F_j = k_j w_j / r_j^2 balancing gravity and the moments at r_j = -0.05 m
    from safe_envs.maglev import MaglevParams

    p = MaglevParams()
    F1 = p.mass * p.gravity * p.l2 / (p.l1 + p.l2)
    F23 = (p.mass * p.gravity - F1) / 2
    w = np.array([F1 / p.k1, F23 / p.k2, F23 / p.k3]) * 0.05**2
    env = _make("safe_envs/Maglev-v0", reference="constant")
    env.reset(seed=0)
    xd = env.unwrapped.true_model.x_dot(env.unwrapped.state, w)
    assert abs(xd[3]) < 1e-12 and abs(xd[4]) < 1e-3 and abs(xd[5]) < 1e-12


@pytest.mark.parametrize(
    "env_id", ["safe_envs/AdaptiveCruise-v0", "safe_envs/CruiseDelay-v0", "safe_envs/AdaptiveCruisePedals-v0"]
)
def test_cruise_vehicle_without_throttle_slows_down(env_id: str) -> None:
    env = _make(env_id, initial_state="random")
    env.reset(seed=3)
    v0 = env.unwrapped.state[0]
    zero = np.zeros(env.action_space.shape)
    speeds = [env.step(zero)[4]["state"][0] for _ in range(100)]
    assert v0 > 0 and speeds[-1] < v0
    assert np.all(np.diff(speeds) <= 0) and min(speeds) >= 0.0


def test_cruise_delay_applies_throttle_one_period_late() -> None:
    env = _make("safe_envs/CruiseDelay-v0")
    env.reset(seed=0)
    _, _, _, _, info1 = env.step([100.0])
    assert info1["state"][0] == 0.0  # the first 0.5 s still sees the zero command
    _, _, _, _, info2 = env.step([0.0])
    assert info2["state"][0] == pytest.approx(0.1788 * 100 / 0.2041 * (1 - np.exp(-0.2041 * 0.5)), rel=1e-6)


def test_collision_terminates_and_violation_is_a_cost() -> None:
    env = _make("safe_envs/AdaptiveCruise-v0", scenario="sim1")
    env.reset(seed=0)
    costs, terminated = [], False
    while not terminated:
        _, _, terminated, truncated, info = env.step([4.9])
        costs.append(info["cost"])
        assert not truncated
    assert info["state"][1] <= 0.0  # collided
    assert costs[0] == 0.0 and costs[-1] == 1.0 and not all(costs)


@pytest.mark.parametrize("env_id", IDS)
def test_nan_and_infinite_actions_raise(env_id: str) -> None:
    env = _make(env_id)
    env.reset(seed=0)
    bad = np.zeros(env.action_space.shape)
    bad[0] = np.nan
    with pytest.raises(ActionError, match="finite"):
        env.step(bad)
    bad[0] = np.inf
    with pytest.raises(ValueError, match="inf"):
        env.step(bad)
    with pytest.raises(ActionError, match="must be numbers, got 'up'"):  # not NumPy's "could not convert"
        env.step("up")


@pytest.mark.parametrize("env_id", IDS)
def test_a_misspelt_reset_option_raises(env_id: str) -> None:
    """Ignored, options={"stat": x0} would start the episode where the user did not ask."""
    env = _make(env_id)
    with pytest.raises(
        ParameterError, match=r"unknown reset option\(s\) \['stat'\] \(did you mean 'state'\?\); valid names are"
    ):
        env.reset(options={"stat": np.zeros(env.observation_space.shape)})


@pytest.mark.parametrize("env_id", IDS)
def test_out_of_bounds_action_saturates(env_id: str) -> None:
    env = _make(env_id)
    env.reset(seed=0)
    high = env.action_space.high * 10 + 1
    _, _, _, _, info = env.step(high)
    assert info["saturated"]
    env2 = _make(env_id)
    env2.reset(seed=0)
    _, _, _, _, info2 = env2.step(env2.action_space.high)
    assert not info2["saturated"]
    np.testing.assert_array_equal(info["state"], info2["state"])


@pytest.mark.parametrize("env_id", IDS)
def test_bad_configuration_raises_clear_errors(env_id: str) -> None:
    with pytest.raises(ParameterError, match="unknown parameter"):
        _make(env_id, params={"no_such_field": 1.0})
    with pytest.raises(ParameterError, match=r"dt \(s\) must be a finite number > 0"):
        _make(env_id, dt=0.0)
    with pytest.raises(ParameterError, match=r"dt \(s\) must be a finite number > 0"):
        _make(env_id, dt=float("nan"))
    with pytest.raises(ParameterError, match="substeps"):
        _make(env_id, substeps=0)
    with pytest.raises(ParameterError, match="dynamics must be one of"):
        _make(env_id, dynamics="real")
    with pytest.raises(TypeError, match="unexpected keyword"):
        _make(env_id, no_such_option=1)


@pytest.mark.parametrize("env_id", IDS)
def test_perturbed_dynamics_change_the_plant_not_the_model(env_id: str) -> None:
    nominal = _make(env_id).unwrapped
    real = _make(env_id, dynamics="perturbed").unwrapped
    assert nominal.params != real.params
    assert real.nominal_params == nominal.params
    assert real.model is nominal.model
    assert real.true_model is not real.model


@pytest.mark.parametrize("env_id", IDS)
def test_render_rgb_array(env_id: str) -> None:
    env = _make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 0  # something is drawn


def test_thesis_initial_states_and_references() -> None:
    rwp = _make("safe_envs/ReactionWheelPendulum-v0").unwrapped
    rwp.reset(seed=0)
    assert rwp.state[0] == 0.069
    assert rwp.reference(1.1)[0] == 0.140 and rwp.reference(3.1)[0] == -0.140 and rwp.reference(1.3)[0] == 0.0
    fur = _make("safe_envs/FurutaPendulum-v0").unwrapped
    assert fur.reference(1.1)[1] == 0.052 and fur.reference(3.1)[1] == -0.052
    mag = _make("safe_envs/Maglev-v0").unwrapped
    mag.reset(seed=0)
    np.testing.assert_allclose(mag.outputs(), [-0.05, -0.05, -0.05], atol=1e-15)
    assert mag.unwrapped.barrier_values()[1] < 0  # r_2 starts outside its band, as in the thesis
    ref = np.array([mag.reference(t) for t in np.arange(0, 10, 0.01)])
    lo = np.array(mag.nominal_params.r_rs) - mag.nominal_params.r_b
    assert np.all(ref.min(axis=0) < lo)  # the references leave the bands
    from safe_envs.cruise_common import SCENARIOS

    assert (SCENARIOS["sim1"].gap, SCENARIOS["sim2"].gap, SCENARIOS["sim3"].gap) == (30.0, 20.0, 170.0)
    assert (SCENARIOS["sim1"].cruise_speed, SCENARIOS["sim3"].cruise_speed) == (15.0, 22.0)


def test_random_initial_states_are_inside_the_safe_set() -> None:
    for env_id in IDS:
        env = _make(env_id, initial_state="random")
        for seed in range(20):
            _, info = env.reset(seed=seed)
            assert np.all(info["h"] > 0), (env_id, seed, info["h"])


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_leader_profile_in_batch_is_the_scalar_profile(name: str) -> None:
    """Leader speed and acceleration at many times (breakpoints, before, between and after them) equal
    the scalar functions exactly: the vector env's leader is the scalar env's."""
    s = SCENARIOS[name]
    ts = np.array([p[0] for p in s.leader])
    t = np.concatenate([ts, ts - 1e-9, ts + 1e-9, np.linspace(-5.0, ts[-1] + 5.0, 2001)])
    np.testing.assert_array_equal(s.leader_speed_batch(t), [s.leader_speed(float(x)) for x in t])
    np.testing.assert_array_equal(s.leader_accel_batch(t), [s.leader_accel(float(x)) for x in t])


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("mode", ["random", "thesis"])
def test_batched_initial_states_are_each_generators_scalar_draw(env_id: str, mode: str) -> None:
    """The vector env's resets: B initial states at once, episode i drawn from generator i exactly as the scalar env
    draws from its own (the box plants: NumPy's rng.uniform(low, high), bit for bit)."""
    env = gym.make(env_id, initial_state=mode).unwrapped
    seeds = [0, 1, 17, 2**31 + 5]
    batch = env.initial_state_batch([np.random.default_rng(s) for s in seeds], {})
    for i, s in enumerate(seeds):
        env._np_random = np.random.default_rng(s)
        np.testing.assert_array_equal(batch[i], env._initial_state({}))
        box = env.initial_box()
        if box is not None and mode == "random":
            np.testing.assert_array_equal(batch[i], np.random.default_rng(s).uniform(box[1], box[2]))
        if "Cruise" in env_id and mode == "random":  # host speed U(0, v_cruise), gap the headway limit + U(5, 60)
            r = np.random.default_rng(s)
            vh = r.uniform(0.0, env.scenario.cruise_speed)
            np.testing.assert_array_equal(batch[i][:2], [vh, TIME_HEADWAY * vh + r.uniform(5.0, 60.0)])
    if mode == "random":
        assert len({tuple(row) for row in batch}) == len(seeds)
    state = env._initial_state({"state": batch[0]})
    np.testing.assert_array_equal(env.initial_state_batch([env.np_random] * 2, {"state": state}), [state, state])


def test_a_state_that_is_not_finite_is_unsafe() -> None:
    """A diverged state (NaN barrier values) counts as a violation: cost 1.0 in the scalar and the vector env,
    margin -inf in the reports (``nan < 0`` is false, so a plain comparison would call it safe)."""
    from safe_envs.barrier import margin
    from safe_envs.vector import _cost

    h = np.array([[0.5, np.nan], [0.5, 0.2], [-0.1, 0.3], [np.inf, 1.0]])
    assert margin(h).tolist() == [-np.inf, 0.2, -0.1, 1.0]
    assert _cost(h).tolist() == [1.0, 0.0, 1.0, 0.0]
    env = gym.make("safe_envs/ReactionWheelPendulum-v0").unwrapped
    env.reset(seed=0)
    env._set_state((np.nan,) * len(env._xs))
    assert env._info(False)["cost"] == 1.0
    env._set_state((0.0,) * len(env._xs))
    assert env._info(False)["cost"] == 0.0


@pytest.mark.parametrize("env_id", IDS)
def test_a_parameter_of_the_wrong_sign_raises_naming_it(env_id: str) -> None:
    """A negative mass or a zero length is refused with the default beside it; the parameters that may be
    zero (dampings, drag, a delay, gravity) or of either sign (offsets, the maglev's signed positions) pass."""
    import dataclasses

    from safe_envs.base import replace_params

    params = gym.make(env_id).unwrapped.params
    cls = type(params)
    fields = {f.name for f in dataclasses.fields(cls)}
    any_sign, zero_ok = set(getattr(cls, "ANY_SIGN", ())), set(getattr(cls, "ZERO_ALLOWED", ()))
    assert any_sign | zero_ok <= fields  # (a misspelt name would exempt nothing)
    for name in sorted(fields):
        default = getattr(params, name)
        for value in (-abs(default) - 1.0, 0.0):
            allowed = name in any_sign or (value == 0.0 and name in zero_ok)
            if allowed:
                replace_params(params, {name: value})
            else:
                with pytest.raises(ParameterError, match=rf"parameter '{name}' of {cls.__name__} must be"):
                    replace_params(params, {name: value})
    with pytest.raises(ParameterError, match="must be > 0"):  # through gym.make
        gym.make(env_id, params={sorted(fields - any_sign - zero_ok)[0]: -1.0})


def test_a_misspelt_name_gets_the_closest_suggestion() -> None:
    """Every unknown-name error (arguments, parameters, options, config keys) names the closest valid name."""
    from safe_envs.errors import unknown_names

    err = unknown_names("argument(s)", {"horizn", "zzzz"}, ["horizon", "margin", "robust"])
    assert "(did you mean 'horizon'?)" in str(err) and "valid names are ['horizon', 'margin', 'robust']" in str(err)
    assert "did you mean" not in str(unknown_names("argument(s)", {"zzzz"}, ["horizon"]))
    with pytest.raises(ParameterError, match=r"\(did you mean 'pendulum_mass'\?\)"):
        gym.make("safe_envs/ReactionWheelPendulum-v0", params={"pendulum_mas": 1.0})
