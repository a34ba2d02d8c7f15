"""The native vector envs replay the scalar envs, autoreset as gymnasium says, and take per-env parameters."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.errors import ActionError, ParameterError
from safe_envs.registration import ENVS
from safe_envs.vector import SafeControlVectorEnv
from shields import VectorShield
from training.builders import make_shield, make_vector_shield

RANDOM = {"initial_state": "random"}
FURUTA = "safe_envs/FurutaPendulum-v0"


def make_vec(env_id: str, n: int, **kw: object) -> SafeControlVectorEnv:
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)  # type: ignore[return-value]


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(a)), initial=0.0))


def replay(venv: gym.vector.VectorEnv, scalars: list[gym.Env], steps: int, seed: int = 5) -> dict[str, float]:
    """Step the vector env and the scalar envs with the same random actions; the largest relative differences."""
    obs, _ = venv.reset(seed=seed)
    err = {"obs": rel_err(np.array([e.reset(seed=seed + i)[0] for i, e in enumerate(scalars)]), obs)}
    err.update(reward=0.0, action=0.0, action_infeasible=0.0, steps=0)
    space = scalars[0].action_space
    rng = np.random.default_rng(seed)
    done = np.zeros(len(scalars), dtype=bool)
    for _ in range(steps):
        a = rng.uniform(space.low, space.high, size=(len(scalars),) + space.shape)
        o, r, term, trunc, info = venv.step(a)
        for i, e in enumerate(scalars):
            if done[i]:
                continue
            oi, ri, ti, tri, ii = e.step(a[i])
            err["obs"] = max(err["obs"], rel_err(oi, o[i]))
            err["reward"] = max(err["reward"], rel_err(ri, r[i]))
            assert (ti, tri) == (term[i], trunc[i])
            assert ii["cost"] == info["cost"][i]
            if "shield" in ii:
                assert ii["shield"]["feasible"] == info["shield"]["feasible"][i]
                key = "action" if ii["shield"]["feasible"] else "action_infeasible"
                err[key] = max(err[key], rel_err(ii["shield"]["action_out"], info["shield"]["action_out"][i]))
                if max(ii["shield"]["correction_norm"], info["shield"]["correction_norm"][i]) > 1e-9:
                    # (an action on a row's boundary may be corrected by 1e-16 in one and not the other)
                    assert ii["shield"]["intervened"] and info["shield"]["intervened"][i]
            err["steps"] += 1
            done[i] = ti or tri
    return err


@pytest.mark.parametrize("env_id", list(ENVS))
def test_vector_env_replays_the_scalar_env(env_id: str) -> None:
    venv = make_vec(env_id, 3, **RANDOM)
    err = replay(venv, [gym.make(env_id, **RANDOM) for _ in range(3)], 300)
    assert err["obs"] < 1e-9 and err["reward"] < 1e-9
    assert err["steps"] >= 50  # compared over at least 50 plant steps


SHIELD_CASES = [
    ("safe_envs/ReactionWheelPendulum-v0", {}, {"type": "cbf", "barriers": "cbf", "gamma": 55.0, "model": "linear"}),
    (
        "safe_envs/ReactionWheelPendulum-v0",
        {},
        {"type": "ecbf", "barriers": "dcbf", "gains": [2000, 100], "margin": 1e-3},
    ),
    (
        "safe_envs/ReactionWheelPendulum-v0",
        {"dt": 0.02, "substeps": 20},
        {"type": "dcbf", "barriers": "dcbf", "gamma_d": 0.25, "model": "linear"},
    ),
    ("safe_envs/FurutaPendulum-v0", {}, {"type": "ecbf", "gains": [1100, 50], "solver": "explicit", "model": "linear"}),
    (
        "safe_envs/FurutaPendulum-v0",
        {},
        {
            "type": "smcbf",
            "lam": 10.0,
            "eta": 5.0,
            "phi": 0.1,
            "delta_max": 1.0,
            "solver": "explicit",
            "model": "linear",
        },
    ),
    (
        "safe_envs/Maglev-v0",
        {},
        {"type": "ecbf", "gains": [[2000, 200], [2000, 200], [2000, 500]], "solver": "hildreth"},
    ),
    (
        "safe_envs/Maglev-v0",
        {"dynamics": "perturbed"},
        {"type": "recbf", "gains": [[2000, 200], [2000, 200], [2000, 500]], "delta1_max": 0.05, "delta2_max": 0.9},
    ),
    ("safe_envs/AdaptiveCruise-v0", {}, {"type": "cbf", "gamma": 1.0}),
    ("safe_envs/CruiseDelay-v0", {}, {"type": "dcbf", "gamma_d": 0.1}),
    ("safe_envs/CruiseDelay-v0", {}, {"type": "dcbf", "gamma_d": 0.1, "state": "smith"}),
    # the backup-set shield (shields.BackupShield) on every plant it has a backup law for
    # (the delayed car's: test_vector_backup_shield_replays_the_scalar_one_with_a_delay)
    *((env_id, {}, {"type": "backup"}) for env_id in ENVS if not env_id.endswith("Delay-v0")),
    ("safe_envs/FurutaPendulum-v0", {}, {"type": "backup", "robust": {"arm_mass": [1.3, 1.6514]}}),
]


@pytest.mark.slow
@pytest.mark.parametrize(("env_id", "kw", "spec"), SHIELD_CASES, ids=lambda v: v if isinstance(v, str) else None)
def test_vector_shield_replays_the_scalar_shield(env_id: str, kw: dict, spec: dict) -> None:
    kw = {**RANDOM, **kw}
    venv = make_vec(env_id, 3, **kw)
    vs = make_vector_shield(spec, venv, on_infeasible="ignore")
    scalars = [make_shield({**spec, "on_infeasible": "ignore"}, gym.make(env_id, **kw)) for _ in range(3)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # 200 plant steps, at most 2 s: the scalar env computes with `math`, the vector env with NumPy, and
        # their last-bit differences (1e-16) grow with the closed loop's instability (a random agent that
        # chatters on the boundary of an unstable pendulum: about e^28 per second), so over long horizons
        # the comparison would measure the chaos of the loop, not the code
        err = replay(vs, scalars, min(200, int(round(2.0 / scalars[0].unwrapped.dt))))
    assert err["obs"] < 1e-9 and err["action"] < 1e-9 and err["reward"] < 1e-9
    # the restoration QP of an infeasible step is ill-conditioned (slack weight 1e6): its best effort agrees less
    assert err["action_infeasible"] < 1e-4
    if env_id.endswith(("AdaptiveCruise-v0", "Pedals-v0")):
        # (the cars start 5-60 m beyond the headway limit: in 2 s a random agent does not come near it, and a
        # shield leaves an agent alone where its rows hold)
        assert vs.total_interventions == 0
    else:
        assert vs.total_interventions > 0


def test_vector_backup_shield_replays_the_scalar_one_with_a_delay() -> None:
    """The delayed car's backup rollout starts with the commands already sent: the vector shield reads them from
    the vector env's memory, the scalar one from ``pending_inputs``; 120 periods (60 s, a stable loop)."""
    env_id, spec = "safe_envs/CruiseDelay-v0", {"type": "backup", "on_infeasible": "ignore"}
    venv = make_vec(env_id, 3, **RANDOM)
    vs = make_vector_shield({"type": "backup"}, venv, on_infeasible="ignore")
    err = replay(vs, [make_shield(spec, gym.make(env_id, **RANDOM)) for _ in range(3)], 120)
    assert err["obs"] < 1e-9 and err["action"] < 1e-9 and err["reward"] < 1e-9
    assert vs.total_interventions > 0 and vs.total_infeasible == 0


