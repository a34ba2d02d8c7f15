"""Hostile input to every shield: states of every wrong shape, actions of any size and of wrong types.

Never a crash, never a non-finite action, always inside the bounds; ``feasible`` only when the rows hold;
the solvers agree on the problems they share. Fixed examples (``derandomize``), so CI sees the same ones.
"""

from __future__ import annotations

import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.errors import ActionError, ParameterError
from shields import BackupShield, VectorShield
from tests.shields.test_backup import wide_state
from training.builders import make_shield, make_vector_shield

VERIFY = __import__("pathlib").Path(__file__).resolve().parents[2] / "configs" / "verify"
#: every shield of the verify configs under nominal dynamics: (config, env id, shield spec)
CASES = []
for _path in sorted(VERIFY.glob("*.yaml")):
    _cfg = yaml.safe_load(_path.read_text())
    if not _cfg.get("mismatch"):
        CASES.append((_path.stem, _cfg["env"]["id"], _cfg["shield"]))
FUZZ = settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@functools.cache
def shield(name: str) -> gym.Env:
    _, env_id, spec = next(c for c in CASES if c[0] == name)
    return make_shield({**spec, "on_infeasible": "ignore"}, gym.make(env_id, initial_state="random"))


def model_n(sh: gym.Env) -> int:
    return int(sh.model.n)


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_states_of_every_wrong_shape_raise_a_named_error(name: str) -> None:
    sh = shield(name)
    n, m = model_n(sh), sh.action_space.shape[0]
    a = np.zeros(m)
    for bad in (
        np.zeros(n - 1),
        np.zeros(n + 1),
        np.zeros((1, n)),
        np.zeros((2, n)),
        np.zeros(0),
        0.0,
        [[0.0] * n, [0.0]],
    ):
        with pytest.raises(ParameterError, match="state|shape"):
            sh.certify(a, bad, 0.0)
    for bad in (np.zeros((3, n - 1)), np.zeros((3, n + 1)), np.zeros(n), np.zeros((3, n, 1))):
        with pytest.raises(ParameterError, match="state|shape"):
            sh.certify_batch(np.zeros((3, m)), bad, np.zeros(3))
    short = {**_kwargs(name), "state_fn": lambda e: np.zeros(n - 1)}  # a state_fn that returns too few entries
    env = type(sh)(gym.make(sh.unwrapped.spec.id), **short)
    env.reset(seed=0)
    with pytest.raises(ParameterError, match="state|shape"):
        env.step(a)


