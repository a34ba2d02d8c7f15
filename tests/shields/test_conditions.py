"""Conditions: rows against hand formulas, bad parameters, HOCBF equivalence, robustness of RECBF."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs import Barrier, ControlAffineModel, ParameterError, RelativeDegreeError
from safe_envs.model import zoh
from safe_envs.reaction_wheel import ReactionWheelParams, reaction_wheel_barriers, reaction_wheel_model
from shields import (
    CBFCondition,
    DCBFCondition,
    ECBFCondition,
    RECBFCondition,
    SMCBFCondition,
    hocbf_gains,
)

x, v, u = sp.symbols("x v u")
DI = ControlAffineModel.from_sympy([x, v], [u], [v, 0], [[0], [1]], name="double integrator")
WALL = Barrier(1 - x, [x, v], name="wall")  # relative degree 2: h = 1 - x, h' = -v, h'' = -u
SPEED = Barrier(2 - v, [x, v], name="speed")  # relative degree 1

finite = st.floats(-3, 3, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(finite, finite)
def test_cbf_and_ecbf_rows_match_hand_formulas(px: float, pv: float) -> None:
    s = np.array([px, pv])
    A, b = CBFCondition(SPEED, DI, gamma=3.0).rows(s)
    np.testing.assert_allclose(A, [[-1.0]])  # L_g h = -1
    # (atol: where the formula is 0, one rounding of its terms leaves 1e-16)
    np.testing.assert_allclose(b, [-3.0 * (2 - pv)], atol=1e-12)  # -L_f h - gamma h, L_f h = 0
    A, b = ECBFCondition(WALL, DI, gains=[6.0, 5.0]).rows(s)
    np.testing.assert_allclose(A, [[-1.0]])  # L_g L_f h = -1
    np.testing.assert_allclose(b, [-(6.0 * (1 - px) + 5.0 * (-pv))], atol=1e-12)  # -L_f^2 h - K_b eta, L_f^2 h = 0


@settings(max_examples=50, deadline=None)
@given(finite, finite, st.floats(0.0, 1.0), st.floats(0.0, 0.9))
def test_recbf_rows_cover_every_admissible_uncertainty(px: float, pv: float, d1: float, d2: float) -> None:
    cond = RECBFCondition(WALL, DI, gains=[6.0, 5.0], delta1_max=d1, delta2_max=d2)
    A, b = cond.rows(np.array([px, pv]))
    assert A.shape == (2, 1) and b.shape == (2,)
    # every u meeting both rows satisfies psi_0 + mu + Delta_1 + Delta_2 mu >= 0 for all |Delta_i| <= max
    lo_u = max((bi / ai for ai, bi in zip(A[:, 0], b) if ai > 0), default=-np.inf)
    hi_u = min((bi / ai for ai, bi in zip(A[:, 0], b) if ai < 0), default=np.inf)
    assert lo_u <= hi_u
    uu = hi_u if np.isfinite(hi_u) else lo_u
    psi0 = 6.0 * (1 - px) + 5.0 * (-pv)
    mu = -uu  # h'' = -u
    for D1 in (-d1, d1):
        for D2 in (-d2, d2):
            assert psi0 + mu + D1 + D2 * mu >= -1e-9
    # without uncertainty the pair collapses to the ECBF row
    A0, b0 = RECBFCondition(WALL, DI, gains=[6.0, 5.0], delta1_max=0.0, delta2_max=0.0).rows(np.array([px, pv]))
    Ae, be = ECBFCondition(WALL, DI, gains=[6.0, 5.0]).rows(np.array([px, pv]))
    np.testing.assert_allclose(A0, np.vstack([Ae, Ae]))
    np.testing.assert_allclose(b0, np.concatenate([be, be]))


@settings(max_examples=50, deadline=None)
@given(finite, finite, st.floats(0.0, 2.0))
def test_smcbf_row_matches_4_10_to_4_20(px: float, pv: float, hd: float) -> None:
    lam, eta, phi, dmax = 10.0, 5.0, 0.1, 1.0
    A, b = SMCBFCondition(WALL, DI, lam=lam, eta=eta, phi=phi, delta_max=dmax, h_d=hd).rows(np.array([px, pv]))
    h, hdot = 1 - px, -pv
    s = hdot + lam * (h - hd)  # (4.10), r = 2, constant h_d
    mu_eq = -lam * hdot  # (4.13): h_d'' - O, O = lam * htilde'
    K = dmax + eta  # (4.16)
    np.testing.assert_allclose(A, [[-1.0]])
    np.testing.assert_allclose(b, [mu_eq - K * np.clip(s / phi, -1, 1) - 0.0])


def test_smcbf_time_varying_desired_value() -> None:
    cond = SMCBFCondition(WALL, DI, lam=2.0, eta=1.0, phi=1.0, delta_max=0.0, h_d=lambda t: [t, 1.0, 0.0])
    A, b = cond.rows(np.array([0.0, 0.0]), t=0.5)
    h, hdot = 1.0, 0.0
    s = (hdot - 1.0) + 2.0 * (h - 0.5)
    assert b[0] == pytest.approx(0.0 - 2.0 * (hdot - 1.0) - 1.0 * np.clip(s, -1, 1))
    with pytest.raises(ParameterError, match="must return 3 values"):
        SMCBFCondition(WALL, DI, lam=2.0, eta=1.0, phi=1.0, delta_max=0.0, h_d=lambda t: [t]).rows(np.zeros(2))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(finite, finite, st.floats(0.0, 10.0)), min_size=1, max_size=8))
def test_smcbf_rows_of_a_batch_follow_each_envs_time(cases: list[tuple[float, float, float]]) -> None:
    """A batch of states at their own times: each env's row is (4.10)-(4.20) with h_d(t) of its time."""
    lam, phi, K = 2.0, 0.5, 1.5
    h_d = lambda t: [0.1 * t, 0.1, 0.0]  # noqa: E731
    cond = SMCBFCondition(WALL, DI, lam=lam, eta=1.0, phi=phi, delta_max=0.5, h_d=h_d)
    X = np.array([[px, pv] for px, pv, _ in cases])
    t = np.array([c[2] for c in cases])
    A, b = cond.rows(X, t)
    h, hdot = 1 - X[:, 0], -X[:, 1]
    s = (hdot - 0.1) + lam * (h - 0.1 * t)
    mu_eq = 0.0 - lam * (hdot - 0.1)
    np.testing.assert_allclose(A[:, 0, 0], -1.0)
    np.testing.assert_allclose(b[:, 0], mu_eq - K * np.clip(s / phi, -1, 1), rtol=1e-9, atol=1e-9)