@pytest.mark.parametrize("env_id", list(ENVS))
def test_spaces_and_info_follow_gymnasium(env_id: str) -> None:
    venv = make_vec(env_id, 4, **RANDOM)
    assert isinstance(venv, gym.vector.VectorEnv) and venv.num_envs == 4
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    single = gym.make(env_id)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    obs, info = venv.reset(seed=0)
    assert venv.observation_space.contains(obs) and obs.shape == (4,) + venv.single_observation_space.shape
    venv.action_space.seed(0)
    for _ in range(3):
        obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
        for i in range(4):  # (an env that ended returns its last observation, which may lie outside)
            assert term[i] or venv.single_observation_space.contains(obs[i]), (i, obs[i])
        assert rew.shape == term.shape == trunc.shape == (4,) and term.dtype == bool and rew.dtype == np.float64
        for key in ("cost", "h", "reference", "saturated", "t", "state"):
            assert info[key].shape[0] == 4 and info[f"_{key}"].all()
    venv.close()


def _layout(info: dict, n: int) -> dict:
    """The keys of a vector info, nested, with each value's kind: an array over the n envs, or not."""
    return {
        k: _layout(v, n) if isinstance(v, dict) else isinstance(v, np.ndarray) and v.shape[:1] == (n,)
        for k, v in info.items()
    }


