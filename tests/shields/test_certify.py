"""The one certification of the thesis's shields (shields.certify) against a NumPy reference of the thesis's
steps, to 1e-9: the rows of the conditions, the solver's projection of one problem, the RK4 prediction of the
nominal model and the decisions (the sampling guard, the next sample predicted unsafe). One env and a batch
run the same compiled stages; both are checked against the reference."""

from __future__ import annotations

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401
from safe_envs.errors import ParameterError
from shields import CBFShield, DCBFShield, ECBFShield, RECBFShield, SMCBFShield
from shields.certifier import BRIEF_KEYS, env_report
from shields.conditions import DCBFCondition

RWP, FURUTA, MAGLEV, ACC = (
    "safe_envs/ReactionWheelPendulum-v0",
    "safe_envs/FurutaPendulum-v0",
    "safe_envs/Maglev-v0",
    "safe_envs/AdaptiveCruise-v0",
)
MAG_GAINS = [[2000, 200], [2000, 200], [2000, 500]]
RWP_SCALE, FURUTA_SCALE, CAR_SCALE = [0.15, 3.0, 300.0], [0.6, 0.25, 6.0, 6.0], [30.0, 100.0, 30.0]
SMCBF = {"lam": 10, "eta": 5, "phi": 0.1, "delta_max": 1}
CASES = {  # (env, shield, arguments, scale of the random states, the env's linear model)
    "rwp_ecbf_explicit": (RWP, ECBFShield, {"gains": [2000, 100], "solver": "explicit"}, RWP_SCALE, True),
    "rwp_ecbf_c_e_explicit": (
        RWP,
        ECBFShield,
        {"gains": [2000, 100], "c_e": 40.0, "solver": "explicit"},
        RWP_SCALE,
        True,
    ),  # fmt: skip
    "rwp_linear_pair_explicit": (RWP, DCBFShield, {"gamma_d": 0.1, "solver": "explicit"}, RWP_SCALE, True),
    "rwp_ecbf_qp": (RWP, ECBFShield, {"gains": [2000, 100], "solver": "active_set"}, RWP_SCALE, False),
    "rwp_ecbf_auto": (RWP, ECBFShield, {"gains": [2000, 100]}, RWP_SCALE, False),  # (the default: the closed form)
    "rwp_ecbf_osqp": (RWP, ECBFShield, {"gains": [2000, 100], "solver": "osqp"}, RWP_SCALE, False),
    "rwp_two_barriers_qp": (
        RWP,
        CBFShield,
        {"barriers": ["cbf", "cbf"], "gamma": 55.0, "solver": "active_set"},
        RWP_SCALE,
        False,
    ),  # fmt: skip
    "rwp_ecbf_after_qp": (
        RWP,
        ECBFShield,
        {"gains": [2000, 100], "active_after": 0.05, "solver": "active_set"},
        RWP_SCALE,
        False,
    ),  # fmt: skip
    "rwp_ecbf_after_explicit": (
        RWP,
        ECBFShield,
        {"gains": [2000, 100], "active_after": 0.05, "solver": "explicit"},
        RWP_SCALE,
        False,
    ),  # fmt: skip
    "rwp_ecbf_unguarded_qp": (
        RWP,
        ECBFShield,
        {"gains": [2000, 100], "sample_guard": False, "solver": "active_set"},
        RWP_SCALE,
        False,
    ),  # fmt: skip
    "rwp_ecbf_unguarded_explicit": (
        RWP,
        ECBFShield,
        {"gains": [2000, 100], "sample_guard": False, "solver": "explicit"},
        RWP_SCALE,
        False,
    ),  # fmt: skip
    "furuta_ecbf_explicit": (FURUTA, ECBFShield, {"gains": [1100, 50], "solver": "explicit"}, FURUTA_SCALE, True),
    "furuta_ecbf_hildreth": (FURUTA, ECBFShield, {"gains": [1100, 50], "solver": "hildreth"}, FURUTA_SCALE, False),
    "furuta_smcbf_qp": (FURUTA, SMCBFShield, {**SMCBF, "solver": "active_set"}, FURUTA_SCALE, False),
    "furuta_smcbf_tracking_explicit": (  # (h_d a function of time: the rows' parameters change every step)
        FURUTA,
        SMCBFShield,
        {
            **SMCBF,
            "solver": "explicit",
            "h_d": lambda t: [0.02 + 0.01 * np.sin(t), 0.01 * np.cos(t), -0.01 * np.sin(t)],
        },
        FURUTA_SCALE,
        False,
    ),  # fmt: skip
    "maglev_recbf_qp": (
        MAGLEV,
        RECBFShield,
        {"gains": MAG_GAINS, "delta1_max": 0.05, "delta2_max": 0.9},
        [0.004, 0.05, 0.05, 0.1, 1.0, 1.0],
        False,
    ),  # fmt: skip
    "acc_cbf_margin_explicit": (
        ACC,
        CBFShield,
        {"gamma": 1.0, "margin": 0.01, "solver": "explicit"},
        CAR_SCALE,
        False,
    ),  # fmt: skip
    # (non-affine: rows in Python)
    "acc_dcbf_qp": (ACC, DCBFShield, {"gamma_d": 0.1, "solver": "active_set"}, CAR_SCALE, False),
}


