"""The CLF-CBF QP (2.15) against its closed form (Ames et al. 2017) for one CLF and one CBF."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs import ParameterError
from safe_envs.adaptive_cruise import VehicleParams, upper_level_model
from safe_envs.cruise_common import headway_barrier, v_h
from shields import ClfCbfQP

P = VehicleParams()
MODEL = upper_level_model(P)
VC = 25.0


def closed_form(H: np.ndarray, F: np.ndarray, G: np.ndarray, g: np.ndarray) -> np.ndarray:
    """min 1/2 z'Hz + F'z s.t. G z >= g (two rows): the KKT point of the active set that holds (piecewise form)."""
    Hi = np.linalg.inv(H)
    z0 = -Hi @ F
    for k in (0, 1, 2):
        for act in itertools.combinations(range(2), k):
            act = list(act)
            if not act:
                z, lam = z0, np.zeros(0)
            elif len(act) == len(F):  # as many active rows as unknowns: the rows fix z
                z = np.linalg.solve(G[act], g[act])
                lam = np.linalg.solve(G[act].T, H @ z + F)
            else:
                Ga = G[act]
                lam = np.linalg.solve(Ga @ Hi @ Ga.T, g[act] - Ga @ z0)
                z = z0 + Hi @ Ga.T @ lam
            if np.all(lam >= -1e-12) and np.all(G @ z >= g - 1e-9 * (1 + np.abs(g))):
                return z
    raise AssertionError("no KKT point")


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, 35.0), st.floats(0.5, 120.0), st.floats(0.0, 30.0), st.sampled_from([1.0, 10.0]))
def test_matches_the_closed_form(vh: float, gap: float, vl: float, gamma: float) -> None:
    x = np.array([vh, gap, vl])
    ctrl = ClfCbfQP(MODEL, (v_h - VC) ** 2, [headway_barrier()], c_v=5.0, gamma=gamma, p_delta=100.0)
    res = ctrl.solve(x)
    V = (vh - VC) ** 2
    fr = P.drag(vh) / P.mass
    LfV, LgV = 2 * (vh - VC) * (-fr), 2 * (vh - VC)
    h = gap - 1.8 * vh
    Lfh, Lgh = (vl - vh) - 1.8 * (-fr), -1.8
    # rows on z = [u, delta]: CLF  delta - LgV u >= LfV + c V;  CBF  Lgh u >= -Lfh - gamma h
    G = np.array([[-LgV, 1.0], [Lgh, 0.0]])
    g = np.array([LfV + 5.0 * V, -Lfh - gamma * h])
    z = closed_form(np.diag([2.0, 200.0]), np.zeros(2), G, g)
    assert res.feasible
    assert res.u[0] == pytest.approx(z[0], abs=1e-6 * max(1.0, abs(z[0])))
    assert res.delta == pytest.approx(z[1], abs=1e-6 * max(1.0, abs(z[1])))


def fr(x: np.ndarray) -> np.ndarray:
    """F_r / M_h (m/s^2) at a state (n,) or states (B, n)."""
    return P.drag(x[..., 0]) / P.mass


def acc_law(solver: str = "active_set") -> ClfCbfQP:
    """(6.72): H = 2 diag(1, p_delta), F = -2 [F_r / M, 0]; comfort -2 <= a_h* = u - F_r / M <= 2."""
    return ClfCbfQP(
        MODEL,
        (v_h - VC) ** 2,
        [headway_barrier()],
        c_v=5.0,
        gamma=1.0,
        H=2 * np.diag([1.0, 100.0]),
        F=lambda x: -2 * np.stack([fr(x), np.zeros_like(fr(x))], axis=-1),
        input_bounds=lambda x: (-2 + fr(x), 2 + fr(x)),
        solver=solver,
    )


def test_acc_upper_level_holds_safety_and_comfort() -> None:
    import gymnasium as gym

    env = gym.make("safe_envs/AdaptiveCruise-v0").unwrapped
    ctrl = acc_law()
    env.reset(seed=0)
    worst_h, worst_acc = np.inf, 0.0
    for _ in range(6000):
        x = env.measured_state
        u = ctrl(x)
        worst_acc = max(worst_acc, abs(u[0] - fr(x)))
        _, _, terminated, _, info = env.step(u)
        worst_h = min(worst_h, info["h"][0])
        assert not terminated
    assert worst_h >= 0.0
    assert worst_acc <= 2.0 + 1e-9
    assert env.state[0] == pytest.approx(12.0, abs=0.05)  # follows the braked leader at its speed


def test_bad_arguments() -> None:
    with pytest.raises(ParameterError, match="c_v"):
        ClfCbfQP(MODEL, (v_h - VC) ** 2, [headway_barrier()], c_v=0.0)
    with pytest.raises(ParameterError, match="H must have shape"):
        ClfCbfQP(MODEL, (v_h - VC) ** 2, [headway_barrier()], c_v=1.0, H=np.eye(3))
    with pytest.raises(ParameterError, match="explicit"):
        ClfCbfQP(MODEL, (v_h - VC) ** 2, [headway_barrier()], c_v=1.0, solver="explicit")


ACC_STATES = st.tuples(st.floats(0.0, 35.0), st.floats(-5.0, 120.0), st.floats(0.0, 30.0))


def test_osqp_gives_a_problem_one_verdict_after_any_history() -> None:
    """OSQP warm-starts from its last problem. After the batch below it once called the state (2, 20, 30)
    infeasible and, asked again, feasible. The verdict is the problem's: the same on every call, and the exact
    method's."""
    x = np.array([2.0, 20.0, 30.0])
    exact = acc_law("active_set").solve(x).feasible
    ctrl = acc_law("osqp")
    ctrl.solve_batch(np.array([[0.0, 0.0, 0.0], [12.0, 21.0, 30.0], x]))
    assert [ctrl.solve(x).feasible for _ in range(3)] == [exact] * 3