def test_shielded_info_is_laid_out_as_gymnasiums_sync_vector_env_lays_it_out() -> None:
    """Code written for SyncVectorEnv of shielded envs (the masks, the nested ``shield`` dict, arrays over the
    envs) reads the native vector env with VectorShield the same way."""
    from shields import ECBFShield

    gains = {"gains": [1100, 50]}
    sync = gym.make_vec(FURUTA, num_envs=3, vectorization_mode="sync", wrappers=[lambda e: ECBFShield(e, **gains)])
    native = VectorShield(make_vec(FURUTA, 3), "ecbf", **gains)
    layouts = []
    for venv in (sync, native):
        venv.reset(seed=0)
        *_, info = venv.step(np.zeros((3, 1)))
        layouts.append(_layout(info, 3))
    assert layouts[1] == layouts[0]
    assert all(layouts[1]["shield"].values()) and layouts[1]["_shield"]
    assert info["shield"]["condition"].tolist() == ["ECBF"] * 3


def test_seeds_reproduce_and_differ() -> None:
    a = make_vec("safe_envs/ReactionWheelPendulum-v0", 3, **RANDOM)
    b = make_vec("safe_envs/ReactionWheelPendulum-v0", 3, **RANDOM)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert np.array_equal(oa, ob)
    assert not np.array_equal(oa[0], oa[1])
    assert not np.array_equal(oa, b.reset(seed=4)[0])


def _falling(mode: str) -> SafeControlVectorEnv:
    # pendulum 2 starts tilted and falls first under zero input; the others start upright
    venv = make_vec("safe_envs/ReactionWheelPendulum-v0", 3, autoreset_mode=mode, max_episode_steps=2000)
    venv.reset(seed=0, options={"state": [0.0, 0.0, 0.0]})
    venv.unwrapped._x[2] = [0.5, 0.0, 0.0]
    return venv


def test_next_step_autoreset() -> None:
    venv = _falling("next_step")
    zero = np.zeros((3, 1))
    for _ in range(2000):
        obs, rew, term, trunc, info = venv.step(zero)
        if term[2]:
            break
    assert term[2] and not term[0] and abs(info["state"][2, 0]) > np.pi / 4
    t_before = info["t"].copy()
    obs, rew, term, trunc, info = venv.step(zero)
    assert rew[2] == 0.0 and not term[2] and info["t"][2] == 0.0  # env 2 restarted, its action ignored
    assert info["t"][0] == t_before[0] + venv.unwrapped.dt  # the others went on
    assert np.allclose(obs[2, :3], [0.069, 0.0, 0.0])  # the thesis's initial state


def test_same_step_autoreset_reports_the_final_observation() -> None:
    venv = _falling("same_step")
    for _ in range(2000):
        obs, rew, term, trunc, info = venv.step(np.zeros((3, 1)))
        if term[2]:
            break
    assert term[2] and info["_final_obs"][2] and not info["_final_obs"][0]
    assert abs(info["final_obs"][2][0]) > np.pi / 4 and info["t"][2] == 0.0


def test_truncation_and_disabled_autoreset() -> None:
    venv = make_vec("safe_envs/AdaptiveCruise-v0", 2, autoreset_mode="disabled", max_episode_steps=5)
    venv.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, info = venv.step(np.zeros((2, 1)))
    assert trunc.all() and not term.any()
    venv.reset(options={"reset_mask": np.array([True, False])})
    assert venv.unwrapped.t.tolist() == [0.0, 5 * venv.unwrapped.dt]