def test_hocbf_with_linear_class_k_is_the_ecbf_remark_d1() -> None:
    # psi_0 = h, psi_1 = psi_0' + k1 psi_0, psi_2 = psi_1' + k2 psi_1: psi_2 >= 0 is the ECBF row with K_b from the poly
    k1, k2 = 3.0, 7.0
    t = sp.Symbol("t")
    X = sp.Function("X")(t)
    h = 1 - X
    psi1 = sp.diff(h, t) + k1 * h
    psi2 = sp.expand(sp.diff(psi1, t) + k2 * psi1)
    Kb = hocbf_gains([k1, k2])
    # psi2 = h'' + (k1 + k2) h' + k1 k2 h  ->  K_b = [k1 k2, k1 + k2]
    coeffs = [
        psi2.coeff(sp.diff(X, t, 2)),
        psi2.coeff(sp.diff(X, t)),
        psi2.subs({sp.diff(X, t, 2): 0, sp.diff(X, t): 0}),
    ]
    assert coeffs[0] == -1 and coeffs[1] == -(k1 + k2)
    np.testing.assert_allclose(Kb, [k1 * k2, k1 + k2])
    rng = np.random.default_rng(0)
    for s in rng.normal(size=(10, 2)):
        A, b = ECBFCondition(WALL, DI, gains=Kb).rows(s)
        # the HOCBF condition psi_2 >= 0 with h'' = -u:  -u + (k1+k2)(-v) + k1 k2 (1 - x) >= 0
        np.testing.assert_allclose(-A[0, 0], 1.0)
        assert b[0] == pytest.approx(-((k1 + k2) * (-s[1]) + k1 * k2 * (1 - s[0])))


