"""ControlAffineModel and Barrier: batches, Jacobians and Lie derivatives against finite differences."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs import Barrier, ControlAffineModel, ParameterError, RelativeDegreeError
from safe_envs.adaptive_cruise import upper_level_model
from safe_envs.barrier import symmetric_limit
from safe_envs.cruise_common import headway_barrier
from safe_envs.furuta import STATES as STATES_F
from safe_envs.furuta import furuta_model, theta1
from safe_envs.maglev import MaglevParams, maglev_barriers, maglev_model, state_from_outputs
from safe_envs.reaction_wheel import ReactionWheelParams, reaction_wheel_barriers, reaction_wheel_model

Case = tuple[ControlAffineModel, tuple[Barrier, ...], Callable[[np.ndarray], np.ndarray], int]


def _rwp_state(z: np.ndarray) -> np.ndarray:
    return np.array([0.08, 2.0, 50.0]) * z[:3]


def _furuta_state(z: np.ndarray) -> np.ndarray:
    return np.array([0.5, 0.06, 2.0, 2.0]) * z[:4]


def _maglev_state(z: np.ndarray) -> np.ndarray:
    r = np.array(MaglevParams().r_rs) + 0.01 * z[:3]
    x = state_from_outputs(r)
    x[3:] = 0.1 * z[3:6]
    return x


def _acc_state(z: np.ndarray) -> np.ndarray:
    return np.array([15.0, 50.0, 15.0]) + np.array([15.0, 40.0, 10.0]) * z[:3]


FURUTA_LIMIT = symmetric_limit(theta1, 0.061, STATES_F, "theta1", "(6.40)")
RWP = reaction_wheel_barriers(ReactionWheelParams())
CASES: dict[str, Case] = {
    "rwp-ecbf": (reaction_wheel_model(), RWP["ecbf"], _rwp_state, 3),
    "rwp-cbf": (reaction_wheel_model(), RWP["cbf"], _rwp_state, 3),
    "rwp-dcbf-linear": (reaction_wheel_model().linearized(), RWP["dcbf"], _rwp_state, 3),
    "furuta": (furuta_model(), FURUTA_LIMIT["quadratic"], _furuta_state, 4),
    "maglev": (maglev_model(), maglev_barriers(MaglevParams()), _maglev_state, 6),
    "acc": (upper_level_model(), (headway_barrier(),), _acc_state, 3),
}

unit = st.floats(-1.0, 1.0, allow_nan=False)


@pytest.mark.parametrize("name", sorted(CASES))
@settings(max_examples=25, deadline=None)
@given(z=st.lists(unit, min_size=6, max_size=6), u=st.lists(unit, min_size=3, max_size=3))
def test_lie_derivatives_match_finite_differences(name: str, z: list[float], u: list[float]) -> None:
    model, barriers, make_state, _ = CASES[name]
    x = make_state(np.array(z))
    uu = np.array(u[: model.m]) * (100.0 if name == "maglev" else 1.0)
    xd = model.x_dot(x, uu)
    eps = 1e-6 / max(1.0, float(np.linalg.norm(xd)))
    for b in barriers:
        r = b.relative_degree(model)
        eta = b.eta(model, x)
        assert eta.shape == (r,)
        assert eta[0] == pytest.approx(float(b.value(x)), rel=1e-12, abs=1e-15)
        dp = b.eta(model, x + eps * xd)
        dm = b.eta(model, x - eps * xd)
        rate = (dp - dm) / (2 * eps)  # d/dt of eta along the dynamics
        expected = np.append(eta[1:], b.lf_r(model, x) + b.lg_lf_r1(model, x) @ uu)
        scale = np.maximum(1.0, np.abs(expected))
        np.testing.assert_allclose(rate / scale, expected / scale, atol=1e-5)


@pytest.mark.parametrize(
    ("name", "index", "degree"),
    [
        ("rwp-ecbf", 0, 2),
        ("rwp-cbf", 0, 1),
        ("rwp-dcbf-linear", 0, 2),
        ("furuta", 0, 2),
        ("maglev", 0, 2),
        ("maglev", 1, 2),
        ("maglev", 2, 2),
        ("acc", 0, 1),
    ],
)
def test_relative_degrees(name: str, index: int, degree: int) -> None:
    model, barriers, _, _ = CASES[name]
    assert barriers[index].relative_degree(model) == degree


@pytest.mark.parametrize("name", sorted(CASES))
def test_batches_equal_single_states(name: str) -> None:
    model, barriers, make_state, _ = CASES[name]
    rng = np.random.default_rng(3)
    X = np.stack([make_state(rng.uniform(-1, 1, 6)) for _ in range(5)])
    U = rng.uniform(-1, 1, (5, model.m))
    np.testing.assert_allclose(model.x_dot(X, U), np.stack([model.x_dot(x, u) for x, u in zip(X, U)]))
    np.testing.assert_allclose(model.g(X), np.stack([model.g(x) for x in X]))
    np.testing.assert_allclose(model.f(X), np.stack([model.f(x) for x in X]))
    for b in barriers:
        np.testing.assert_allclose(b.eta(model, X), np.stack([b.eta(model, x) for x in X]))
        np.testing.assert_allclose(b.lg_lf_r1(model, X), np.stack([b.lg_lf_r1(model, x) for x in X]))
        np.testing.assert_allclose(b.lf_r(model, X), np.array([b.lf_r(model, x) for x in X]))


@pytest.mark.parametrize("name", sorted(CASES))
def test_jacobians_match_finite_differences(name: str) -> None:
    model, _, make_state, _ = CASES[name]
    x0 = make_state(np.full(6, 0.3))
    u0 = np.full(model.m, 0.2)
    A, B = model.linearize(x0, u0)
    eps = 1e-7
    for i in range(model.n):
        e = np.zeros(model.n)
        e[i] = eps * max(1.0, abs(x0[i]))
        col = (model.x_dot(x0 + e, u0) - model.x_dot(x0 - e, u0)) / (2 * e[i])
        np.testing.assert_allclose(A[:, i], col, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(B, model.g(x0), rtol=1e-12)


def test_user_model_and_barrier_double_integrator() -> None:
    x, v, u = sp.symbols("x v u")
    model = ControlAffineModel.from_sympy([x, v], [u], [v, 0], [[0], [1]], name="double integrator")
    wall = Barrier(1 - x, [x, v], name="wall")
    assert wall.relative_degree(model) == 2
    np.testing.assert_allclose(wall.eta(model, [0.5, 2.0]), [0.5, -2.0])
    assert float(wall.lf_r(model, [0.5, 2.0])) == 0.0
    np.testing.assert_allclose(wall.lg_lf_r1(model, [0.5, 2.0]), [-1.0])


def test_barrier_without_relative_degree_raises() -> None:
    x, v, u = sp.symbols("x v u")
    model = ControlAffineModel.from_sympy([x, v], [u], [0, 0], [[0], [1]])
    with pytest.raises(RelativeDegreeError, match="no relative degree"):
        Barrier(1 - x, [x, v], name="unreachable").relative_degree(model)


def test_bad_models_and_barriers_raise_clear_errors() -> None:
    x, v, u, k = sp.symbols("x v u k")
    with pytest.raises(ParameterError, match=r"symbols \['k'\]"):
        ControlAffineModel.from_sympy([x, v], [u], [v, k * x], [[0], [1]])
    with pytest.raises(ParameterError, match="g must have shape"):
        ControlAffineModel.from_sympy([x, v], [u], [v, 0], [[0, 1], [1, 0], [0, 0]])
    with pytest.raises(ParameterError, match="f must have 2 entries"):
        ControlAffineModel.from_sympy([x, v], [u], [v], [[0], [1]])
    with pytest.raises(ParameterError, match="not states"):
        Barrier(1 - k, [x, v])
    model = ControlAffineModel.from_sympy([x, v], [u], [v, 0], [[0], [1]])
    other = Barrier(1 - x, [v, x])
    with pytest.raises(ParameterError, match="states"):
        other.relative_degree(model)
    with pytest.raises(ParameterError, match=r"dt \(s\) must be a finite number > 0"):
        model.discretize(-0.1)
    with pytest.raises(ParameterError, match=r"inputs \['u'\] in f make the model not control-affine"):
        ControlAffineModel.from_sympy([x, v], [u], [v, u**2], [[0], [1]])
    with pytest.raises(ParameterError, match="g a matrix of 2 rows of 1 entries"):  # ragged: SymPy's bare message
        ControlAffineModel.from_sympy([x, v], [u], [v, 0], [[0, 1], [1]])
    wall = Barrier(1 - x, [x, v], name="wall")
    for evaluate in (wall.value, lambda s: wall.eta(model, s), model.f, lambda s: model.linearize(s)):
        with pytest.raises(ParameterError, match=r"has 2 entries \['x', 'v'\] .*got shape \(1,\)"):
            evaluate([0.5])  # a TypeError from the compiled function before
    with pytest.raises(ParameterError, match="must be numbers"):
        wall.value("up")


LAYOUTS = ("c", "fortran", "strided", "float32", "list")


def _laid_out(a: np.ndarray, layout: str) -> object:
    """``a`` (C-contiguous float64) as another array layout or a list, with the same values."""
    if layout == "strided":  # a view of every other column of a wider array
        wide = np.zeros(a.shape[:-1] + (2 * a.shape[-1],))
        wide[..., ::2] = a
        return wide[..., ::2]
    return {"c": a, "fortran": np.asfortranarray(a), "float32": a.astype(np.float32), "list": a.tolist()}[layout]


@settings(max_examples=60, deadline=None)
@given(
    rows=st.integers(1, 3),
    width=st.integers(1, 4),
    batch=st.booleans(),
    layout=st.sampled_from(LAYOUTS),
    bad=st.sampled_from([None, np.nan, np.inf]),
)
def test_the_input_checks_take_a_plant_array_as_it_is_and_anything_else_as_before(
    rows: int, width: int, batch: bool, layout: str, bad: float | None
) -> None:
    """``state_rows`` and ``check_actions`` return C-contiguous float64 arrays of the asked shape: a plant's own
    array as it is (no copy), every other layout converted to the same values; a wrong width raises, and so
    does a non-finite action, whatever the layout."""
    from safe_envs.errors import ActionError
    from safe_envs.model import state_rows
    from safe_envs.vector import check_actions

    states = sp.symbols(f"x0:{width}")
    values = np.arange(rows * width, dtype=np.float64).reshape(rows, width) * 0.5  # (exact in float32 too)
    x = values if batch else values[0]
    out = state_rows(_laid_out(x, layout), states, "model", "m", batch)
    assert out.dtype == np.float64 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, values if batch else values[:1])
    if layout == "c":
        assert np.shares_memory(out, x)
    with pytest.raises(ParameterError, match=f"{width + 1} entries"):
        state_rows(_laid_out(x, layout), (*states, sp.Symbol("z")), "model", "m", batch)
    actions = values.copy()
    if bad is not None:
        actions[-1, -1] = bad
    if bad is None:
        np.testing.assert_array_equal(check_actions(_laid_out(actions, layout), rows, width), actions)
    else:
        with pytest.raises(ActionError, match=f"env {rows - 1}"):
            check_actions(_laid_out(actions, layout), rows, width)
    with pytest.raises(ActionError, match="shape"):
        check_actions(_laid_out(actions, layout), rows + 1, width)