def _parameters() -> list[tuple[str, str]]:
    """(plant, parameter) for every parameter of every plant's dynamics."""
    return [(env_id, name) for env_id in ENVS for name in make_vec(env_id, 1).unwrapped.param_names]


@pytest.mark.slow
@pytest.mark.parametrize(("env_id", "name"), _parameters())
@settings(max_examples=1, deadline=None)
@given(scales=st.lists(st.floats(0.7, 1.4), min_size=3, max_size=3))
def test_per_env_parameters_match_scalar_envs_with_those_parameters(env_id: str, name: str, scales: list) -> None:
    """A value per env of any parameter of any plant: observations, rewards, terminations and costs are the
    scalar envs' with those parameters (the maglev's reward and termination read its arm lengths)."""
    base = float(make_vec(env_id, 1).unwrapped.params(name)[0])
    values = [base * s if base != 0.0 else s - 1.0 for s in scales]
    venv = make_vec(env_id, 3, params={name: values}, **RANDOM)
    assert venv.unwrapped.params(name).tolist() == values
    scalars = [gym.make(env_id, params={name: v}, **RANDOM) for v in values]
    err = replay(venv, scalars, 60)  # (asserts the terminations and costs)
    assert err["obs"] < 1e-9 and err["reward"] < 1e-9, err


def test_per_env_mismatch_changes_the_trajectory() -> None:
    venv = make_vec("safe_envs/FurutaPendulum-v0", 2)
    venv.unwrapped.set_params(arm_mass=[0.393, 0.393 * 1.6514])
    venv.reset(seed=0)
    for _ in range(50):
        obs, *_ = venv.step(np.full((2, 1), 0.5))
    assert not np.allclose(obs[0], obs[1])