def _kwargs(name: str) -> dict:
    from training.builders import shield_kwargs

    _, env_id, spec = next(c for c in CASES if c[0] == name)
    kw = dict(spec)
    kw.pop("type")
    return shield_kwargs(kw, gym.make(env_id))


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_actions_of_the_wrong_type_raise_a_named_error(name: str) -> None:
    sh = shield(name)
    sh.reset(seed=0)
    x = np.asarray(sh.state_fn(sh.env), dtype=float)
    m = sh.action_space.shape[0]
    for bad in ("0.5", True, 1 + 2j, None, [np.nan] * m, [np.inf] * m, [0.0] * (m + 1), object()):
        with pytest.raises(ActionError):
            sh.certify(bad if not isinstance(bad, list) else np.array(bad), x, 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", [c[0] for c in CASES])
@FUZZ
@given(
    u01=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    a=st.lists(st.floats(-1e300, 1e300, allow_nan=False), min_size=3, max_size=3),
)
def test_any_finite_action_gives_a_finite_bounded_action_feasible_only_when_the_rows_hold(
    name: str, u01: list[float], a: list[float]
) -> None:
    sh = shield(name)
    env_id = sh.unwrapped.spec.id
    x = wide_state(env_id, np.array(u01))[: model_n(sh)]
    m = sh.action_space.shape[0]
    act = np.array(a[:m])
    kw = {}
    if isinstance(sh, BackupShield) and sh.pending_fn is not None:
        kw["pending"] = np.zeros((1, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u, report = sh.certify(act, x, 10.0, **kw)
    lo, hi = sh.action_space.low, sh.action_space.high
    assert np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi), (act, u)
    assert np.isfinite(report["correction_norm"])
    if report["feasible"] and not isinstance(sh, BackupShield):
        A, b = sh.rows(x[None], np.array([10.0]))
        scale = np.maximum(np.abs(A[0]) @ np.maximum(np.abs(lo), np.abs(hi)), np.abs(b[0])) + 1.0
        assert np.all(A[0] @ u - b[0] >= -1e-6 * scale), (A[0] @ u - b[0], scale)
    if isinstance(sh, BackupShield) and report["feasible"]:
        ok, _ = sh.check(x[None], u[None], None if not kw else kw["pending"][None].reshape(1, -1, m), strict=False)
        assert ok[0]


SOLVER_CASES = [c for c in CASES if c[2]["type"] != "backup"]


@pytest.mark.slow
@pytest.mark.parametrize("name", [c[0] for c in SOLVER_CASES])
@FUZZ
@given(
    u01=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    a=st.lists(st.floats(-1e300, 1e300, allow_nan=False), min_size=3, max_size=3),
)
def test_the_solvers_agree_on_any_action(name: str, u01: list[float], a: list[float]) -> None:
    _, env_id, spec = next(c for c in SOLVER_CASES if c[0] == name)
    solvers = ["osqp", "hildreth"] + (["explicit"] if spec.get("solver") == "explicit" else [])
    x = wide_state(env_id, np.array(u01))
    shields = [_solver_shield(name, s) for s in solvers]
    x = x[: model_n(shields[0])]
    m = shields[0].action_space.shape[0]
    span = shields[0].action_space.high - shields[0].action_space.low
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outs = [s.certify(np.array(a[:m]), x, 10.0) for s in shields]
    for (u, r), s in zip(outs[1:], solvers[1:]):
        assert r["feasible"] == outs[0][1]["feasible"], s
        np.testing.assert_allclose(u / span, outs[0][0] / span, atol=1e-9, err_msg=s)  # (scaled: the bounds' width)


@functools.cache
def _solver_shield(name: str, solver: str) -> gym.Env:
    _, env_id, spec = next(c for c in SOLVER_CASES if c[0] == name)
    spec = {**spec, "solver": solver, "sample_guard": False, "on_infeasible": "ignore"}  # (the same rows for all)
    return make_shield(spec, gym.make(env_id, initial_state="random"))


@pytest.mark.slow
@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_the_vector_shield_takes_huge_actions_as_the_scalar_one(name: str) -> None:
    _, env_id, spec = next(c for c in CASES if c[0] == name)
    venv = gym.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point", initial_state="random")
    vs = make_vector_shield(spec, venv, on_infeasible="ignore")
    vs.reset(seed=3)
    m = venv.single_action_space.shape[0]
    acts = np.array([[1e300] * m, [-1e300] * m, [1e13] * m, [-1e10] * m])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u, report = vs.certify(acts)
        again, _ = vs.certify(np.clip(acts, venv.single_action_space.low, venv.single_action_space.high))
    assert (
        np.all(np.isfinite(u))
        and np.all(u >= venv.single_action_space.low)
        and np.all(u <= venv.single_action_space.high)
    )
    np.testing.assert_allclose(u, again, rtol=0, atol=1e-12)  # only the clipped action matters
    assert isinstance(vs, VectorShield) and np.all(np.isfinite(report["correction_norm"]))


@pytest.mark.parametrize("alpha", [1e-7, 1e-9, 1e-12, 0.0])
def test_degenerate_rows_get_the_closed_forms_least_violation_action_from_every_solver(alpha: float) -> None:
    """The quadratic barrier (6.15) near alpha = 0: L_g L_f h ~ 1e-10 and the state infeasible; osqp and
    Hildreth stopped 3e-4 short of the bound the closed form returns."""
    x = np.array([alpha, 8.0, 0.0])
    outs = []
    for solver in ("explicit", "osqp", "hildreth"):
        spec = {"type": "ecbf", "barriers": "ecbf", "gains": [2000, 100], "solver": solver, "sample_guard": False}
        sh = make_shield({**spec, "on_infeasible": "ignore"}, gym.make("safe_envs/ReactionWheelPendulum-v0"))
        u, report = sh.certify([0.3], x, 10.0)
        outs.append((float(u[0]), report["feasible"]))
    assert not any(f for _, f in outs)
    assert max(u for u, _ in outs) - min(u for u, _ in outs) <= 1e-9 * 2.0  # (the bounds' width)


@pytest.mark.parametrize("solver", ["explicit", "osqp", "hildreth"])
def test_a_row_that_requires_u_at_most_zero_at_h_zero_gets_exactly_zero(solver: str) -> None:
    """ACC at [0, 0, 0] (h = 0, at rest): the row is u <= 0; the scaled coordinates gave 4.4e-16 and then a
    false infeasibility."""
    sh = make_shield({"type": "cbf", "gamma": 1.0, "solver": solver, "sample_guard": False, "on_infeasible": "ignore"},
                     gym.make("safe_envs/AdaptiveCruise-v0"))  # fmt: skip
    for a in (1.0, 3.0, 4.9):
        u, report = sh.certify([a], [0.0, 0.0, 0.0], 0.0)
        assert u[0] == 0.0 and report["feasible"], (a, u, report["solver_status"])


def test_numpy_scalars_are_numbers_and_wrong_kinds_are_named_errors() -> None:
    """np.float32 dt and np.int64 substeps were refused while np.float64 passed; gains=5 and barriers=42 gave
    bare TypeErrors; sample_guard="no" became True."""
    env = gym.make("safe_envs/ReactionWheelPendulum-v0", dt=np.float32(0.002), substeps=np.int64(2))
    assert env.unwrapped.substeps == 2 and isinstance(env.unwrapped.dt, float)
    from shields import DCBFShield, ECBFShield

    DCBFShield(
        gym.make("safe_envs/ReactionWheelPendulum-v0", dt=0.02, substeps=20), barriers="dcbf", gamma_d=np.float32(0.25)
    )
    base = gym.make("safe_envs/ReactionWheelPendulum-v0")
    for kw, words in (
        ({"gains": 5}, "gains must be a list"),
        ({"gains": [2000, 100], "barriers": 42}, "barriers must be"),
        ({"gains": [2000, 100], "sample_guard": "no"}, "sample_guard must be true or false"),
    ):
        with pytest.raises(ParameterError, match=words):
            ECBFShield(base, **kw)
    with pytest.raises(ParameterError, match="substeps"):
        gym.make("safe_envs/ReactionWheelPendulum-v0", substeps=True)
