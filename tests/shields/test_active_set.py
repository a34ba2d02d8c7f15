"""The compiled dual active-set QP solver: the KKT conditions at its answers, infeasibility certified, batches."""

from __future__ import annotations

import numpy as np
import scipy.optimize
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from shields.active_set import STATUS, solve_qp, solve_qp_batch
from shields.problem import out_of_reach
from shields.solvers import SLACK_WEIGHT, restore


@st.composite
def qps(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    n = draw(st.integers(1, 5))
    k = draw(st.integers(0, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        M = rng.normal(size=(n, n))
        P = M @ M.T + 0.1 * np.eye(n)
    else:  # badly scaled, as the restoration problem (weights 1 and 2e6)
        P = np.diag(10.0 ** rng.uniform(-3, 6.5, size=n))
    q = rng.normal(size=n) * draw(st.sampled_from([1.0, 100.0]))
    A = rng.normal(size=(k, n))
    if k >= 2 and draw(st.booleans()):  # parallel or nearly parallel rows (degenerate working sets)
        A[1] = A[0] * draw(st.sampled_from([1.0, -1.0, 2.0])) + draw(st.sampled_from([0.0, 1e-5])) * rng.normal(size=n)
    b = rng.normal(size=k) * draw(st.sampled_from([0.1, 1.0, 3.0]))
    lo, hi = -rng.uniform(0.1, 2.0, size=n), rng.uniform(0.1, 2.0, size=n)
    if draw(st.booleans()):
        lo[0] = -np.inf
    if draw(st.booleans()):
        hi[-1] = np.inf
    return P, q, A, b, lo, hi


def _margin(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The largest t with A z >= b + t |A_i| inside the bounds (HiGHS LP): > 0 feasible, < 0 infeasible."""
    k, n = A.shape
    if k == 0:
        return np.inf
    nrm = np.linalg.norm(A, axis=1)
    res = scipy.optimize.linprog(
        np.r_[np.zeros(n), -1.0],
        A_ub=np.c_[-A, nrm],
        b_ub=-b,
        bounds=[(v if np.isfinite(v) else None, w if np.isfinite(w) else None) for v, w in zip(lo, hi)]
        + [(None, 10.0)],
        method="highs",
    )
    assert res.status == 0, res.message
    return float(res.x[-1])


@settings(max_examples=400, deadline=None)
@given(qps())
@example(  # two rows 1e-7 rad from anti-parallel in the solver's coordinates: feasible only ~1e4 away, along z_2
    (
        np.diag([1.16720423e05, 7.29429593e04, 4.19973874e-02]),
        np.array([-0.01803703, -1.73949561, -0.71966929]),
        np.array([[-0.84325456, -0.71946304, -0.26137442], [0.84324916, 0.71944904, 0.26137667]]),
        np.array([-0.01290172, 0.1154779]),
        np.array([-np.inf, -0.61750811, -1.45394498]),
        np.array([0.7199299, 1.23428499, np.inf]),
    )
)
def test_answers_satisfy_kkt_and_infeasibility_is_certified(p) -> None:
    P, q, A, b, lo, hi = p
    margin = _margin(A, b, lo, hi)
    assume(abs(margin) > 1e-6)  # away from the feasibility boundary, where the LP decides it reliably
    z, status, steps = solve_qp(P, q, A, b, lo, hi)
    if margin < 0:
        assert STATUS[status] == "infeasible", (z, status)
        return
    assert STATUS[status] == "solved"
    scale = 1.0 + np.abs(z).max()
    assert np.all(A @ z >= b - 1e-9 * scale) and np.all(z >= lo - 1e-9 * scale) and np.all(z <= hi + 1e-9 * scale)
    # stationarity with non-negative multipliers on the rows (and bounds) that hold with equality
    C = np.vstack([A, np.eye(len(z)), -np.eye(len(z))])
    e = np.concatenate([b, lo, -hi])
    tight = np.isfinite(e) & (C @ z - e <= 1e-8 * scale)
    grad = P @ z + q
    if tight.any():
        _, residual = scipy.optimize.nnls(C[tight].T, grad)
    else:
        residual = np.linalg.norm(grad)
    assert residual <= 1e-7 * (1.0 + np.linalg.norm(q) + np.linalg.norm(P @ z)), (z, residual)


@settings(max_examples=100, deadline=None)
@given(st.lists(qps(), min_size=1, max_size=6))
def test_a_batch_gives_each_problem_what_it_gets_alone(problems) -> None:
    n = problems[0][0].shape[0]
    same = [p for p in problems if p[0].shape[0] == n and p[2].shape[0] == problems[0][2].shape[0]]
    P, q, A, b, lo, hi = (np.stack(v) for v in zip(*same))
    z, status, steps = solve_qp_batch(P, q, A, b, lo, hi)
    for i, p in enumerate(same):
        zi, si, ki = solve_qp(*p)
        assert (status[i], steps[i]) == (si, ki)
        np.testing.assert_array_equal(z[i], zi)


def test_projection_onto_a_half_space_is_the_closed_form() -> None:
    # min |z - c|^2 s.t. a z >= b: z = c + max(0, b - a c) / |a|^2 a
    c, a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 1.0, -2.0]), 1.7
    z, status, _ = solve_qp(2 * np.eye(3), -2 * c, a[None], [b], np.full(3, -np.inf), np.full(3, np.inf))
    assert STATUS[status] == "solved"
    np.testing.assert_allclose(z, c + (b - a @ c) / (a @ a) * a, rtol=0, atol=1e-14)


def test_restoration_splits_two_conflicting_rows_by_their_weight() -> None:
    # u >= 1 and -u >= 1 cannot both hold: with equal slack weights the restoration sits in the middle,
    # pulled towards the agent's u_ref = 0.3 by 2 P / (2 rho) per unit of slack
    z, solved, _ = restore(
        np.array([[2.0]]), np.array([-0.6]), np.array([[1.0], [-1.0]]), np.ones(2), np.array([-5.0]), np.array([5.0])
    )
    assert solved
    # stationarity: 2 z - 0.6 = 2 rho (s1 - s2) with s1 = 1 - z, s2 = 1 + z  ->  z = 0.6 / (2 + 4 rho)
    np.testing.assert_allclose(z, [0.6 / (2.0 + 4.0 * SLACK_WEIGHT)], rtol=0, atol=1e-15)


@settings(max_examples=300, deadline=None)
@given(qps(), st.sampled_from([0.0, 1e-7]), st.sampled_from([0.1, 0.3, 1.0]))
def test_a_row_out_of_reach_of_the_bounds_certifies_infeasibility(p, tol: float, scale: float) -> None:
    """shields.problem.out_of_reach against each row's best point of the bounds found by HiGHS; when it
    says so, the exact solver certifies infeasibility too."""
    P, q, A, b, lo, hi = p
    A = A * scale  # short rows: b out of their reach more often
    bounds = [(v if np.isfinite(v) else None, w if np.isfinite(w) else None) for v, w in zip(lo, hi)]
    gaps = []  # b_i - max A_i z over the bounds, per row (-inf: unbounded)
    for a, bi in zip(A, b):
        res = scipy.optimize.linprog(-a, bounds=bounds, method="highs")
        gaps.append(-np.inf if res.status == 3 else bi + res.fun)
    allowed = tol * (1.0 + np.abs(A).sum(axis=1))
    assume(all(abs(g - t) > 1e-9 for g, t in zip(gaps, allowed)))  # away from the threshold
    out = out_of_reach(A, b, lo, hi, tol)
    assert out == any(g > t for g, t in zip(gaps, allowed)), (gaps, allowed)
    if out:
        assert STATUS[solve_qp(P, q, A, b, lo, hi)[1]] == "infeasible"