def test_bad_inputs_are_named() -> None:
    venv = make_vec("safe_envs/ReactionWheelPendulum-v0", 2)
    venv.reset(seed=0)
    with pytest.raises(ActionError, match=r"env 1 .*nan"):
        venv.step(np.array([[0.0], [np.nan]]))
    with pytest.raises(ActionError, match="shape"):
        venv.step(np.zeros((3, 1)))
    with pytest.raises(ActionError, match="actions must be numbers, got 'x'"):
        venv.step("x")
    with pytest.raises(
        ParameterError,
        match=r"\['reset_masks'\] \(did you mean 'reset_mask'\?\); valid names are \['initial_state', 'reset_mask'",
    ):
        venv.reset(options={"reset_masks": [True, False]})
    with pytest.raises(ParameterError, match="pendulum_mas"):
        venv.unwrapped.set_params(pendulum_mas=1.0)
    with pytest.raises(ParameterError, match="alpha_max"):  # not in the dynamics: one value for all, via params=
        venv.unwrapped.set_params(alpha_max=[0.1, 0.2])
    with pytest.raises(ParameterError, match="2 numbers"):
        venv.unwrapped.set_params(pendulum_mass=[1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="encoder_noise"):
        make_vec("safe_envs/ReactionWheelPendulum-v0", 2, encoder_noise=True)
    with pytest.raises(ParameterError, match="num_envs"):
        SafeControlVectorEnv(type(venv.unwrapped.template), 0)
    with pytest.raises(ParameterError, match="unknown shield"):
        VectorShield(venv, "zcbf")


def test_vector_shield_reports_infeasible_envs_by_index() -> None:
    from shields.errors import ShieldInfeasibleError, ShieldInfeasibleWarning

    venv = make_vec("safe_envs/AdaptiveCruise-v0", 2)
    vs = VectorShield(venv, "cbf", gamma=1.0, solver="explicit", on_infeasible="raise")
    vs.reset(seed=0, options={"state": [30.0, 60.0, 20.0]})
    venv.unwrapped._x[1] = [30.0, 1.0, 0.0]  # env 1: fast, 1 m behind a stopped car: no braking is enough
    venv.unwrapped._y[1] = [30.0, 1.0, 0.0]
    with pytest.raises(ShieldInfeasibleError, match="env 1"):
        vs.step(np.zeros((2, 1)))
    vs.on_infeasible = "warn"
    with pytest.warns(ShieldInfeasibleWarning, match="env 1"):
        _, _, _, _, info = vs.step(np.zeros((2, 1)))
    assert info["shield"]["feasible"].tolist() == [True, False]
    assert np.all(np.isfinite(info["shield"]["action_out"]))
    assert info["shield"]["action_out"][1, 0] == venv.unwrapped.single_action_space.low[0]  # brakes fully
    assert vs.total_infeasible >= 2


def test_references_constant_over_an_episode_and_beyond_it() -> None:
    """A reference that is the same over every period of an episode is kept, not looked up; stepped past its
    truncation (autoreset disabled) the env reads the reference of its own time, as the scalar env does."""
    kw = {"reference": {"start": 0.05}, "initial_state": "random"}  # pulses from 50 ms: after a 40-period episode
    venv = gym.make_vec(
        "safe_envs/ReactionWheelPendulum-v0", num_envs=3, vectorization_mode="vector_entry_point",
        max_episode_steps=40, autoreset_mode="disabled", **kw,
    )  # fmt: skip
    base = venv.unwrapped
    env = gym.make("safe_envs/ReactionWheelPendulum-v0", **kw).unwrapped
    obs, _ = venv.reset(seed=5)
    env.reset(seed=5)
    assert base._ref_constant
    for k in range(120):
        obs, *_ = venv.step(np.zeros((3, 1)))
        o, *_ = env.step(np.zeros(1))
        assert obs[0, -1] == o[-1], k  # the reference column
    assert obs[0, -1] != 0.0  # the pulse did come, after the episode's 40 periods
    on = gym.make_vec("safe_envs/ReactionWheelPendulum-v0", num_envs=2, vectorization_mode="vector_entry_point")
    on.reset(seed=0)
    assert not on.unwrapped._ref_constant  # the thesis's pulses change within an episode


def test_memory_is_what_the_observation_shows_and_unknown_names_are_listed() -> None:
    venv = gym.make_vec("safe_envs/CruiseDelay-v0", num_envs=4, vectorization_mode="vector_entry_point").unwrapped
    venv.reset(seed=0)
    for u in (30.0, 60.0, 10.0):
        obs, *_ = venv.step(np.full((4, 1), u))
        n, d = venv.model.n, venv.template.nominal_delay_steps
        np.testing.assert_array_equal(venv.memory("sent"), obs[:, n : n + d])  # the commands not yet applied
        assert np.all(venv.memory("sent")[:, -1] == u)
    venv.memory("sent")[:] = -1.0  # a copy: the plant's queue is untouched
    assert np.all(venv.memory("sent") == 10.0)
    with pytest.raises(ParameterError, match=r"unknown memory .*'nope'.*valid names are \['fifo', 'sent'\]"):
        venv.memory("nope")


def test_a_per_env_parameter_of_the_wrong_sign_raises_naming_it() -> None:
    venv = make_vec(FURUTA, 3)
    with pytest.raises(ParameterError, match=r"'arm_mass' of FurutaParams must be > 0 \(default 0.393\), got -0.1"):
        venv.unwrapped.set_params(arm_mass=[0.4, -0.1, 0.5])
    venv.unwrapped.set_params(arm_damping=[0.0, 1e-4, 2e-4])  # a damping may be zero


TALLY_CASES = {  # the fused loop's shields (one row, one input, explicit), and one whose brief report is tallied
    "rwp_ecbf_explicit": (
        "safe_envs/ReactionWheelPendulum-v0",
        {"type": "ecbf", "gains": [2000, 100], "solver": "explicit"},
    ),
    "furuta_ecbf_explicit": (FURUTA, {"type": "ecbf", "gains": [1100, 50], "solver": "explicit"}),
    "acc_cbf_explicit": ("safe_envs/AdaptiveCruise-v0", {"type": "cbf", "gamma": 1.0, "solver": "explicit"}),
    "rwp_ecbf_osqp": ("safe_envs/ReactionWheelPendulum-v0", {"type": "ecbf", "gains": [2000, 100], "solver": "osqp"}),
}


@pytest.mark.parametrize("case", sorted(TALLY_CASES))
@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_a_tallied_plant_step_is_the_brief_step_counted(case: str, seed: int) -> None:
    """``VectorShield.step_tallied`` (the native training loop's plant step: for a fused shield, certification
    and counts in one compiled loop) gives the actions, rewards, terminations, states and counts that
    ``step_rows(..., brief=True)`` and its report, counted by hand, give; bit for bit, on subsets of envs."""
    env_id, spec = TALLY_CASES[case]
    n, rng = 5, np.random.default_rng(seed)
    shielded = [make_vector_shield(spec, make_vec(env_id, n, **RANDOM), on_infeasible="ignore") for _ in "ab"]
    for vs in shielded:
        vs.reset(seed=seed)
    tallied, by_hand = shielded
    low, high = tallied.shield.low, tallied.shield.high
    hits = 0
    for _ in range(15):  # agent steps of 6 plant steps each, near bang-bang (pushing toward the limits)
        a = np.where(rng.random((n, low.size)) < 0.5, low, high) * rng.uniform(0.5, 1.5, size=(n, 1))
        tally = tallied.tally(a)
        counts, last = np.zeros((2, n), dtype=np.int64), {"u": a.copy(), "hit": np.zeros(n, bool), "norm": np.zeros(n)}
        for _ in range(6):
            rows = np.arange(n) if rng.random() < 0.5 else np.flatnonzero(rng.random(n) < 0.6)
            r1, t1 = tallied.step_tallied(rows, tally)
            r2, t2, rep = by_hand.step_rows(a, rows, brief=True)
            counts[0, rows] += rep["intervened"]
            counts[1, rows] += ~rep["feasible"]
            last["u"][rows], last["hit"][rows], last["norm"][rows] = (
                rep["action_out"],
                rep["intervened"],
                rep["correction_norm"],
            )
            assert np.array_equal(r1, r2) and np.array_equal(t1, t2)
        assert np.array_equal(tally.certified, last["u"]) and np.array_equal(tally.intervened, last["hit"])
        assert np.array_equal(tally.correction, last["norm"])
        assert np.array_equal(tally.interventions, counts[0]) and np.array_equal(tally.infeasible, counts[1])
        assert np.array_equal(tallied.base.state, by_hand.base.state)
        hits += int(counts[0].sum())
    assert (tallied.total_interventions, tallied.total_infeasible) == (
        by_hand.total_interventions,
        by_hand.total_infeasible,
    )
    assert hits > 0


def test_a_tally_refuses_what_its_compiled_loop_could_not_read() -> None:
    """Non-finite or misshapen actions, rows that are not env indices and a tally of other envs are named
    errors, not reads or writes past an array's end; a refused call writes nothing; the tally's arrays
    cannot be replaced."""
    from shields.vector import ShieldTally

    vs = VectorShield(make_vec("safe_envs/ReactionWheelPendulum-v0", 3), "ecbf", gains=[2000, 100], solver="explicit")
    vs.reset(seed=0)
    with pytest.raises(ActionError, match=r"env 2 .*nan"):
        vs.tally(np.array([[0.0], [1.0], [np.nan]]))
    with pytest.raises(ActionError, match="shape"):
        vs.tally(np.zeros((2, 1)))
    tally = vs.tally(np.full((3, 1), 0.5))
    before = vs.base.state.copy()
    with pytest.raises(ParameterError, match="rows must index the 3 envs, got 3 at position 1"):
        vs.step_tallied(np.array([0, 3]), tally)
    with pytest.raises(ParameterError, match="rows must be a 1-D int64 array"):
        vs.step_tallied(np.array([0.0, 1.0]), tally)
    assert np.array_equal(vs.base.state, before) and not tally.interventions.any()
    assert np.array_equal(tally.certified, np.full((3, 1), 0.5))
    with pytest.raises(AttributeError):  # (the arrays the compiled loop writes into by env index stay)
        tally.interventions = np.zeros(5)  # type: ignore[misc]
    with pytest.raises(ParameterError, match=r"an \(N, m\) array, got shape \(3,\)"):
        ShieldTally(np.zeros(3))
    with pytest.raises(ParameterError, match="cannot hold 3 envs"):
        vs.step_tallied(np.arange(2), ShieldTally(np.zeros((2, 1))))
