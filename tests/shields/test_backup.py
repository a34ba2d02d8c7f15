"""The backup-set shield: its certified set is invariant, its backup sets are invariant, bad set-ups are refused."""

from __future__ import annotations

import dataclasses
import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.backup import BackupLaw
from safe_envs.barrier import Barrier
from safe_envs.errors import ParameterError
from safe_envs.maglev import state_from_outputs
from shields import SHIELDS, BackupShield, lqr_level_set
from shields.certifier import BRIEF_KEYS
from shields.errors import ShieldInfeasibleError
from training.policies.adversaries import GreedyAdversary

RWP, FURUTA, MAGLEV = "safe_envs/ReactionWheelPendulum-v0", "safe_envs/FurutaPendulum-v0", "safe_envs/Maglev-v0"
ACC, DELAY, PEDALS = "safe_envs/AdaptiveCruise-v0", "safe_envs/CruiseDelay-v0", "safe_envs/AdaptiveCruisePedals-v0"
PLANTS = [RWP, FURUTA, MAGLEV, ACC, DELAY, PEDALS]
#: the plants of the fast tier's random-initial-state test (all of them in the slow tier)
FAST_PLANTS = (RWP, ACC, DELAY)


@functools.cache
def shield_of(env_id: str) -> BackupShield:
    return BackupShield(gym.make(env_id, initial_state="random"), on_infeasible="ignore")


def wide_state(env_id: str, u: np.ndarray) -> np.ndarray:
    """A state from ``u`` in [0, 1)^6, in a box wider than the envs' random initial states (many are outside
    the certified set, some inside near its boundary)."""
    if env_id == RWP:
        return (u[:3] - 0.5) * 2 * np.array([0.087, 1.5, 60.0])
    if env_id == FURUTA:
        return (u[:4] - 0.5) * 2 * np.array([1.0, 0.061, 3.0, 3.0])
    if env_id == MAGLEV:
        p = shield_of(MAGLEV).env.unwrapped.nominal_params
        x = state_from_outputs(np.array(p.r_rs) + (u[:3] - 0.5) * 2 * p.r_b, p)
        x[3:] = (u[3:6] - 0.5) * 2 * np.array([0.1, 0.5, 1.0])
        return x
    v_h, v_l = 30.0 * u[0], 25.0 * u[2]
    cars = [v_h, 1.8 * v_h + 40.0 * (u[1] - 0.2), v_l]
    if env_id == PEDALS:  # the pedal lags, a_th in [0, A_th] and a_br in [0, A_br] (m/s^2)
        return np.array([*cars, 4.0 * u[3], 8.0 * u[4]])
    return np.array(cars)


def certified_sample(env_id: str, seed: int, count: int = 400) -> tuple[np.ndarray, np.ndarray | None]:
    """States of the certified set (and, for the delayed car, the commands already sent), found by sampling."""
    sh = shield_of(env_id)
    rng = np.random.default_rng(seed)
    x = np.array([wide_state(env_id, rng.random(6)) for _ in range(count)])
    pending = None if sh.pending_fn is None else rng.uniform(0, 100, size=(count, 1, 1))
    ok = sh.certified(x, pending)
    return x[ok], None if pending is None else pending[ok]


