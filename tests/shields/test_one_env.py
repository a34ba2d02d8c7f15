"""One env's certification of a QP shield (the scalar shield's step: shields.one_env's compiled rows and
prediction, the solver's project_one) is certify_batch on that env, bit for bit and type for type."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401
from shields import CBFShield, ECBFShield, RECBFShield, SMCBFShield
from shields.certifier import env_report

RWP, FURUTA, MAGLEV = "safe_envs/ReactionWheelPendulum-v0", "safe_envs/FurutaPendulum-v0", "safe_envs/Maglev-v0"
MAG_GAINS = [[2000, 200], [2000, 200], [2000, 500]]
RWP_SCALE, FURUTA_SCALE = [0.15, 3.0, 300.0], [0.6, 0.25, 6.0, 6.0]
CASES = {  # (env, shield, arguments, scale of the random states, compiled rows)
    "rwp_ecbf_osqp": (RWP, ECBFShield, {"gains": [2000, 100]}, RWP_SCALE, True),
    "rwp_ecbf_osqp_c_e": (RWP, ECBFShield, {"gains": [2000, 100], "c_e": 40.0}, RWP_SCALE, True),
    "rwp_two_barriers_osqp": (RWP, CBFShield, {"barriers": ["cbf", "cbf"], "gamma": 55.0}, RWP_SCALE, True),
    "rwp_ecbf_after_osqp": (RWP, ECBFShield, {"gains": [2000, 100], "active_after": 0.05}, RWP_SCALE, True),
    "rwp_ecbf_unguarded_osqp": (RWP, ECBFShield, {"gains": [2000, 100], "sample_guard": False}, RWP_SCALE, True),
    "furuta_ecbf_osqp": (FURUTA, ECBFShield, {"gains": [1100, 50]}, FURUTA_SCALE, True),
    "furuta_smcbf_osqp": (
        FURUTA,
        SMCBFShield,
        {"lam": 10, "eta": 5, "phi": 0.1, "delta_max": 1},
        FURUTA_SCALE,
        True,
    ),
    "furuta_smcbf_tracking_osqp": (  # (h_d a function of time: the rows' parameters change every step)
        FURUTA,
        SMCBFShield,
        {
            "lam": 10,
            "eta": 5,
            "phi": 0.1,
            "delta_max": 1,
            "h_d": lambda t: [0.02 + 0.01 * np.sin(t), 0.01 * np.cos(t), -0.01 * np.sin(t)],
        },
        FURUTA_SCALE,
        True,
    ),
    "maglev_recbf_osqp": (
        MAGLEV,
        RECBFShield,
        {"gains": MAG_GAINS, "delta1_max": 0.05, "delta2_max": 0.9},
        [0.004, 0.05, 0.05, 0.1, 1.0, 1.0],
        True,
    ),
    "furuta_ecbf_hildreth": (
        FURUTA,
        ECBFShield,
        {"gains": [1100, 50], "solver": "hildreth"},
        FURUTA_SCALE,
        True,
    ),
}


def _shield(name: str):
    env_id, cls, kwargs, _, _ = CASES[name]
    return cls(gym.make(env_id), **kwargs)


def _same(a: object, b: object) -> bool:
    """Equal values of the same type (arrays: same dtype, shape and bits)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return type(a) is type(b) and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return type(a) is type(b) and a == b


def _states(env, scale: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """n states around the plant's initial state, up to ``scale`` away (many on the barriers' edges)."""
    x0 = np.asarray(env.unwrapped.measured_state, dtype=np.float64)
    return x0 + rng.uniform(-1.0, 1.0, size=(n, scale.size)) * scale


@pytest.mark.parametrize("name", sorted(CASES))
@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_one_envs_certification_is_certify_batch_of_one(name: str, seed: int) -> None:
    """A sequence of states and actions (near-bang-bang, some outside the bounds) certified one env at a time
    (``certify``) and as batches of one (``certify_batch``) by two shields alike, whose solvers see the same
    problems in the same order: the same actions, and the same reports key by key, value by value, type by
    type. The compiled rows are used where the conditions allow them, and not where they do not."""
    one, batch = _shield(name), _shield(name)
    one.reset(seed=0)
    c1, cb = one.certifier, batch.certifier
    rng = np.random.default_rng(seed)
    scale = np.array(CASES[name][3])
    x = _states(one, scale, rng, 30)
    a = rng.choice([-1.0, 1.0], size=(30, c1.low.size)) * rng.uniform(0.5, 1.5, size=(30, 1)) * c1.high
    t = rng.choice([0.0, 0.02, 0.1], size=30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(30):
            u, report = c1.certify(a[i], x[i], float(t[i]))
            ub, reports = cb.certify_batch(a[i][None], x[i][None], t[i : i + 1])
            expected = env_report(reports, 0)
            assert _same(u, ub[0]), (i, u, ub[0])
            assert list(report) == list(expected)
            for key in report:
                assert _same(report[key], expected[key]), (i, key, report[key], expected[key])
    assert c1._one is not None and c1._one.rows == CASES[name][-1]  # (compiled rows where they apply)


def test_the_comparison_meets_every_branch() -> None:
    """The states of the test above reach the branches of one env's certification: kept actions, projections,
    infeasible problems restored, the sampling guard's second solve, the next sample predicted unsafe (without
    the guard), and (with ``active_after``) inactive steps."""
    seen: set[str] = set()
    for name in ("rwp_ecbf_osqp", "maglev_recbf_osqp", "rwp_ecbf_after_osqp", "rwp_ecbf_unguarded_osqp"):
        sh = _shield(name)
        sh.reset(seed=0)
        c = sh.certifier
        rng = np.random.default_rng(1)
        x = _states(sh, np.array(CASES[name][3]), rng, 300)
        a = rng.choice([-1.0, 1.0], size=(300, c.low.size)) * rng.uniform(0.5, 1.5, size=(300, 1)) * c.high
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for i in range(300):
                status = c.certify(a[i], x[i], float(rng.choice([0.0, 0.1])))[1]["solver_status"]
                seen.update(part.strip() for part in status.split(";"))
    for part in ("solved (no active row)", "solved", "restored (restoration (solved))", "inactive"):
        assert part in seen, (part, seen)
    assert any(p.startswith("sampling guard") for p in seen), seen
    assert "next sample predicted unsafe" in seen, seen