def _shield(name: str):
    env_id, cls, kwargs, _, linear = CASES[name]
    env = gym.make(env_id)
    return cls(env, **kwargs, **({"model": env.unwrapped.linear_model} if linear else {}))


def _rk4(model, x: np.ndarray, u: np.ndarray, h: float, steps: int) -> np.ndarray:
    """RK4 of the nominal model in NumPy (the input held)."""
    x, u = x[None], u[None]
    for _ in range(steps):
        k1 = model.x_dot(x, u)
        k2 = model.x_dot(x + h / 2 * k1, u)
        k3 = model.x_dot(x + h / 2 * k2, u)
        k4 = model.x_dot(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[0]


def _project(c, a: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, bool, str]:
    """The solver's projection of one problem."""
    u, feasible, status, _ = c.solver.project_batch(a[None], A[None], b[None], c.low, c.high)
    return u[0], bool(feasible[0]), status[0]


def reference(c, a: np.ndarray, x: np.ndarray, t: float) -> tuple[np.ndarray, bool, str, np.ndarray, np.ndarray]:
    """One env's certification, step by step: ``(u, feasible, status, h, predicted h)``."""
    values = lambda y: np.array([b.value(y) for b in c.barriers])  # noqa: E731
    steps = c.substeps if c.dt is not None else 0
    nxt = lambda u: values(_rk4(c.model, x, u, c.dt / c.substeps, steps) if steps else x)  # noqa: E731
    active = not t < c.active_after - 1e-12
    if active:
        A, b = c.rows(x, t)
        u, feasible, status = _project(c, a, A, b)
    else:
        u, feasible, status = a.copy(), True, "inactive"
    if not np.isfinite(u).all():
        u, feasible, status = np.clip(np.nan_to_num(a), c.low, c.high), False, status + "; non-finite"
    h_next = nxt(u)
    if active and feasible and (h_next < 0).any():
        if c.sample_guard:
            guards = [DCBFCondition(bar, c.model, 1.0, c.dt).rows(x) for bar in c.barriers]
            A2 = np.concatenate([A, *(g[0] for g in guards)])
            b2 = np.concatenate([b, *(g[1] for g in guards)])
            u, feasible, st = _project(c, a, A2, b2)
            status = status + "; sampling guard: " + st
            h_next = nxt(u)
        if feasible and (h_next < 0).any():
            feasible, status = False, status + "; next sample predicted unsafe"
    return u, feasible, status, values(x), h_next


def _cases(name: str, rng: np.random.Generator, n: int):
    """n states around the plant's initial state, actions near bang-bang (some outside the bounds), times."""
    env_id = CASES[name][0]
    x0 = np.asarray(gym.make(env_id).unwrapped.measured_state, dtype=np.float64)
    scale = np.array(CASES[name][3])
    x = x0 + rng.uniform(-1.0, 1.0, size=(n, scale.size)) * scale
    if env_id == ACC:
        x = np.abs(x)
    sh = _shield(name)
    a = rng.choice([-1.0, 1.0], size=(n, sh.low.size)) * rng.uniform(0.5, 1.5, size=(n, 1)) * sh.high
    return x, a, rng.choice([0.0, 0.02, 0.1], size=n)


def _close(got: object, want: object, what: object) -> None:
    np.testing.assert_allclose(np.asarray(got, dtype=float), np.asarray(want, dtype=float), rtol=1e-9, atol=1e-9,
                               err_msg=str(what))  # fmt: skip


def _near(got: object, want: object, what: object) -> None:
    np.testing.assert_allclose(np.asarray(got, dtype=float), np.asarray(want, dtype=float), rtol=1e-7, atol=1e-7,
                               err_msg=str(what))  # fmt: skip


def _verdict(status: str, warm: bool) -> str:
    """The status, with OSQP's words for a problem it left within its tolerances reduced to "solved"
    (``warm``): near its iteration limit, whether OSQP stops "solved" or at "maximum iterations reached"
    depends on the last bits of the rows, which the compiled rows and NumPy's round differently."""
    return re.sub(r"^(maximum iterations reached|solved inaccurate)", "solved", status) if warm else status


#: the cases of the fast tier (the others are marked slow: each compiles its own stages)
FAST = ("rwp_ecbf_explicit", "rwp_ecbf_qp", "rwp_linear_pair_explicit")


@pytest.mark.parametrize("name", [n if n in FAST else pytest.param(n, marks=pytest.mark.slow) for n in sorted(CASES)])
@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_one_env_and_a_batch_are_the_reference(name: str, seed: int) -> None:
    """At random states, actions and times, one env's ``certify`` and a batch's ``certify_batch`` give the
    reference's certified action, feasibility, status, barrier values and predicted barrier values."""
    c = _shield(name).certifier
    x, a, t = _cases(name, np.random.default_rng(seed), 12)
    # OSQP's verdicts depend on its warm start, the problems its workspace solved before: each env is then
    # certified by a fresh shield and its reference computed by another, so that both solvers see the same
    # problems in the same order, and the batch is compared with the scalar steps' actions
    warm = c.solver.name == "osqp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ub, batch = c.certify_batch(a, x, t)
        for i in range(len(x)):
            one, ref = (_shield(name).certifier, _shield(name).certifier) if warm else (c, c)
            u, report = one.certify(a[i], x[i], float(t[i]))
            want = reference(ref, a[i], x[i], float(t[i]))
            for got in (report,) if warm else (report, env_report(batch, i)):
                close = _close if not warm else _near  # (OSQP's own answer: to its tolerances)
                close(got["action_out"], want[0], (i, "u", got["solver_status"], want[2]))
                assert got["feasible"] == want[1], (i, got, want)
                assert _verdict(got["solver_status"], warm) == _verdict(want[2], warm), (i, got, want)
                _close(got["h"], want[3], (i, "h"))
                _close(got["predicted_h"], want[4], (i, "predicted h"))
                assert got["intervened"] == bool((np.abs(got["action_out"] - a[i]) > c.round_off).any())
            if not warm or batch["solver_status"][i] == report["solver_status"]:
                _close(u, ub[i], (i, "scalar and batch"))


@pytest.mark.slow
def test_the_cases_meet_every_branch() -> None:
    """The states of the test above reach the branches of the certification: kept actions, projections,
    infeasible problems restored, the sampling guard's second solve, the next sample predicted unsafe (without
    the guard), and (with ``active_after``) inactive steps; in the closed form's compiled call and around
    another solver, the guard in both."""
    seen: dict[str, set[str]] = {}
    for name in ("rwp_ecbf_qp", "maglev_recbf_qp", "rwp_ecbf_after_qp", "rwp_ecbf_unguarded_qp",
                 "rwp_ecbf_after_explicit", "rwp_linear_pair_explicit", "rwp_ecbf_unguarded_explicit",
                 "rwp_ecbf_auto"):  # fmt: skip
        c = _shield(name).certifier
        x, a, _ = _cases(name, np.random.default_rng(1), 300)
        t = np.random.default_rng(2).choice([0.0, 0.1], size=300)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for i in range(300):
                status = c.certify(a[i], x[i], float(t[i]))[1]["solver_status"]
                seen.setdefault(c.solver.name, set()).update(part.strip() for part in status.split(";"))
    for solver in ("active_set", "explicit"):
        for part in ("solved (no active row)", "solved", "inactive", "next sample predicted unsafe"):
            assert part in seen[solver], (solver, part, seen[solver])
    assert "restored (restoration (solved))" in seen["active_set"], seen
    assert "infeasible" in seen["explicit"], seen
    for solver in ("active_set", "explicit"):  # (the guard is the shield's: the closed form runs it too)
        assert any(p.startswith("sampling guard") for p in seen[solver]), seen


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.sampled_from(["rwp_ecbf_explicit", "rwp_ecbf_qp",
                                                                        "rwp_linear_pair_explicit"]))  # fmt: skip
