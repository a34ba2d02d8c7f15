"""The four solvers: rows hold, the exact one is the optimum, the others reach its cost, infeasibility."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from safe_envs import ParameterError
from shields.solvers import (
    ActiveSetSolver,
    ExplicitSolver,
    HildrethSolver,
    OSQPSolver,
    explicit_projection,
    hildreth,
    make_solver,
    row_violation,
)

SOLVERS = {"active_set": ActiveSetSolver(), "osqp": OSQPSolver(), "hildreth": HildrethSolver()}


@st.composite
def problems(draw: st.DrawFn, max_m: int = 3, max_k: int = 4):
    m = draw(st.integers(1, max_m))
    k = draw(st.integers(1, max_k))
    # coefficients are 0 or at least 1e-6 in size: rows of norm near the input-free threshold (1e-12) are
    # classified by each solver after its own scaling, so they are left out of the agreement checks
    fl = st.floats(-3, 3, allow_nan=False, allow_infinity=False).map(lambda v: 0.0 if abs(v) < 1e-6 else v)
    A = np.array(draw(st.lists(fl, min_size=k * m, max_size=k * m))).reshape(k, m)
    b = np.array(draw(st.lists(fl, min_size=k, max_size=k)))
    u = np.array(draw(st.lists(st.floats(-5, 5, allow_nan=False), min_size=m, max_size=m)))
    half = np.array(draw(st.lists(st.floats(0.5, 3), min_size=m, max_size=m)))
    centre = np.array(draw(st.lists(st.floats(-1, 1), min_size=m, max_size=m)))
    return u, A, b, centre - half, centre + half


def _rows_hold(u: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    assert np.all(u >= lo) and np.all(u <= hi)
    assert np.max(row_violation(u, A, b), initial=0.0) <= 1e-6


def _projection_reference(
    u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray | None:
    """The projection of ``clip(u_ref)`` onto ``A u >= b`` and the bounds in NumPy, by enumeration: every set
    of at most m linearly independent constraints held with equality gives a candidate (the nearest point
    of their intersection), and the optimum is the nearest candidate that satisfies every constraint
    (1e-12 of its scale); None when none does (infeasible). A set whose Gram matrix is singular in floating
    point gives no candidate: the optimum is always the point of some independent set."""
    u0 = np.clip(u_ref, lo, hi)
    m = u0.size
    G = np.vstack([A, np.eye(m), -np.eye(m)])
    h = np.concatenate([b, lo, -hi])
    best, cost = None, np.inf
    for size in range(m + 1):
        for S in itertools.combinations(range(len(h)), size):
            GS = G[list(S)]
            if size and np.linalg.matrix_rank(GS) < size:
                continue
            try:
                u = _nearest_on(GS, h[list(S)], u0)
            except np.linalg.LinAlgError:
                continue
            scale = 1.0 + np.abs(h) + np.abs(G) @ np.abs(u)
            if np.all(G @ u - h >= -1e-12 * scale) and np.sum((u - u0) ** 2) < cost:
                best, cost = u, float(np.sum((u - u0) ** 2))
    return best


def _nearest_on(G: np.ndarray, h: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """The point nearest ``u0`` with ``G u = h`` (independent rows): a square solve for m rows (accurate on
    nearly dependent pairs, where the Gram matrix is ill-conditioned), else the Gram formula with one step of
    iterative refinement."""
    if G.shape[0] == 0:
        return u0
    if G.shape[0] == G.shape[1]:
        return np.linalg.solve(G, h)
    gram = G @ G.T
    u = u0 + G.T @ np.linalg.solve(gram, h - G @ u0)
    return u + G.T @ np.linalg.solve(gram, h - G @ u)


NEAR_PARALLEL = (np.array([0.0, -1.0]), np.array([[0.0, 1.0], [1e-5, 1.0]]), np.zeros(2), -np.ones(2), np.ones(2))


@settings(max_examples=300, deadline=None)
@given(problems())
@example(  # two rows nearly dependent: the reference's Gram formula put its one candidate 6e-8 off
    (np.array([0.0, 1.0]), np.array([[1.0, 0.0], [-1.0, -2.77140857e-05]]), np.zeros(2), -np.ones(2), np.ones(2))
)
@example(  # an input-free row and a row nearly along a bound: the reference's Gram matrix is singular
    (
        np.zeros(3),
        np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 1.953125e-03], [3.88502332e-06, 0.0, 1.0]]),
        np.zeros(3),
        -np.ones(3),
        np.ones(3),
    )
)
@example(  # two rows and a bound meet at the optimum; a least-squares point left one slack yet was certified
    (
        np.array([-1.0, 2.0]),
        np.array([[0.0, -1.0], [0.5, -1.0]]),
        np.array([0.0, 0.0]),
        np.array([-1.0, -0.0625]),
        np.array([1.0, 1.1875]),
    )
)
@example(NEAR_PARALLEL)  # rows 1e-5 rad apart: OSQP (polished) stops 5e-6 off the optimum (0, 0)
def test_the_exact_solver_is_the_reference_projection(p) -> None:
    """The default solver's certified action is the NumPy enumeration's optimum to 1e-9, and it is infeasible
    exactly when the enumeration finds no point, up to the feasibility tolerance: a clipped agent action
    within 1e-7 of every row (in actions scaled to [-1, 1] by the bounds) is kept."""
    u_ref, A, b, lo, hi = p
    sol = SOLVERS["active_set"].project(u_ref, A, b, lo, hi)
    want = _projection_reference(u_ref, A, b, lo, hi)
    u0, half = np.clip(u_ref, lo, hi), (hi - lo) / 2
    reach = np.linalg.norm(A * half, axis=1)
    if np.all(np.where(reach > 1e-12, (b - A @ u0) / np.where(reach > 1e-12, reach, 1.0), b) <= 1e-7):
        want = u0  # (within the tolerance: the agent's action is kept)
    assert np.all(np.isfinite(sol.u)) and np.all(sol.u >= lo) and np.all(sol.u <= hi)
    if want is None:
        assert not sol.feasible or float(np.max(sol.slack)) <= 1e-6, sol
        return
    if not sol.feasible:  # only on the tolerance boundary
        assert float(np.max(row_violation(want, A, b), initial=0.0)) <= 1e-6, (sol, want)
        return
    _rows_hold(sol.u, A, b, lo, hi)
    np.testing.assert_allclose(sol.u, want, atol=1e-9, rtol=1e-9)


@settings(max_examples=300, deadline=None)
@given(problems())
@example(  # OSQP runs out of iterations at a corner where the row is slack
    (
        np.array([-4.21714841, -4.51284941]),
        np.array([[0.31346579, 0.01]]),
        np.array([-0.65900828]),
        np.array([-1.98295295, -0.67723703]),
        np.array([1.25450062, 0.67723703]),
    )
)
@example(NEAR_PARALLEL)
@example(  # Hildreth's last sweep misses the row by 1.25e-9: certified, and 8e-9 below the optimum's cost
    (np.zeros(2), np.array([[0.0, 0.0], [0.9375, 0.125]]), np.array([0.0, 1.0]), -np.ones(2), np.ones(2))
)
def test_osqp_and_hildreth_reach_the_optimal_cost_with_their_own_answers(p) -> None:
    """OSQP and Hildreth return their own answers (no exact solve behind them): a certified action holds
    every row (1e-6) and costs what the exact optimum costs, to 1e-9 of the squared distance (OSQP may stop
    at another point of that cost, 5e-6 off on rows 1e-5 rad apart); they call a problem infeasible only on
    the tolerance boundary, or Hildreth when its sweeps ran out."""
    u_ref, A, b, lo, hi = p
    exact = SOLVERS["active_set"].project(u_ref, A, b, lo, hi)
    u0 = np.clip(u_ref, lo, hi)
    best = float(np.sum((exact.u - u0) ** 2))
    for name in ("osqp", "hildreth"):
        sol = SOLVERS[name].project(u_ref, A, b, lo, hi)
        assert np.all(np.isfinite(sol.u)) and np.all(sol.u >= lo) and np.all(sol.u <= hi), (name, sol)
        if sol.feasible != exact.feasible:
            on_boundary = min(float(np.max(s.slack)) for s in (sol, exact)) <= 1e-6
            ran_out = name == "hildreth" and sol.iterations >= SOLVERS["hildreth"].max_iter
            assert on_boundary or ran_out, (name, sol, exact)
        if sol.feasible:
            _rows_hold(sol.u, A, b, lo, hi)
        if sol.feasible and exact.feasible:
            cost = float(np.sum((sol.u - u0) ** 2))
            # nothing certified beats the optimum of the rows it holds: a certified answer may miss a row by its
            # slack (within the feasibility tolerance), so it is held to the optimum of the rows relaxed by that
            missed = float(np.max(row_violation(sol.u, A, b), initial=0.0))  # (in the rows' own units)
            relaxed = SOLVERS["active_set"].project(u_ref, A, b - missed, lo, hi)
            floor = float(np.sum((relaxed.u - u0) ** 2))
            assert floor - 1e-9 * (1 + floor) <= cost, (name, sol, exact, relaxed)
            if "max sweeps" not in sol.status:
                assert cost <= best + 1e-9 * (1 + best), (name, sol, exact)


@settings(max_examples=200, deadline=None)
@given(problems())
def test_agent_action_passes_unchanged_when_already_certified(p) -> None:
    u_ref, A, b, lo, hi = p
    u_ok = np.clip(u_ref, lo, hi)
    b = np.minimum(b, A @ u_ok)  # make the agent's (bounded) action satisfy every row
    for s in SOLVERS.values():
        sol = s.project(u_ok, A, b, lo, hi)
        assert sol.feasible
        np.testing.assert_array_equal(sol.u, u_ok)


@settings(max_examples=200, deadline=None)
@given(problems(max_k=1))
def test_explicit_agrees_with_qps_for_one_row(p) -> None:
    u_ref, A, b, lo, hi = p
    if u_ref.size > 1:  # explicit needs unbounded actions for several inputs: bounds inactive
        lo, hi = np.full(u_ref.size, -np.inf), np.full(u_ref.size, np.inf)
    e = ExplicitSolver().project(u_ref, A, b, lo, hi)
    for s in SOLVERS.values():
        q = s.project(u_ref, A, b, lo, hi)
        if q.feasible != e.feasible:  # only on the tolerance boundary
            assert min(float(np.max(q.slack)), float(np.max(e.slack))) <= 1e-6, (q, e)
        elif q.feasible:
            np.testing.assert_allclose(e.u, q.u, atol=1e-6)


@pytest.mark.parametrize("name", ["active_set", "osqp", "hildreth", "explicit"])
def test_one_dimensional_integrator_closed_form(name: str) -> None:
    # x' = u, h = x_max - x, CBF row -u >= -gamma h: u* = clip(min(u_agent, gamma h), -1, 1)
    solver = make_solver(name)
    gamma, x_max = 2.0, 1.0
    for x in np.linspace(-1.0, 0.99, 23):
        for u_agent in np.linspace(-1.5, 1.5, 13):
            h = x_max - x
            sol = solver.project(np.array([u_agent]), np.array([[-1.0]]), np.array([-gamma * h]), [-1.0], [1.0])
            expected = np.clip(min(u_agent, gamma * h), -1.0, 1.0)
            assert sol.feasible
            assert sol.u[0] == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("name", ["active_set", "osqp", "hildreth", "explicit"])
def test_infeasible_returns_bounded_least_violating_action(name: str) -> None:
    solver = make_solver(name)
    # u >= 2 cannot hold within [-1, 1]: the least violating bounded action is u = 1
    sol = solver.project(np.array([-0.5]), np.array([[1.0]]), np.array([2.0]), [-1.0], [1.0])
    assert not sol.feasible
    assert sol.u[0] == pytest.approx(1.0, abs=1e-6)
    assert sol.slack[0] == pytest.approx(1.0, abs=1e-6)
    # an input-free row 0 u >= 1 can never hold: the agent's action is kept (bounded)
    sol = solver.project(np.array([3.0]), np.array([[0.0]]), np.array([1.0]), [-1.0], [1.0])
    assert not sol.feasible and sol.u[0] == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("name", ["active_set", "osqp", "hildreth", "explicit"])
def test_conflicting_rows_are_balanced_by_the_restoration(name: str) -> None:
    # u >= 1 and u <= -1 conflict: the least-squares violation is at u = 0 (each violated by 1)
    sol = make_solver(name).project(np.array([0.7]), np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]), [-2.0], [2.0])
    assert not sol.feasible
    assert sol.u[0] == pytest.approx(0.0, abs=1e-5)
    assert np.all(np.isfinite(sol.u))


def test_osqp_workspace_is_set_up_once() -> None:
    s = OSQPSolver()
    rng = np.random.default_rng(0)
    for _ in range(50):
        s.project(rng.normal(size=2) * 3, rng.normal(size=(2, 2)), rng.normal(size=2), [-1, -1], [1, 1])
    assert s.setups == 1


def test_hildreth_batches_equal_single_problems() -> None:
    rng = np.random.default_rng(1)
    B, n, k = 16, 3, 5
    L = rng.normal(size=(B, n, n))
    P = L @ np.swapaxes(L, 1, 2) + np.eye(n)
    q, M, g = rng.normal(size=(B, n)), rng.normal(size=(B, k, n)), rng.uniform(0.5, 2, size=(B, k))
    z, lam, conv, _ = hildreth(P, q, M, g, max_iter=5000)
    for i in range(B):
        zi, _, ci, _ = hildreth(P[i], q[i], M[i], g[i], max_iter=5000)
        np.testing.assert_allclose(z[i], zi, atol=1e-9)


def test_explicit_batches_and_errors() -> None:
    u = np.array([[0.5], [-0.2]])
    A = np.array([[[-1.0]], [[1.0]]])
    b = np.array([[-0.1], [0.3]])
    out, feas = explicit_projection(u, A, b, np.array([-1.0]), np.array([1.0]))
    np.testing.assert_allclose(out[:, 0], [0.1, 0.3])
    assert feas.all()
    with pytest.raises(ParameterError, match="one row"):
        explicit_projection(np.zeros(1), np.zeros((2, 1)), np.zeros(2), np.array([-1.0]), np.array([1.0]))
    with pytest.raises(ParameterError, match="scalar input"):
        explicit_projection(np.zeros(2), np.ones((1, 2)), np.zeros(1), np.array([-1.0, -1]), np.array([1.0, 1]))
    with pytest.raises(ParameterError, match="solver must be one of"):
        make_solver("cvxpy")
    with pytest.raises(ParameterError, match="bad solver_options"):
        make_solver("osqp", {"no_such_option": 1})


@pytest.mark.parametrize("name", ["active_set", "hildreth", "osqp", "explicit"])
def test_project_batch_gives_each_problem_what_project_gives_it(name: str) -> None:
    rng = np.random.default_rng(3)
    m, k, n = (1, 1, 300) if name == "explicit" else (3, 3, 300)
    lo, hi = -np.ones(m), 2.0 * np.ones(m)
    A = rng.normal(size=(n, k, m))
    A[:5] = 0.0  # input-free rows: the scalar path
    b = rng.normal(size=(n, k))
    u_ref = rng.uniform(-2.0, 3.0, size=(n, m))
    solver = make_solver(name)
    u, feasible, status, slack = solver.project_batch(u_ref, A, b, lo, hi)
    assert feasible.sum() > 50 and (~feasible).sum() > 5 and len(set(status)) > 2
    for i in range(n):
        sol = make_solver(name).project(u_ref[i], A[i], b[i], lo, hi)
        assert feasible[i] == sol.feasible, i
        tol = 1e-9 if sol.feasible else 1e-5  # the restoration QP is ill-conditioned (slack weight 1e6)
        np.testing.assert_allclose(u[i], sol.u, atol=tol * 3, rtol=tol)
        assert slack[i] == pytest.approx(float(np.max(sol.slack, initial=0.0)), abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 4), st.integers(1, 3), st.integers(1, 5), st.integers(0, 2**32 - 1))
def test_row_violation_is_the_formula_on_any_batch_shape(k: int, m: int, B: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(B, k, m)) * rng.choice([0.0, 1e-13, 1.0, 1e3], size=(B, k, 1))  # input-free rows too
    b, u = rng.normal(size=(B, k)), rng.normal(size=(B, m))
    nrm = np.sqrt((A * A).sum(axis=-1))
    gap = np.maximum(b - (A * u[:, None, :]).sum(axis=-1), 0.0)
    want = np.where(nrm > 1e-12, gap / np.where(nrm > 1e-12, nrm, 1.0), gap)
    np.testing.assert_allclose(row_violation(u, A, b), want, rtol=1e-12, atol=1e-15)
    for i in range(B):  # one problem: the same numbers as its row of the batch
        np.testing.assert_array_equal(row_violation(u[i], A[i], b[i]), row_violation(u, A, b)[i])
    np.testing.assert_allclose(row_violation(u[0], A, b), row_violation(np.broadcast_to(u[0], u.shape), A, b))


NOT_FINITE = [np.nan, np.inf, -np.inf]


@settings(max_examples=60, deadline=None)
@given(problems(), st.sampled_from(["active_set", "osqp", "hildreth", "explicit"]), st.data())
def test_a_row_that_is_not_finite_is_never_certified(p, name: str, data) -> None:
    """A diverged state gives rows with NaN or infinite entries: every solver returns a finite action inside the
    bounds, says it is not feasible, and does not raise (OSQP refuses such data: it is not handed over)."""
    u_ref, A, b, lo, hi = p
    if name == "explicit":
        A, b, u_ref, lo, hi = A[:1, :1], b[:1], u_ref[:1], lo[:1], hi[:1]
    A, b = A.copy(), b.copy()
    i = data.draw(st.integers(0, len(b) - 1), label="row")
    if data.draw(st.booleans(), label="in b"):
        b[i] = data.draw(st.sampled_from(NOT_FINITE + [1e300]), label="b_i")
    else:
        A[i, data.draw(st.integers(0, A.shape[1] - 1), label="column")] = data.draw(st.sampled_from(NOT_FINITE))
    assume_finite_certified = not (np.isfinite(A).all() and np.isfinite(b).all())
    sol = make_solver(name).project(u_ref, A, b, lo, hi)
    assert np.isfinite(sol.u).all() and np.all(sol.u >= lo) and np.all(sol.u <= hi), sol
    if assume_finite_certified:
        assert not sol.feasible, sol
    batch = make_solver(name).project_batch(u_ref[None], A[None], b[None], lo, hi)
    assert np.isfinite(batch[0]).all() and batch[1][0] == sol.feasible


@settings(max_examples=40, deadline=None)
@given(st.lists(problems(), min_size=2, max_size=6))
def test_osqp_through_its_compiled_solver_is_its_python_interface(ps) -> None:
    """The OSQP solver updates and solves through OSQP's compiled solver (``OSQP._solver``) and falls back to
    the Python interface without it: over a sequence of problems on the warm workspaces, both give the same
    actions bit for bit, the same statuses and iteration counts."""
    direct, interface = OSQPSolver(), OSQPSolver()
    interface._compiled = lambda work: None  # type: ignore[method-assign]
    one_row = [(np.zeros(1), np.ones((1, 1)), np.array([c]), -np.ones(1), np.ones(1)) for c in (0.5, 0.7)]
    for u, A, b, lo, hi in one_row + ps:  # (the first two need the solver: a setup, then an update)
        one, two = direct.project(u, A, b, lo, hi), interface.project(u, A, b, lo, hi)
        assert one.u.tobytes() == two.u.tobytes(), (one.u, two.u)
        assert (one.status, one.feasible, one.iterations) == (two.status, two.feasible, two.iterations)
    assert direct.setups == interface.setups >= 1
    assert all(ext is not None for _, ext in direct._work.values())  # (the direct path was taken)


@st.composite
def hard_problems(draw: st.DrawFn):
    """:func:`problems`, sometimes made hard: nearly parallel rows, a row without input, a row out of reach,
    a row that is not finite, an agent action far outside the bounds."""
    u, A, b, lo, hi = draw(problems())
    A, b, u = A.copy(), b.copy(), u.copy()
    kind = draw(st.sampled_from(["plain", "parallel", "no input", "out of reach", "not finite", "far"]))
    if kind == "parallel" and len(b) > 1:
        A[1] = A[0] * (1 + 1e-9)
        b[1] = b[0] + draw(st.floats(-1e-6, 1e-6))
    elif kind == "no input":
        A[0] = 0.0
    elif kind == "out of reach":
        b[0] = 1e3 * (1 + np.abs(A[0]).sum())
    elif kind == "not finite":
        b[0] = draw(st.sampled_from([np.nan, np.inf, 1e40]))
    elif kind == "far":
        u *= 1e6
    return u, A, b, lo, hi


@settings(max_examples=60, deadline=None)
@given(st.lists(hard_problems(), min_size=1, max_size=8), st.sampled_from(["active_set", "osqp", "hildreth"]))
def test_hard_problems_get_bounded_answers_alike_singly_and_in_a_batch(ps, name: str) -> None:
    """On hard problems (nearly parallel rows, rows without input, out of reach, not finite, actions far
    outside the bounds) every solver's answer is finite and within the bounds, a certified one holds every
    row, and a batch gives each problem what a single projection gives it: bit for bit with the same statuses
    for the compiled solvers, over the same sequence of problems on the warm workspaces for OSQP."""
    batched, single = make_solver(name), make_solver(name)
    for u, A, b, lo, hi in ps:
        U = u[None] + np.linspace(0.0, 1.0, 3)[:, None] * (hi - lo)[None]  # (the action moved: some kept, some not)
        AA, bb = np.repeat(A[None], 3, axis=0), np.repeat(b[None], 3, axis=0)
        got = batched.project_batch(U, AA, bb, lo, hi)
        want = [single.project_one(U[i], A, b, lo, hi) for i in range(3)]
        assert np.isfinite(got[0]).all() and (got[0] >= lo).all() and (got[0] <= hi).all(), got
        for i, (u1, f1, s1, v1) in enumerate(want):
            assert u1.tobytes() == got[0][i].tobytes() and (f1, s1) == (got[1][i], got[2][i]), (i, u1, got)
            assert np.float64(v1).tobytes() == np.float64(got[3][i]).tobytes(), (i, v1, got)
            if f1:
                _rows_hold(u1, A, b, lo, hi)


def _intervals_reference(ur: float, a: np.ndarray, b: np.ndarray, lo: float, hi: float) -> tuple[float, bool]:
    """The exact projection of a scalar input onto rows a_i u >= b_i and [lo, hi], in NumPy: the rows'
    intervals intersected (an input-free row holds when b_i <= 0)."""
    with np.errstate(divide="ignore"):
        edge = b / a
    low = max([lo, *edge[a > 0]])
    high = min([hi, *edge[a < 0]])
    ok = low <= high and bool(np.all(b[a == 0] <= 0))
    return float(np.clip(ur, low, high)), ok


@settings(max_examples=300, deadline=None)
@given(
    k=st.integers(2, 5),
    seed=st.integers(0, 2**31 - 1),
    zero_row=st.booleans(),
)
def test_explicit_projects_a_scalar_input_onto_several_rows_exactly(k: int, seed: int, zero_row: bool) -> None:
    """Several rows on one input (the reaction wheel's linear pair): the closed form is the intervals'
    intersection, as the NumPy reference and the exact QP (active set) give it, to 1e-9; infeasible
    exactly when they are, with the bounded action of least squared violation."""
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=k), rng.normal(size=k) * 2.0
    if zero_row:
        a[0] = 0.0
    ur, lo, hi = float(rng.normal() * 2.0), -1.5, 1.5
    sol = make_solver("explicit").project(np.array([ur]), a[:, None], b, [lo], [hi])
    want, ok = _intervals_reference(float(np.clip(ur, lo, hi)), a, b, lo, hi)
    exact = make_solver("active_set").project(np.array([ur]), a[:, None], b, [lo], [hi])
    assert sol.feasible == ok == exact.feasible
    if ok:
        assert sol.u[0] == pytest.approx(want, abs=1e-9) and sol.u[0] == pytest.approx(exact.u[0], abs=1e-9)
        return
    grid = np.linspace(lo, hi, 20001)
    with_input = a != 0
    viol = np.maximum(b[with_input, None] / np.abs(a[with_input, None]) - np.sign(a[with_input, None]) * grid, 0)
    best = float(np.min(np.sum(viol**2, axis=0))) if with_input.any() else 0.0
    u = sol.u[0]
    mine = float(np.sum(np.maximum(b[with_input] / np.abs(a[with_input]) - np.sign(a[with_input]) * u, 0) ** 2))
    assert lo <= u <= hi and mine <= best + 1e-6


def test_a_scalar_input_shield_with_two_rows_runs_the_closed_form() -> None:
    """The reaction wheel's linear pair (6.21) with solver="explicit": the same actions as with the exact QP,
    to 1e-9, over an episode of a uniform agent (it was an error: "one row")."""
    import gymnasium as gym

    import safe_envs  # noqa: F401
    from shields import ECBFShield

    runs = []
    for solver in ("explicit", "active_set"):
        env = ECBFShield(
            gym.make("safe_envs/ReactionWheelPendulum-v0", initial_state="random"), barriers="linear_pair",
            gains=[2000, 100], solver=solver, on_infeasible="ignore",
        )  # fmt: skip
        env.action_space.seed(0)
        env.reset(seed=0)
        out = []
        for _ in range(1500):
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            out.append((info["shield"]["action_out"][0], info["shield"]["feasible"]))
            if terminated or truncated:
                break
        runs.append(out)
    assert len(runs[0]) == len(runs[1]) and sum(not f for _, f in runs[0]) == sum(not f for _, f in runs[1])
    np.testing.assert_allclose([u for u, _ in runs[0]], [u for u, _ in runs[1]], atol=1e-9)
