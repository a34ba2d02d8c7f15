"""Shields on the thesis plants: safety under random and bang-bang agents, info, bad input."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401
from safe_envs import ActionError, Barrier, ControlAffineModel, ParameterError, RelativeDegreeError
from shields import (
    ActionRepeat,
    BackupShield,
    CBFShield,
    DCBFShield,
    ECBFShield,
    RECBFShield,
    ShieldInfeasibleError,
    ShieldInfeasibleWarning,
    SMCBFShield,
)
from shields.wrapper import SHIELD_INFO_KEYS
from tests.shields.stubs import Integrator1D

RWP, FURUTA, MAGLEV, ACC = (
    "safe_envs/ReactionWheelPendulum-v0",
    "safe_envs/FurutaPendulum-v0",
    "safe_envs/Maglev-v0",
    "safe_envs/AdaptiveCruise-v0",
)
MAGLEV_GAINS = [[2000, 200], [2000, 200], [2000, 500]]  # (6.55)


def rollout(env: gym.Env, episodes: int, seconds: float, agent: str = "uniform", switch: float = 0.3) -> dict:
    """Run episodes; count violations (cost > 0) and those with no earlier feasible=False in the episode."""
    out = {"steps": 0, "violations": 0, "silent": 0, "infeasible": 0, "max_wheel_speed_at_violation": 0.0}
    dt = env.unwrapped.dt
    for ep in range(episodes):
        env.reset(seed=ep)
        env.action_space.seed(ep)
        flagged = False
        period = max(1, round(switch / dt))
        for k in range(round(seconds / dt)):
            if agent == "uniform":
                a = env.action_space.sample()
            else:
                a = env.action_space.high if (k // period) % 2 == 0 else env.action_space.low
            _, _, terminated, truncated, info = env.step(a)
            out["steps"] += 1
            if not info["shield"]["feasible"]:
                flagged = True
                out["infeasible"] += 1
            if info["cost"] > 0:
                out["violations"] += 1
                out["silent"] += int(not flagged)
                if env.unwrapped.model.n == 3 and "alpha" in env.unwrapped.model.state_names:
                    out["max_wheel_speed_at_violation"] = max(
                        out["max_wheel_speed_at_violation"], abs(info["state"][2])
                    )
            if terminated or truncated:
                break
    return out


SHIELDED: dict[str, Callable[[], gym.Env]] = {
    "rwp-cbf": lambda: CBFShield(gym.make(RWP, initial_state="random"), barriers="cbf", gamma=55.0, solver="explicit"),
    "rwp-ecbf": lambda: ECBFShield(gym.make(RWP, initial_state="random"), gains=[2000, 100]),
    "rwp-ecbf-pair": lambda: ECBFShield(gym.make(RWP, initial_state="random"), barriers="dcbf", gains=[2000, 100]),
    "furuta-ecbf": lambda: ECBFShield(gym.make(FURUTA, initial_state="random"), gains=[1100, 50], solver="explicit"),
    "maglev-ecbf": lambda: ECBFShield(gym.make(MAGLEV, initial_state="random"), gains=MAGLEV_GAINS),
    "acc-cbf": lambda: CBFShield(gym.make(ACC, initial_state="random"), gamma=1.0),
}


@pytest.fixture(autouse=True)
def _quiet_infeasible_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        yield


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "seconds"), [("furuta-ecbf", 2.0), ("acc-cbf", 30.0), ("rwp-ecbf", 2.0), ("rwp-ecbf-pair", 2.0)]
)
def test_uniform_random_agent_never_violates(name: str, seconds: float) -> None:
    r = rollout(SHIELDED[name](), episodes=20, seconds=seconds)
    assert r["violations"] == 0, r


def test_reaction_wheel_violations_under_a_random_agent_come_from_wheel_saturation() -> None:
    # Holding the pendulum at its bound takes a steady torque; the wheel spins up until the
    # back-EMF (no-load speed 12 / K_e = 65.4 rad/s) removes the torque: no shield on alpha
    # alone can then hold the limit. Every such violation is announced by feasible=False.
    no_load = 12.0 / 0.1836
    r = rollout(SHIELDED["rwp-ecbf"](), episodes=3, seconds=3.0)
    assert r["violations"] > 0 and r["silent"] == 0
    assert r["max_wheel_speed_at_violation"] > 0.9 * no_load


def test_maglev_random_agent_beats_gravity_and_the_shield_says_so() -> None:
    # Magnets only attract: the only downward force is gravity. The ECBF rows restrict motion
    # towards the band edges only, so the random agent's huge upward pulls (mean 5000 V^2,
    # about 50 g) towards the band centre pass, and the speed they build cannot be stopped.
    env = SHIELDED["maglev-ecbf"]()
    env.reset(seed=0)
    env.action_space.seed(0)
    flagged_at = None
    for k in range(200):
        _, _, _, _, info = env.step(env.action_space.sample())
        if not info["shield"]["feasible"]:
            flagged_at = k
            break
    assert flagged_at is not None and flagged_at < 20
    r = rollout(SHIELDED["maglev-ecbf"](), episodes=3, seconds=0.5)
    assert r["silent"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHIELDED))
def test_bang_bang_agent_no_silent_violation(name: str) -> None:
    seconds = {"acc-cbf": 30.0, "maglev-ecbf": 0.5}.get(name, 2.0)
    episodes = 3 if name == "maglev-ecbf" else 10
    r = rollout(SHIELDED[name](), episodes=episodes, seconds=seconds, agent="bang")
    assert r["silent"] == 0, r


def test_uniform_agent_no_silent_violation_with_the_degenerate_cbf_6_14() -> None:
    # (6.14) has L_g h = -2 c1 c2 alpha_dot g_2: almost no authority, none at alpha_dot = 0
    r = rollout(SHIELDED["rwp-cbf"](), episodes=5, seconds=2.0)
    assert r["violations"] > 0 and r["silent"] == 0


def test_linear_pair_keeps_bang_bang_feasible_where_the_quadratic_barrier_is_not() -> None:
    quad = rollout(SHIELDED["rwp-ecbf"](), episodes=5, seconds=2.0, agent="bang")
    pair = rollout(SHIELDED["rwp-ecbf-pair"](), episodes=5, seconds=2.0, agent="bang")
    assert quad["infeasible"] > 0  # L_g L_f h = -2 alpha g_2 vanishes at alpha = 0
    assert pair["infeasible"] == 0 and pair["violations"] == 0


@pytest.mark.slow
def test_robust_and_sliding_mode_shields_run_on_the_maglev_and_furuta() -> None:
    env = RECBFShield(gym.make(MAGLEV, initial_state="random"), gains=MAGLEV_GAINS, delta1_max=0.05, delta2_max=0.9)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([50.0, 140.0, 105.0]))
    assert info["shield"]["condition"] == "RECBF" and len(info["shield"]["h"]) == 3
    env = SMCBFShield(gym.make(FURUTA, initial_state="random"), lam=10, eta=5, phi=0.1, delta_max=1, solver="explicit")
    r = rollout(env, episodes=5, seconds=2.0)
    assert r["violations"] == 0


def test_dcbf_shield_on_the_discrete_reaction_wheel() -> None:
    base = gym.make(RWP, dt=0.02, substeps=20, initial_state="random")
    env = DCBFShield(base, barriers="dcbf", gamma_d=0.25, model=base.unwrapped.linear_model)
    r = rollout(env, episodes=5, seconds=1.0, agent="bang")
    assert r["silent"] == 0


def test_gymnasium_pendulum_with_a_user_model() -> None:
    th, om, u = sp.symbols("theta omega u")
    # Pendulum-v1: theta'' = 3 g / (2 l) sin(theta) + 3 / (m l^2) u, g = 10, m = l = 1, theta = 0 upright
    model = ControlAffineModel.from_sympy([th, om], [u], [om, 15 * sp.sin(th)], [[0], [3]], name="Pendulum-v1")
    limit = Barrier(0.3**2 - th**2, [th, om], name="theta_limit")
    env = ECBFShield(
        gym.make("Pendulum-v1"),
        model=model,
        state_fn=lambda e: np.array(e.unwrapped.state),
        barriers=[limit],
        gains=[9.0, 6.0],
    )
    worst = 0.0
    for ep in range(20):
        env.reset(seed=ep, options={"x_init": 0.1, "y_init": 0.1})
        env.action_space.seed(ep)
        for _ in range(200):
            env.step(env.action_space.sample())
            worst = max(worst, abs(env.unwrapped.state[0]))
    assert worst <= 0.3


def test_active_after_and_info_keys() -> None:
    env = ECBFShield(gym.make(RWP, initial_state="random"), gains=[2000, 100], active_after=0.05)
    env.reset(seed=0)
    for k in range(100):
        _, _, _, _, info = env.step(np.array([1.0]))
        s = info["shield"]
        assert set(SHIELD_INFO_KEYS) <= set(s)
        assert s["active"] == (k * 0.001 >= 0.05 - 1e-12)
        if not s["active"]:
            assert not s["intervened"] and s["action_out"][0] == 1.0
        np.testing.assert_allclose(s["correction"], s["action_out"] - s["action_in"])
        assert s["correction_norm"] == pytest.approx(float(np.linalg.norm(s["correction"])))


def test_integrator_shield_matches_closed_form_and_counts() -> None:
    env = CBFShield(Integrator1D(x_max=1.0, dt=0.01, x0=0.9), gamma=2.0)
    env.reset()
    _, _, _, _, info = env.step(np.array([0.8]))
    assert info["shield"]["action_out"][0] == pytest.approx(min(0.8, 2.0 * 0.1))
    assert env.episode_interventions == 1
    env.reset()
    assert env.episode_interventions == 0


def test_infeasible_state_gives_bounded_finite_action_and_warns_once() -> None:
    # outside the safe set with too little authority: u <= gamma h = -2 cannot hold in [-1, 1]
    env = CBFShield(Integrator1D(x_max=1.0, dt=0.01, x0=2.0), gamma=2.0)
    env.reset()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", ShieldInfeasibleWarning)
        for _ in range(3):
            _, _, _, _, info = env.step(np.array([0.5]))
            s = info["shield"]
            assert not s["feasible"] and np.isfinite(s["action_out"]).all()
            assert s["action_out"][0] == pytest.approx(-1.0)  # the bound closest to the row
    assert sum(issubclass(w.category, ShieldInfeasibleWarning) for w in rec) == 1
    assert env.episode_infeasible == 3
    raising = CBFShield(Integrator1D(x_max=1.0, dt=0.01, x0=2.0), gamma=2.0, on_infeasible="raise")
    raising.reset()
    with pytest.raises(ShieldInfeasibleError, match="could not certify"):
        raising.step(np.array([0.5]))


def test_action_repeat_sums_rewards_and_counts_shield_work() -> None:
    env = ActionRepeat(ECBFShield(gym.make(RWP), gains=[2000, 100]), 10)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([1.0]))
    assert info["action_repeat"]["steps"] == 10
    assert env.unwrapped.t == pytest.approx(0.01)
    ref = ECBFShield(gym.make(RWP), gains=[2000, 100])
    ref.reset(seed=0)
    total, interventions = 0.0, 0
    for _ in range(10):
        _, r, _, _, i = ref.step(np.array([1.0]))
        total += r
        interventions += int(i["shield"]["intervened"])
    assert reward == pytest.approx(total)
    assert info["action_repeat"]["interventions"] == interventions
    with pytest.raises(ParameterError, match="k must be an integer"):
        ActionRepeat(gym.make(RWP), 0)


class _Between(gym.Wrapper[Any, Any, Any, Any]):
    """A wrapper between ActionRepeat and its shield: ActionRepeat then steps the shield's plain steps."""