@settings(max_examples=25, deadline=None)
@given(st.lists(ACC_STATES, min_size=1, max_size=12), st.lists(ACC_STATES, min_size=1, max_size=12),
       st.sampled_from(["active_set", "osqp", "hildreth"]))  # fmt: skip
def test_a_verdict_does_not_depend_on_what_was_solved_before(before, states, solver: str) -> None:
    """Each state's QP is called feasible or not as a fresh controller calls it, whatever problems the
    solver met before (a batch, then the states one after the other); OSQP's verdict is the exact method's."""
    fresh = [acc_law(solver).solve(x).feasible for x in states]
    ctrl = acc_law(solver)
    ctrl.solve_batch(np.array(before))
    assert [ctrl.solve(x).feasible for x in states] == fresh
    if solver == "osqp":
        exact = acc_law("active_set")
        assert fresh == [exact.solve(x).feasible for x in states]


@settings(max_examples=25, deadline=None)
@given(st.lists(ACC_STATES, min_size=1, max_size=40), st.sampled_from(["active_set", "osqp", "hildreth"]))
def test_batch_solve_gives_each_state_what_solve_gives_it(states, solver: str) -> None:
    # the comfort-bounded ACC law (6.72), with states where the headway is already broken (infeasible QPs);
    # OSQP warm-starts from its last problem, so its answers agree to its tolerances, not to the exact 1e-9
    ctrl = acc_law(solver)
    tol = 1e-7 if solver == "osqp" else 1e-9
    X = np.array(states)
    u, delta, feasible = ctrl.solve_batch(X)
    for i, x in enumerate(X):
        res = ctrl.solve(x)
        assert feasible[i] == res.feasible
        np.testing.assert_allclose(u[i], res.u, rtol=0, atol=tol * (1 + abs(res.u[0])))
        np.testing.assert_allclose(delta[i], res.delta, rtol=0, atol=tol * (1 + abs(res.delta)))