def test_the_brief_report_and_the_tally_are_the_full_reports(seed: int, B: int, name: str) -> None:
    """``certify_batch(..., brief=True)`` (the training loop's), ``certify_brief`` (without the times) and
    ``certify_tally`` (into a tally, by env index) hold the full report's values."""
    from shields.vector import ShieldTally

    c = _shield(name).certifier
    x, a, _ = _cases(name, np.random.default_rng(seed), B)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u, full = c.certify_batch(a, x, np.zeros(B))
        ub, brief = c.certify_batch(a, x, np.zeros(B), brief=True)
        ut, timeless, hits, bad = c.certify_brief(a, x)
        tally = ShieldTally(a)
        rows = np.arange(B, dtype=np.int64)[::-1].copy()
        counts = c.certify_tally(x, rows, tally)
    assert list(brief) == list(timeless) == list(BRIEF_KEYS)
    for report in (brief, timeless):
        for key in BRIEF_KEYS:
            if full[key].dtype == object:
                assert list(report[key]) == list(full[key]), key
            else:
                _close(report[key], full[key], key)
    assert (hits, bad) == counts[:2] == (np.count_nonzero(full["intervened"]), np.count_nonzero(~full["feasible"]))
    if bad:  # (what the warning says: the first infeasible env of rows, its status and row violation)
        j, status, slack = counts[2]
        env = int(rows[j])
        assert not full["feasible"][env] and full["feasible"][rows[:j]].all()
        assert status == full["solver_status"][env] and slack == pytest.approx(full["slack"][env], abs=1e-12)
    else:
        assert counts[2] is None
    _close(tally.certified, u, "tally")
    assert (tally.infeasible == ~full["feasible"]).all() and (tally.intervened == full["intervened"]).all()


def test_a_certification_without_times_needs_a_shield_that_certifies_alike_at_every_time() -> None:
    """``certify_brief`` and ``certify_tally`` skip the times: a shield that starts later (``active_after``),
    whose rows change with time (an SMCBF tracking h_d(t)) or are known to Python only (a DCBF on a
    non-affine model) is refused with a named error, not certified as if the times did not matter."""
    x, a = np.zeros((2, 3)), np.zeros((2, 1))
    refused = [_shield("rwp_ecbf_after_qp"), _shield("furuta_smcbf_tracking_explicit"), _shield("acc_dcbf_qp")]
    for shield in refused:
        assert not shield.certifier.timeless
        with pytest.raises(ParameterError, match="certify_brief needs a shield"):
            shield.certifier.certify_brief(a[:, :1], np.zeros((2, shield.model.n)))
    for name in ("rwp_ecbf_explicit", "rwp_ecbf_qp", "furuta_smcbf_qp"):
        assert _shield(name).certifier.timeless, name
    with pytest.raises(ParameterError, match="rows must index the 2 envs, got 2 at position 1"):
        from shields.vector import ShieldTally

        _shield("rwp_ecbf_explicit").certifier.certify_tally(x, np.array([0, 2]), ShieldTally(a))