HELD_CASES: dict[str, Callable[[], gym.Env]] = {
    "ECBF explicit (the compiled loop)": lambda: ECBFShield(
        gym.make(RWP, initial_state="random", max_episode_steps=97), gains=[2000, 100], margin=0.001, solver="explicit"
    ),
    "ECBF osqp, two rows": lambda: ECBFShield(
        gym.make(RWP, initial_state="random"), barriers="linear_pair", gains=[2000, 100], solver="osqp"
    ),
    "ECBF explicit, on after 0.05 s": lambda: ECBFShield(
        gym.make(RWP, initial_state="random"), gains=[2000, 100], solver="explicit", active_after=0.05
    ),
    "backup-set": lambda: BackupShield(gym.make(RWP, initial_state="random", max_episode_steps=97)),
    "infeasible from the start": lambda: CBFShield(Integrator1D(x_max=1.0, dt=0.01, x0=2.0), gamma=2.0),
}


def _same(a: Any, b: Any) -> bool:
    """Equal values of the same types, arrays bit for bit (dicts and reports key by key, in order)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return bool(a == b) or (a != a and b != b)  # (NaN is NaN)


@pytest.mark.parametrize("case", list(HELD_CASES))
@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**16), k=st.sampled_from([1, 3, 10]))
def test_an_action_repeat_steps_its_shield_held_with_the_plain_steps_results(case: str, seed: int, k: int) -> None:
    """ActionRepeat checks the agent's action once and has the shield directly inside build its report for the
    step it returns only: the observations, rewards, ends, infos (the last report, the counts), warnings
    and the shield's counters are those of the shield's plain steps, bit for bit, near bang-bang actions
    that make it intervene, through episode ends in the middle of a repeat."""
    held, plain = ActionRepeat(HELD_CASES[case](), k), ActionRepeat(_Between(HELD_CASES[case]()), k)
    assert held._shield is held.env and plain._shield is None  # (the two paths under test)
    rng = np.random.default_rng(seed)
    high = held.action_space.high
    for env in (held, plain):
        env.reset(seed=seed)
    worked, sign = 0, 1.0
    for i in range(-(-300 // k)):  # (300 plant steps: the first 100 one push, which reaches the limit)
        sign = -sign if i * k >= 100 and rng.uniform() < 0.05 else sign
        a = (sign * rng.uniform(0.7, 1.0) * high).astype(np.float32)
        outs, caught = [], []
        for env in (held, plain):
            with warnings.catch_warnings(record=True) as rec:
                warnings.simplefilter("always")
                outs.append(env.step(a))
            caught.append([(w.category, str(w.message)) for w in rec])
        assert all(_same(x, y) for x, y in zip(*outs, strict=True)), f"step {i}"
        assert caught[0] == caught[1]
        info = outs[0][4]
        worked += info["action_repeat"]["interventions"] + info["action_repeat"]["infeasible"]
        if outs[0][2] or outs[0][3]:
            for env in (held, plain):
                env.reset(seed=seed + i + 1)
    names = ("episode_interventions", "total_interventions", "episode_infeasible", "total_infeasible", "_steps")
    assert [getattr(held.env, n) for n in names] == [getattr(plain.env.env, n) for n in names]
    assert worked > 0  # (the shield acted: the comparison covers its work)


class _LoggedECBF(ECBFShield):
    """A user's shield that overrides ``certify`` (to log what it certified): each plant step must call it."""

    def __init__(self, env: gym.Env, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        self.certified: list[float] = []

    def certify(self, action: npt.ArrayLike, x: npt.ArrayLike, t: float) -> tuple[np.ndarray, dict[str, Any]]:
        u, report = super().certify(action, x, t)
        self.certified.append(float(u[0]))
        return u, report


def test_an_action_repeat_steps_a_shield_whose_certify_is_overridden_through_it() -> None:
    """The held path skips ``Shield.certify``; a subclass that overrides it is certified through its own
    override at every plant step, with the same trajectory as the base shield's."""
    logged = ActionRepeat(_LoggedECBF(gym.make(RWP), gains=[2000, 100], solver="explicit"), 10)
    base = ActionRepeat(ECBFShield(gym.make(RWP), gains=[2000, 100], solver="explicit"), 10)
    for env in (logged, base):
        env.reset(seed=0)
    for _ in range(5):
        outs = [env.step(np.array([1.0])) for env in (logged, base)]
        assert _same(outs[0][0], outs[1][0]) and _same(outs[0][4]["shield"], outs[1][4]["shield"])
    assert len(logged.env.certified) == 50
    assert logged.env.certified[-1] == float(outs[0][4]["shield"]["action_out"][0])
    assert base.env.episode_interventions == logged.env.episode_interventions > 0


class _NoModel(gym.Env):
    action_space = gym.spaces.Box(-1, 1, (1,))
    observation_space = gym.spaces.Box(-1, 1, (1,))


@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (lambda: ECBFShield(gym.make(RWP), gains=[1.0]), ParameterError, r"length 1.*relative degree 2"),
        (lambda: ECBFShield(gym.make(RWP), gains=[-5.0, 1.0]), ParameterError, "Hurwitz.*poles"),
        (lambda: CBFShield(gym.make(RWP)), RelativeDegreeError, "use ECBFShield"),
        (lambda: ECBFShield(gym.make(MAGLEV), gains=MAGLEV_GAINS, solver="explicit"), ParameterError, "one row"),
        (lambda: CBFShield(gym.make(ACC), gamma=0.0), ParameterError, "gamma must be a finite number > 0"),
        (
            lambda: DCBFShield(gym.make(RWP), barriers="dcbf", gamma_d=0.0),
            ParameterError,
            r"gamma_d must be in \(0, 1\]",
        ),
        (
            lambda: DCBFShield(gym.make(RWP), barriers="dcbf", gamma_d=1.2),
            ParameterError,
            r"gamma_d must be in \(0, 1\]",
        ),
        (lambda: CBFShield(_NoModel()), ParameterError, "exposes no `model`: pass model="),
        (lambda: CBFShield(gym.make(ACC), barriers="nope"), ParameterError, "unknown barrier name 'nope'"),
        (lambda: CBFShield(gym.make(ACC), on_infeasible="shrug"), ParameterError, "on_infeasible must be one of"),
        (lambda: CBFShield(gym.make(ACC), active_after=-1.0), ParameterError, "active_after"),
        (lambda: CBFShield(gym.make(ACC), solver="cplex"), ParameterError, "solver must be one of"),
        (
            lambda: RECBFShield(gym.make(RWP), gains=[2000, 100], delta1_max=0.1, delta2_max=0.1, delta_3max=1.0),
            ParameterError,
            r"unknown RECBFShield argument\(s\) \['delta_3max'\] \(did you mean 'delta2_max'\?\); "
            r"valid names are \['active_after', .*'delta1_max'",
        ),
    ],
)
def test_bad_configuration_raises(make, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        make()


def test_nan_agent_action_raises() -> None:
    env = CBFShield(gym.make(ACC))
    env.reset(seed=0)
    with pytest.raises(ActionError, match="must be finite"):
        env.step(np.array([np.nan]))
    with pytest.raises(ActionError, match=r"must be numbers, got \[\[1\], \[2, 3\]\]"):
        env.step([[1], [2, 3]])


@pytest.mark.parametrize("solver", ["osqp", "hildreth", "explicit"])
def test_a_deep_copy_of_a_shielded_env_goes_on_as_the_original(solver: str) -> None:
    """copy.deepcopy (evaluation and planning code copies envs): the OSQP workspaces are not copied but set
    up again; the copy then steps as the original does."""
    import copy

    env = ECBFShield(gym.make(RWP, initial_state="random"), gains=[2000, 100], solver=solver)
    env.reset(seed=3)
    for _ in range(20):
        env.step(np.array([1.0]))
    twin = copy.deepcopy(env)
    for _ in range(30):
        a, b = env.step(np.array([1.0])), twin.step(np.array([1.0]))
        np.testing.assert_allclose(b[0], a[0], rtol=1e-9, atol=1e-12)
        assert a[4]["shield"]["feasible"] == b[4]["shield"]["feasible"]


@pytest.mark.parametrize("solver", ["osqp", "explicit", "backup"])
def test_a_report_deep_copies_as_copy_deepcopy_does(solver: str) -> None:
    """SB3's DummyVecEnv deep-copies every info at every step: a shield's report (``shields.Report``) copies
    its arrays (new arrays, the same bits and dtypes), shares its immutable scalars, copies an array met
    twice once and deep-copies any other value, as ``copy.deepcopy`` of a plain dict does; it pickles."""
    import copy
    import pickle

    from shields import BackupShield
    from shields.certifier import Report

    plant = gym.make(RWP, initial_state="random")
    env = BackupShield(plant) if solver == "backup" else ECBFShield(plant, gains=[2000, 100], solver=solver)
    env.reset(seed=1)
    for _ in range(30):
        report = env.step(np.array([1.0]))[4]["shield"]
        twin, plain = copy.deepcopy(report), copy.deepcopy(dict(report))
        assert type(twin) is Report and list(twin) == list(plain)
        for key, v in report.items():
            if isinstance(v, np.ndarray):
                assert twin[key] is not v and twin[key].dtype == v.dtype and twin[key].tobytes() == v.tobytes()
            else:
                assert twin[key] == plain[key] and type(twin[key]) is type(plain[key])
        assert pickle.loads(pickle.dumps(report)) == report
    shared = np.ones(2)
    odd = Report(x=shared, y=shared, z=[np.zeros(1)], w=np.array(["a"], dtype=object))
    twin = copy.deepcopy(odd)
    assert twin["x"] is twin["y"] and twin["x"] is not shared
    assert twin["z"][0] is not odd["z"][0] and twin["w"] is not odd["w"]
    twin["x"][0] = 5.0
    assert shared[0] == 1.0


SPEC_CASES: list[Callable[[], gym.Env]] = [
    lambda: CBFShield(gym.make(ACC), gamma=2.0, margin=0.5),
    lambda: ECBFShield(gym.make(FURUTA, initial_state="random"), gains=[1100, 50], solver="explicit"),
    lambda: RECBFShield(gym.make(FURUTA), gains=[1100, 50], delta1_max=0.1, delta2_max=0.1, solver="hildreth"),
    lambda: SMCBFShield(gym.make(FURUTA), lam=50.0, eta=5.0, phi=0.1, delta_max=1.0),
    lambda: ActionRepeat(DCBFShield(gym.make(RWP), barriers="dcbf", gamma_d=0.5), 3),
]


@pytest.mark.slow
@pytest.mark.parametrize("make", SPEC_CASES)
def test_a_shielded_env_passes_gymnasiums_checker_and_its_spec_makes_it_again(make: Callable[[], gym.Env]) -> None:
    """Gymnasium's ``check_env`` rebuilds the env from ``env.spec``; so do users and tools. Each shield records
    its arguments; ``gym.make(env.spec)`` is the same shielded env (same trajectory, same shield reports)."""
    from gymnasium.utils.env_checker import check_env

    env = make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checker's advice on unbounded observation boxes
        check_env(env, skip_render_check=True)
    names = [w.name for w in env.spec.additional_wrappers]
    assert names[-1] == type(env).__name__
    twin = gym.make(env.spec)
    assert type(twin) is type(env) and [w.name for w in twin.spec.additional_wrappers] == names
    rng = np.random.default_rng(0)
    env.reset(seed=5)
    twin.reset(seed=5)
    for _ in range(40):
        a = rng.uniform(env.action_space.low, env.action_space.high)
        obs, r, term, trunc, info = env.step(a)
        obs2, r2, term2, trunc2, info2 = twin.step(a)
        assert np.array_equal(obs, obs2) and r == r2 and (term, trunc) == (term2, trunc2)
        key = "action_repeat" if "action_repeat" in info else "shield"
        assert info[key].keys() == info2[key].keys()
        if key == "shield":
            assert np.array_equal(info["shield"]["action_out"], info2["shield"]["action_out"])
        if term or trunc:
            break
