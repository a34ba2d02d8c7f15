"""The one-loop certification (shields.fused) = the separate steps it fuses, for the thesis's one-row shields."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401
from safe_envs.errors import ParameterError
from shields import CBFShield, DCBFShield, ECBFShield
from shields.certifier import BRIEF_KEYS, env_report

RWP, FURUTA, ACC = "safe_envs/ReactionWheelPendulum-v0", "safe_envs/FurutaPendulum-v0", "safe_envs/AdaptiveCruise-v0"
CASES = {  # the shields of the verify configs (linear: the env's linear model), and the scale of the random states
    "rwp_ecbf": (RWP, ECBFShield, {"barriers": "ecbf", "gains": [2000, 100]}, True, [0.1, 2.0, 300.0]),
    "rwp_ecbf_c_e": (RWP, ECBFShield, {"gains": [2000, 100], "c_e": 40.0}, True, [0.1, 2.0, 300.0]),
    "furuta_ecbf": (FURUTA, ECBFShield, {"gains": [1100, 50]}, True, [0.5, 0.2, 5.0, 5.0]),
    "acc_cbf_margin": (ACC, CBFShield, {"gamma": 1.0, "margin": 0.01}, False, [30.0, 100.0, 30.0]),
    "cruise_delay_dcbf": ("safe_envs/CruiseDelay-v0", DCBFShield, {"gamma_d": 0.1}, False, [30.0, 100.0, 30.0]),
}


def _shield(name: str):
    env_id, cls, kwargs, linear, _ = CASES[name]
    env = gym.make(env_id)
    model = {"model": env.unwrapped.linear_model} if linear else {}
    return cls(env, solver="explicit", **kwargs, **model)


@pytest.fixture(scope="module", params=sorted(CASES))
def pair(request):
    fused, separate, scale = _shield(request.param), _shield(request.param), CASES[request.param][-1]
    separate.certifier.fused = None  # the separate steps: rows, explicit projection, RK4 prediction, barrier values
    assert fused.certifier.fused is not None
    return fused, separate, np.array(scale)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40))
def test_fused_certification_is_the_separate_steps(pair, seed: int, B: int) -> None:
    fused, separate, scale = pair
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(B, scale.size)) * scale
    if fused.model.states[0].name == "v_h":  # the cars: speeds and gaps are positive
        x = np.abs(x)
    a = rng.uniform(fused.low, fused.high, size=(B, 1)) * rng.choice([0.5, 1.0, 3.0])
    a = np.clip(a, 2 * fused.low, 2 * fused.high)
    t = np.zeros(B)
    u1, r1 = fused.certify_batch(a, x, t)
    u2, r2 = separate.certify_batch(a, x, t)
    np.testing.assert_allclose(u1, u2, rtol=1e-12, atol=1e-12)
    for key in ("h", "predicted_h", "slack", "correction_norm"):
        np.testing.assert_allclose(r1[key], r2[key], rtol=1e-12, atol=1e-12, err_msg=key)
    for key in ("feasible", "intervened", "solver_status"):
        np.testing.assert_array_equal(r1[key], r2[key], err_msg=key)
    assert r1["intervened"].any() or B < 5 or np.all(a[:, 0] == u1[:, 0])


def _same(a: object, b: object) -> bool:
    """Equal values of the same type (arrays: same dtype, shape and bits)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return type(a) is type(b) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    return type(a) is type(b) and a == b


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_the_scalar_fused_report_is_the_batch_report_of_one_env(pair, seed: int) -> None:
    """``certify`` builds its report from the compiled loop's outputs directly: the same keys, values and
    types as ``env_report`` of ``certify_batch`` on one env."""
    fused, _, scale = pair
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=scale.size) * scale
    if fused.model.states[0].name == "v_h":
        x = np.abs(x)
    a = np.clip(rng.uniform(fused.low, fused.high) * rng.choice([0.5, 1.0, 3.0]), 2 * fused.low, 2 * fused.high)
    u, report = fused.certify(a, x, 0.0)
    ub, batch = fused.certify_batch(a[None], x[None], np.zeros(1))
    expected = env_report(batch, 0)
    assert _same(u, ub[0])
    assert list(report) == list(expected)
    for key in report:
        assert _same(report[key], expected[key]), (key, report[key], expected[key])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40))
def test_the_brief_report_is_the_full_reports_keys(pair, seed: int, B: int) -> None:
    """``certify_batch(..., brief=True)`` (the native training loop's) builds :data:`BRIEF_KEYS` from the
    compiled loop's outputs directly, and the separate steps select them from the full report: both are the
    full report's values bit for bit, with their dtypes."""
    fused, separate, scale = pair
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(B, scale.size)) * scale
    if fused.model.states[0].name == "v_h":
        x = np.abs(x)
    a = np.clip(
        rng.uniform(fused.low, fused.high, size=(B, 1)) * rng.choice([0.5, 1.0, 3.0]), 2 * fused.low, 2 * fused.high
    )
    for shield in (fused, separate):
        u, full = shield.certify_batch(a, x, np.zeros(B))
        ub, brief = shield.certify_batch(a, x, np.zeros(B), brief=True)
        assert _same(u, ub) and list(brief) == list(BRIEF_KEYS)
        for key in BRIEF_KEYS:
            assert _same(brief[key], full[key]), key
    # the vector shield's call, without the times: the same report as the fused loop's with them
    ub, brief = fused.certify_batch(a, x, np.zeros(B), brief=True)
    ut, timeless, hits, bad = fused.certifier.certify_brief(a, x)
    assert _same(ut, ub) and list(timeless) == list(BRIEF_KEYS)
    for key in BRIEF_KEYS:
        assert _same(timeless[key], brief[key]), key
    assert (hits, bad) == (np.count_nonzero(brief["intervened"]), np.count_nonzero(~brief["feasible"]))
    assert type(hits) is int and type(bad) is int


def test_a_brief_report_without_times_needs_a_shield_that_acts_at_every_time() -> None:
    """``certify_brief`` skips the times: a shield that starts later (``active_after``) or has no compiled loop
    is refused with a named error, not certified as if it were on."""
    env = gym.make(RWP)
    x, a = np.zeros((2, 3)), np.zeros((2, 1))
    later = ECBFShield(env, gains=[2000, 100], solver="explicit", active_after=0.5)
    osqp = ECBFShield(gym.make(RWP), gains=[2000, 100], solver="osqp")
    for shield in (later, osqp):
        assert not shield.certifier.timeless
        with pytest.raises(ParameterError, match="certify_brief needs a shield"):
            shield.certifier.certify_brief(a, x)
    assert ECBFShield(gym.make(RWP), gains=[2000, 100], solver="explicit").certifier.timeless