def test_dcbf_reproduces_6_23_6_24_on_the_linear_reaction_wheel() -> None:
    lin = reaction_wheel_model().linearized()
    upper, lower = reaction_wheel_barriers(ReactionWheelParams())["dcbf"]
    G, H = zoh(*lin.linearize(np.zeros(3)), 0.02)
    gd, amax = 0.25, 0.087
    rng = np.random.default_rng(0)
    for s in rng.normal(size=(20, 3)) * [0.05, 0.5, 10]:
        A, b = DCBFCondition(upper, lin, gamma_d=gd, dt=0.02).rows(s)
        # (6.23)-(6.24) as A_dcbf u <= b_dcbf with A_dcbf = H_1 for the upper bound
        h = amax - s[0]
        b_dcbf = amax - G[0] @ s - h + gd * h
        np.testing.assert_allclose(-A[0, 0], H[0, 0], rtol=1e-12)
        assert -b[0] == pytest.approx(b_dcbf, rel=1e-9, abs=1e-12)
        # exact on the discrete linear model: the certified u meets (5.7) at k+1
        uu = b[0] / A[0, 0]  # the row taken with equality
        x1 = G @ s + H[:, 0] * uu
        assert (amax - x1[0]) - h + gd * h == pytest.approx(0.0, abs=1e-12)
        A2, b2 = DCBFCondition(lower, lin, gamma_d=gd, dt=0.02).rows(s)
        assert A2[0, 0] == pytest.approx(H[0, 0], rel=1e-12)