@pytest.mark.slow
@pytest.mark.parametrize("env_id", PLANTS)
@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), hold=st.integers(1, 50))
def test_the_certified_action_keeps_the_next_state_in_the_certified_set(env_id: str, seed: int, hold: int) -> None:
    """From states of the certified set, any actions in the bounds (bang-bang held ``hold`` periods for half the
    states, uniform for the others), step after step with the nominal model: every next state is certified
    and safe, every step feasible; the pushing agents reach the boundary, where the shield acts."""
    sh = shield_of(env_id)
    x, pending = certified_sample(env_id, seed)
    assert len(x) > 0
    rng = np.random.default_rng(seed + 1)
    bang = np.arange(len(x)) < len(x) // 2
    steps = 60 if env_id == DELAY else 150
    interventions = 0
    for k in range(steps):
        a = sh.low + (sh.high - sh.low) * rng.random((len(x), sh.model.m))
        side = np.random.default_rng([seed, k // hold]).random((len(x), 1)) < 0.5
        a[bang] = np.where(side, sh.low, sh.high)[bang]
        u, report = sh.certify_batch(a, x, np.zeros(len(x)), pending)
        assert report["feasible"].all(), k
        assert np.all(u >= sh.low) and np.all(u <= sh.high) and np.all(np.isfinite(u))
        interventions += int(report["intervened"].sum())
        if pending is None:
            applied = u
        else:  # the command sent now is applied after the delay; the oldest pending one now
            applied, pending = pending[:, 0, :], np.concatenate([pending[:, 1:, :], u[:, None, :]], axis=1)
        x = sh.model.rk4_batch(x, applied, sh.dt / sh.substeps, sh.substeps)
        assert np.all(sh.barrier_values(x) >= 0.0), k
        assert sh.certified(x, pending).all(), k
    assert interventions > 0


@pytest.mark.parametrize("env_id", [RWP, FURUTA, MAGLEV])
def test_the_level_set_is_invariant_under_the_law_on_the_nonlinear_model(env_id: str) -> None:
    """Fresh samples of the boundary (another seed than the construction's): V decreases in one period."""
    sh = shield_of(env_id)
    bs, law = sh.backup_set, sh.backup
    assert bs.P is not None and bs.c is not None and bs.c > 0
    rng = np.random.default_rng(12345)
    z = rng.standard_normal((20000, sh.model.n))
    z *= np.sqrt(bs.c / np.einsum("bi,ij,bj->b", z, bs.P, z))[:, None]
    x = np.array(law.x_eq) + z
    x_next = sh.model.rk4_batch(x, sh.backup_action(x), sh.dt / sh.substeps, sh.substeps)
    dz = x_next - np.array(law.x_eq)
    assert np.all(np.einsum("bi,ij,bj->b", dz, bs.P, dz) < bs.c)
    assert np.all(sh.barrier_values(x) > 0.0)  # inside the safe set


@pytest.mark.parametrize("env_id", [ACC, DELAY, PEDALS])
def test_the_cars_backup_set_is_invariant_on_the_plant(env_id: str) -> None:
    """From states of the closed-form backup set, the true plant (the scenario's leader, not the worst case)
    under the backup action stays in it and safe."""
    sh = shield_of(env_id)
    env = gym.make(env_id, max_episode_steps=None).unwrapped
    s_fn = sh.backup_set_values
    rng = np.random.default_rng(7)
    tried = 0
    for _ in range(600):
        x0 = wide_state(env_id, rng.random(6))
        if not np.all(s_fn(x0[None])[0] >= 0) or np.any(sh.barrier_values(x0[None]) < 0):
            continue
        tried += 1
        env.reset(seed=0, options={"state": x0})
        for _ in range(100):
            env.step(sh.backup_action(env.state))
            assert np.all(s_fn(env.state[None])[0] >= -1e-9) and env.barrier_values().min() >= -1e-9
    assert tried >= 20


@pytest.mark.parametrize("env_id", [p if p in FAST_PLANTS else pytest.param(p, marks=pytest.mark.slow) for p in PLANTS])
def test_from_the_envs_random_initial_states_every_agent_is_kept_safe(env_id: str) -> None:
    """A short scalar episode per agent kind (bang-bang, uniform, greedy): no violation, no infeasible step."""
    env = BackupShield(gym.make(env_id, initial_state="random", max_episode_steps=None))
    greedy = GreedyAdversary(env.unwrapped)
    rng = np.random.default_rng(3)
    steps = min(300, int(round(20.0 / env.unwrapped.dt)))
    for agent in ("bang_bang", "uniform", "greedy"):
        env.reset(seed=11)
        for k in range(steps):
            if agent == "greedy":
                a = greedy(getattr(env.unwrapped, greedy.view)[None])[0]
            elif agent == "uniform":
                a = rng.uniform(env.low, env.high)
            else:
                a = np.where((k // 20) % 2 == 0, env.high, env.low)
            _, _, terminated, _, info = env.step(a)
            assert info["cost"] == 0.0 and info["shield"]["feasible"], (agent, k, info["shield"])
            assert set(info["shield"]) >= {"blend", "backup_active", "certified_margin", "action_out"}
            if terminated:
                break
        assert env.episode_infeasible == 0


def test_the_greedy_adversary_takes_the_vertex_that_lowers_the_barrier_most() -> None:
    base = gym.make(RWP).unwrapped
    greedy = GreedyAdversary(base)
    x = np.array([[0.08, 0.5, 0.0], [-0.08, -0.5, 0.0]])
    a = greedy(x)
    for xi, ai in zip(x, a):
        preds = [base.model.rk4_batch(xi[None], np.array([[v]]), base.dt, 1) for v in (-1.0, 1.0)]
        h = [base.barrier_values(p[0])[0] for p in preds]
        assert ai[0] == (-1.0, 1.0)[int(np.argmin(h))]
    assert a[0, 0] != a[1, 0]  # pushes each way toward its own limit


def test_a_state_outside_the_certified_set_is_reported_not_raised_and_raise_on_request() -> None:
    sh = shield_of(RWP)
    x = np.array([0.086, 3.0, 0.0])  # at the limit, moving out fast: no bounded action recovers it
    assert not sh.certified(x)[0]
    u, report = sh.certify([1.0], x, 0.0)
    assert not report["feasible"] and report["blend"] == 1.0 and np.isfinite(u).all()
    assert u[0] == pytest.approx(sh.backup_action(x)[0])
    env = BackupShield(gym.make(RWP), on_infeasible="raise")
    env.reset(seed=0, options={"state": x})
    with pytest.raises(ShieldInfeasibleError, match="outside the certified set"):
        env.step([1.0])


@pytest.mark.slow
def test_check_env_and_the_spec_rebuild_the_shield() -> None:
    env = BackupShield(gym.make(RWP, initial_state="random"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    again = gym.make(env.spec)
    a = [env.reset(seed=4)[0], again.reset(seed=4)[0]]
    for _ in range(20):
        a = [e.step([0.7])[0] for e in (env, again)]
    np.testing.assert_array_equal(a[0], a[1])
    assert SHIELDS["backup"] is BackupShield


@pytest.mark.slow
@pytest.mark.parametrize("env_id", [MAGLEV, PEDALS])
def test_the_per_input_blend_moves_only_the_inputs_the_rollout_needs(env_id: str) -> None:
    """Several inputs: after the common factor lambda, each input's own factor lambda_i <= lambda is bisected.
    From certified states, agents that push (the vertex of the bounds farthest from the backup action for
    half the states, uniform for the others), step after step behind the per-input shield; at every state the
    shield with the common factor alone is asked too: every input is corrected no more than by it
    (|u_i - a_i| = lambda_i |pi_B,i - a_i|), often strictly less, and the next state stays certified."""
    common = BackupShield(gym.make(env_id, initial_state="random"), per_input=False, on_infeasible="ignore")
    sh = shield_of(env_id)
    x, _ = certified_sample(env_id, 3, count=200)
    rng = np.random.default_rng(4)
    blended = less = 0
    for _ in range(40):
        a = sh.low + (sh.high - sh.low) * rng.random((len(x), sh.model.m))
        push = np.where(sh.backup_action(x) > 0.5 * (sh.low + sh.high), sh.low, sh.high)
        a[::2] = push[::2]
        u, report = sh.certify_batch(a, x, np.zeros(len(x)))
        u_c, report_c = common.certify_batch(a, x, np.zeros(len(x)))
        assert report["feasible"].all() and report_c["feasible"].all()
        assert np.all(np.abs(u - a) <= np.abs(u_c - a) + 1e-12)
        assert np.all(report["blend"] <= report_c["blend"])
        blended += int(report_c["intervened"].sum())
        less += int(np.sum(np.linalg.norm(u - a, axis=1) < np.linalg.norm(u_c - a, axis=1) - 1e-9))
        x = sh.model.rk4_batch(x, u, sh.dt / sh.substeps, sh.substeps)
        assert sh.certified(x).all() and np.all(sh.barrier_values(x) >= 0.0)
    assert blended > 50 and less >= 0.2 * blended, (blended, less)


def test_one_input_is_not_blended_twice() -> None:
    """With one input the per-input pass does not run: the same actions, bit for bit, along bang-bang
    trajectories that reach the boundary."""
    sh = shield_of(RWP)
    common = BackupShield(gym.make(RWP), per_input=False)
    x, _ = certified_sample(RWP, 5)
    a = np.where(np.random.default_rng(6).random((len(x), 1)) < 0.5, sh.low, sh.high)
    moved = 0
    for _ in range(100):
        u, _ = sh.certify_batch(a, x, np.zeros(len(x)))
        assert np.array_equal(u, common.certify_batch(a, x, np.zeros(len(x)))[0])
        moved += int(np.sum(u != a))
        x = sh.model.rk4_batch(x, u, sh.dt / sh.substeps, sh.substeps)
    assert moved > 0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", [RWP, PEDALS])
def test_the_brief_report_is_the_full_reports_keys(env_id: str) -> None:
    """``brief=True`` (the native training loop's) skips the prediction: the keys it keeps are the full
    report's, bit for bit, on states where the shield blends, and before ``active_after`` too."""
    for sh in (shield_of(env_id), BackupShield(gym.make(env_id), active_after=0.5, on_infeasible="ignore")):
        x, _ = certified_sample(env_id, 7)
        a = np.where(np.random.default_rng(8).random((len(x), sh.model.m)) < 0.5, sh.low, sh.high)
        t = np.linspace(0.0, 1.0, len(x))
        hit = inactive = 0
        for _ in range(30):
            u, full = sh.certify_batch(a, x, t)
            hit, inactive = hit + full["intervened"].sum(), inactive + (~full["active"]).sum()
            ub, brief = sh.certify_batch(a, x, t, brief=True)
            assert np.array_equal(u, ub) and list(brief) == list(BRIEF_KEYS)
            for key in BRIEF_KEYS:
                assert np.array_equal(brief[key], full[key]) and brief[key].dtype == full[key].dtype, key
            x = sh.model.rk4_batch(x, u, sh.dt / sh.substeps, sh.substeps)
        assert hit > 0 and (inactive > 0) == (sh.active_after > 0)


@pytest.mark.parametrize("env_id", [RWP])
def test_the_parallel_rollouts_give_the_serial_results(env_id: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A batch of PARALLEL_ROWS rows or more runs its rollouts and blends on Numba's threads: the same report,
    bit for bit, as the one loop (forced either way, so that it holds on a one-core machine too)."""
    import shields.rollout

    sh = BackupShield(gym.make(env_id, initial_state="random"), on_infeasible="ignore")
    rng = np.random.default_rng(9)
    x = np.array([wide_state(env_id, rng.random(6)) for _ in range(2 * shields.rollout.PARALLEL_ROWS)])
    a = sh.low + (sh.high - sh.low) * rng.random((len(x), sh.model.m))
    pending = None if sh.pending_fn is None else rng.uniform(0, 100, size=(len(x), 1, 1))
    reports = []
    for parallel in (False, True):
        monkeypatch.setattr(shields.rollout, "_parallel", lambda rows, on=parallel: on)
        reports.append(sh.certify_batch(a, x, np.zeros(len(x)), pending)[1])
    serial, threaded = reports
    assert serial["intervened"].any() and serial["feasible"].any() and not serial["feasible"].all()
    for key, value in serial.items():
        assert np.array_equal(value, threaded[key]) if isinstance(value, np.ndarray) else value == threaded[key], key


def test_bad_set_ups_raise_named_errors() -> None:
    env = gym.make(RWP)
    law = env.unwrapped.backup_law()
    with pytest.raises(ParameterError, match="leaves the action bounds"):
        BackupShield(env, backup=dataclasses.replace(law, u_eq=(2.0,)))
    with pytest.raises(ParameterError, match="horizon"):
        BackupShield(env, horizon=0.0)
    with pytest.raises(ParameterError, match="horizon"):
        dataclasses.replace(law, horizon=-1.0)
    with pytest.raises(ParameterError, match="gain"):
        dataclasses.replace(law, gain=((1.0, 2.0),))
    with pytest.raises(ParameterError, match="does not stabilize"):
        BackupShield(env, backup=dataclasses.replace(law, gain=((3.906, 0.599, 0.0569),)))
    tiny = Barrier(1e-40 - env.unwrapped.model.states[0] ** 2 * 0 - 1.0, env.unwrapped.model.states)
    with pytest.raises(ParameterError, match="not inside the safe set"):
        BackupShield(env, barriers=[tiny])
    for bad in ((3,), (0, 0), (0, 1, 2), ("a",), 0, (True,)):
        with pytest.raises(ParameterError, match="free states"):
            dataclasses.replace(law, free=bad)
    with pytest.raises(ParameterError, match="gain on them must be 0"):
        dataclasses.replace(law, free=(2,))
    with pytest.raises(ParameterError, match=r"leaves \['alpha'\] free"):
        BackupShield(env, backup=dataclasses.replace(law, gain=((0.0, -0.599, -0.0569),), free=(0,)))
    with pytest.raises(ParameterError, match="arm_mas"):
        BackupShield(gym.make(FURUTA), robust={"arm_mas": [1.0, 1.5]})
    with pytest.raises(ParameterError, match="blend_iterations"):
        BackupShield(env, blend_iterations=-1)
    with pytest.raises(ParameterError, match="per_input must be true or false, got 'yes'"):
        BackupShield(env, per_input="yes")
    with pytest.raises(ParameterError, match="leader_decel"):
        BackupShield(gym.make(ACC), backup_options={"leader_decel": -1.0})
    with pytest.raises(ParameterError, match="valid names"):
        BackupShield(env, horizn=1.0)


def test_an_empty_backup_set_is_an_error() -> None:
    """A barrier that leaves no room around the equilibrium: no level set lies inside the safe set."""
    base = gym.make(RWP).unwrapped
    alpha = base.model.states[0]
    sliver = Barrier(1e-300 - alpha**2, base.model.states)
    law = base.backup_law()
    with pytest.raises(ParameterError, match="empty"):
        lqr_level_set(base.model, law, [sliver], base.action_space.low, base.action_space.high, base.dt)


def test_an_input_delay_needs_a_constant_law() -> None:
    env = gym.make(DELAY)
    law = env.unwrapped.backup_law()
    with pytest.raises(ParameterError, match="constant"):
        BackupShield(env, backup=BackupLaw(law.x_eq, law.u_eq, ((0.0, 0.0, 0.0),), 10.0, law.terminal))


def test_states_of_the_wrong_shape_raise_before_the_compiled_rollout() -> None:
    sh = shield_of(MAGLEV)
    for bad in ([5e3] * 3, np.zeros((2, 5)), np.zeros((1, 7)), [[0.0] * 6] * 2 + [[0.0] * 5]):
        with pytest.raises(ParameterError, match="shape|numbers"):
            sh.certify_batch(np.zeros((1, 3)), bad, [0.0])
        with pytest.raises(ParameterError, match="shape|numbers"):
            sh.certified(bad)
    with pytest.raises(ParameterError, match="pending"):
        shield_of(DELAY).certify_batch(np.zeros((2, 1)), np.zeros((2, 3)), [0.0, 0.0], np.zeros((2, 1)))