def test_dcbf_on_a_nonlinear_model_has_second_order_local_error() -> None:
    from safe_envs.integrators import rk4

    model = reaction_wheel_model()
    bar = reaction_wheel_barriers(ReactionWheelParams())["dcbf"][0]
    s = np.array([0.05, 0.2, 5.0])
    uu = 0.3

    def error(dt: float) -> float:
        A, b = DCBFCondition(bar, model, gamma_d=0.5, dt=dt).rows(s)
        margin = A[0, 0] * uu - b[0]  # predicted h(x_{k+1}) - (1 - gamma_d) h(x_k)
        x1 = rk4(lambda t, xx, u_: model.x_dot_fast(xx, u_), 0.0, tuple(s), (uu,), dt / 200, 200)
        true = (0.087 - x1[0]) - 0.5 * (0.087 - s[0])
        return abs(margin - true)

    e1, e2 = error(1e-3), error(5e-4)
    assert e1 < 1e-6
    assert e2 < e1 / 3  # halving dt divides the error by about 4


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: ECBFCondition(WALL, DI, gains=[1.0]), "length 1, but barrier 'wall' has relative degree 2"),
        (lambda: ECBFCondition(WALL, DI, gains=[1.0, 2.0, 3.0]), "give 2 gains"),
        (lambda: ECBFCondition(WALL, DI, gains=[-1.0, 1.0]), r"not make F_b - G_b K_b Hurwitz .*poles"),
        (lambda: ECBFCondition(WALL, DI, gains=[1.0, np.nan]), "finite"),
        (lambda: ECBFCondition(WALL, DI, gains=[1, "x"]), r"gains must be 2 numbers .*got \[1, 'x'\]"),
        (lambda: ECBFCondition(WALL, DI, gains=np.array([1, 2, 3])), r"gains \[1.0, 2.0, 3.0\] have length 3"),
        (lambda: CBFCondition(SPEED, DI, gamma=0.0), "gamma must be a finite number > 0"),
        (lambda: CBFCondition(SPEED, DI, gamma=-1.0), "gamma must be a finite number > 0"),
        (
            lambda: RECBFCondition(WALL, DI, gains=[1, 2], delta1_max=0.1, delta2_max=1.0),
            r"delta2_max must be in \[0, 1\)",
        ),
        (lambda: RECBFCondition(WALL, DI, gains=[1, 2], delta1_max=-0.1, delta2_max=0.1), "delta1_max"),
        (lambda: SMCBFCondition(WALL, DI, lam=1, eta=1, phi=1, delta_max=1, k_smc=1.5), r"\(4.16\)"),
        (lambda: SMCBFCondition(WALL, DI, lam=0, eta=1, phi=1, delta_max=1), "lam must be"),
        (lambda: SMCBFCondition(WALL, DI, lam=1, eta=1, phi=0, delta_max=1), "phi must be"),
        (lambda: DCBFCondition(WALL, DI, gamma_d=0.0, dt=0.1), r"gamma_d must be in \(0, 1\]"),
        (lambda: DCBFCondition(WALL, DI, gamma_d=1.5, dt=0.1), r"gamma_d must be in \(0, 1\]"),
        (lambda: hocbf_gains([1.0, -2.0]), "positive"),
        (lambda: hocbf_gains([]), r"one or more positive finite numbers .*got \[\]"),
        (lambda: hocbf_gains(["a"]), r"must be numbers \[k_1, ..., k_r\], got \['a'\]"),
    ],
)
def test_bad_parameters_raise_naming_the_value(make, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        make()


def test_cbf_on_a_relative_degree_two_barrier_suggests_ecbf() -> None:
    with pytest.raises(RelativeDegreeError, match="relative degree 2: use ECBFShield with 2 gains"):
        CBFCondition(WALL, DI, gamma=1.0)
    with pytest.raises(RelativeDegreeError, match=r"\(CBFShield, ClfCbfQP\) needs a barrier of relative degree 1"):
        CBFCondition(WALL, DI, gamma=1.0)  # the message names both users of the condition, not CBFShield alone


def _plant_conditions():
    from safe_envs.furuta import FurutaParams, furuta_model
    from safe_envs.maglev import MaglevParams, maglev_barriers, maglev_model

    rwp = reaction_wheel_model()
    bars = reaction_wheel_barriers(ReactionWheelParams())
    fur = furuta_model(FurutaParams())
    fur_bar = Barrier(0.061**2 - fur.states[1] ** 2, fur.states)
    mag = maglev_model(MaglevParams())
    mag_bars = maglev_barriers(MaglevParams())
    return {
        "CBF": (rwp, [CBFCondition(bars["cbf"][0], rwp, 55.0)], (-1.0, 1.0)),
        "ECBF": (rwp, [ECBFCondition(b, rwp, [2000, 100]) for b in bars["dcbf"]], (-1.0, 1.0)),
        "RECBF": (mag, [RECBFCondition(b, mag, [2000, 200], 0.05, 0.9) for b in mag_bars], (0.0, 1e4)),
        "SMCBF": (fur, [SMCBFCondition(fur_bar, fur, 10, 5, 0.1, 1.0)], (-1.0, 1.0)),
        "DCBF": (rwp, [DCBFCondition(b, rwp.linearized(), 0.25, 0.02) for b in bars["dcbf"]], (-1.0, 1.0)),
    }


PLANT_CONDITIONS = _plant_conditions()


@pytest.mark.parametrize("kind", sorted(PLANT_CONDITIONS))
@pytest.mark.parametrize("solver", ["osqp", "hildreth", "explicit"])
@settings(max_examples=30, deadline=None)
@given(z=st.lists(st.floats(-1, 1), min_size=6, max_size=6), a=st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_every_condition_and_solver_certifies_random_states(
    kind: str, solver: str, z: list[float], a: list[float]
) -> None:
    from safe_envs.maglev import MaglevParams, state_from_outputs
    from shields.solvers import make_solver, row_violation

    model, conds, (lo, hi) = PLANT_CONDITIONS[kind]
    n_rows = sum(c.n_rows for c in conds)
    if solver == "explicit" and n_rows != 1:
        return  # the explicit solution is for one row (tested to raise elsewhere)
    zz = np.array(z)
    if model.n == 6:
        x = state_from_outputs(np.array(MaglevParams().r_rs) + 0.008 * zz[:3])
        x[3:] = 0.02 * zz[3:]
    elif model.n == 4:
        x = np.array([0.3, 0.05, 1.0, 0.5]) * zz[:4]
    else:
        x = np.array([0.08, 1.0, 30.0]) * zz[:3]
    parts = [c.rows(x) for c in conds]
    A = np.concatenate([p[0] for p in parts])
    b = np.concatenate([p[1] for p in parts])
    u_agent = lo + (np.array(a[: model.m]) + 1) / 2 * (hi - lo) * 1.2
    sol = make_solver(solver).project(u_agent, A, b, np.full(model.m, lo), np.full(model.m, hi))
    assert np.all(np.isfinite(sol.u)) and np.all(sol.u >= lo) and np.all(sol.u <= hi)
    if sol.feasible:
        assert np.max(row_violation(sol.u, A, b)) <= 1e-6
        if np.all(A @ u_agent >= b) and np.all((u_agent >= lo) & (u_agent <= hi)):
            np.testing.assert_array_equal(sol.u, u_agent)
