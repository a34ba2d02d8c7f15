r"""Barriers :math:`h(x) \ge 0` and their Lie derivatives along a model.

One sign convention for the whole project: the safe set is
:math:`C = \{x : h(x) \ge 0\}` (thesis (2.2)).

For a model :math:`\dot x = f(x) + g(x)u`, the relative degree :math:`r` of
:math:`h` is the number of times it must be differentiated along the dynamics
until the input appears (Definition 3.1). The quantities of the virtual
input-output linearization (3.2)-(3.4) are

* :math:`\eta_b(x) = [h, L_f h, \dots, L_f^{r-1} h]` (3.4),
* :math:`L_f^r h(x)` and :math:`L_g L_f^{r-1} h(x)`, so that
  :math:`h^{(r)} = L_f^r h + L_g L_f^{r-1} h\, u =: \mu_b` (3.2).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.errors import ParameterError, RelativeDegreeError, is_real
from safe_envs.kernels import BatchFunction, batch_function
from safe_envs.model import ControlAffineModel, compile_scalar_tuple, compile_vector, state_array
from safe_envs.types import Array

__all__ = ["Barrier", "BarrierDerivatives", "margin"]


_ZERO_PROBES = 8


def margin(h: npt.ArrayLike) -> Any:
    """The smallest barrier value of each row of ``h`` (..., k): negative when a safety limit is violated.

    A value that is not a number (a diverged state) counts as -inf: such a state is unsafe, not
    safe by default (``nan < 0`` is false)."""
    m = np.min(np.asarray(h, dtype=np.float64), axis=-1)  # (NaN propagates through the min)
    if np.ndim(m) == 0:
        return np.float64(-np.inf) if m != m else m
    if np.isnan(m).any():
        m[np.isnan(m)] = -np.inf
    return m


def _is_identically_zero(expr: sp.Expr, states: Sequence[sp.Symbol], rng: np.random.Generator) -> bool:
    """Decide whether ``expr`` is identically zero.

    Random numeric probes settle the common case (a non-zero value proves it is
    not zero); only expressions that vanish at every probe are simplified.
    """
    expr = sp.sympify(expr)
    if expr == 0:
        return True
    fn = sp.lambdify(list(states), expr, modules="numpy")
    for _ in range(_ZERO_PROBES):
        point = rng.uniform(-0.3, 0.3, size=len(states)) + rng.choice([-1.0, 1.0], len(states)) * 0.05
        with np.errstate(all="ignore"):
            v = complex(fn(*point))
        if np.isfinite(v) and abs(v) > 1e-12:
            return False
    return bool(sp.simplify(expr) == 0)


@dataclass(frozen=True)
class BarrierDerivatives:
    r"""Compiled Lie derivatives of one barrier along one model.

    Attributes
    ----------
    relative_degree : int
        r, with :math:`L_g L_f^{k} h \equiv 0` for k < r-1.
    lie_f : tuple of sympy.Expr
        :math:`(h, L_f h, \dots, L_f^{r} h)`.
    lg_lf : sympy.Matrix, shape (1, m)
        :math:`L_g L_f^{r-1} h`.
    """

    relative_degree: int
    lie_f: tuple[sp.Expr, ...]
    lg_lf: sp.Matrix
    eta: Callable[[Array], Array]
    lf_r: Callable[[Array], Array]
    lg_lf_r1: Callable[[Array], Array]
    #: one state as floats -> (eta_0, ..., eta_{r-1}, L_f^r h, L_g L_f^{r-1} h ...) as floats
    viol_fast: Callable[..., tuple[float, ...]]
    #: states (B, n) -> the same r + 1 + m columns, one compiled loop (the batched shields)
    viol_batch: BatchFunction


class Barrier:
    r"""A safety condition :math:`h(x) \ge 0` given as a SymPy expression of the state.

    Parameters
    ----------
    h : sympy.Expr
        The barrier function of the state symbols.
    states : sequence of sympy.Symbol
        The state symbols, in the order of the model's state vector.
    name : str, optional
        Label used in ``info`` and errors.

    Examples
    --------
    >>> import sympy as sp
    >>> x, v, u = sp.symbols("x v u")
    >>> model = ControlAffineModel.from_sympy([x, v], [u], [v, 0], [[0], [1]])
    >>> wall = Barrier(1 - x, [x, v], name="wall")
    >>> wall.relative_degree(model)
    2
    """

    def __init__(self, h: sp.Expr, states: Sequence[sp.Symbol], name: str | None = None) -> None:
        self.h_expr: sp.Expr = sp.sympify(h)
        self.states: tuple[sp.Symbol, ...] = tuple(states)
        extra = self.h_expr.free_symbols - set(self.states)
        if extra:
            raise ParameterError(
                f"barrier h contains symbols {sorted(map(str, extra))} that are not states "
                f"{[str(s) for s in self.states]}"
            )
        self.name: str = name or str(self.h_expr)
        self._value = compile_vector([self.h_expr], self.states)
        self._value_fast = compile_scalar_tuple([self.h_expr], self.states)
        self._cache: weakref.WeakKeyDictionary[ControlAffineModel, BarrierDerivatives] = weakref.WeakKeyDictionary()

    def __repr__(self) -> str:
        return f"Barrier({self.name!r}: {self.h_expr} >= 0)"

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its expression; the compiled functions are rebuilt on loading."""
        return (type(self), (self.h_expr, self.states, self.name))

    def tightened(self, margin: float) -> Barrier:
        """The barrier ``h(x) - margin`` (same units as h): its safe set lies ``margin`` inside this one.

        A shield that certifies the tightened barrier keeps a margin against model
        mismatch and sampling: the plant may drift up to ``margin`` past the
        certified set before the true limit ``h >= 0`` is crossed.
        """
        if not is_real(margin) or not np.isfinite(margin) or margin < 0:
            raise ParameterError(f"margin must be a finite number >= 0 (units of h), got {margin!r}")
        if margin == 0:
            return self
        return Barrier(self.h_expr - margin, self.states, name=f"{self.name} - {margin:g}")

    # ---------------------------------------------------------------- value
    def _state_array(self, x: npt.ArrayLike) -> Array:
        return state_array(x, self.states, "barrier", self.name)

    def value(self, x: npt.ArrayLike) -> Array:
        """h(x): a float array of shape () for one state or (B,) for a batch."""
        return self._value(self._state_array(x))[..., 0]

    def value_fast(self, x: Sequence[float]) -> float:
        """h(x) of one state as a float (hot path, no validation)."""
        return float(self._value_fast(*x)[0])

    # ------------------------------------------------------------- with model
    def derivatives(self, model: ControlAffineModel) -> BarrierDerivatives:
        """Derive (once per model) and return the compiled Lie derivatives.

        Raises
        ------
        RelativeDegreeError
            If :math:`L_g L_f^k h \\equiv 0` for every k < n (no relative degree).
        ParameterError
            If the model's states are not the barrier's states.
        """
        cached = self._cache.get(model)
        if cached is not None:
            return cached
        self.check_states(model)
        x = sp.Matrix(self.states)
        rng = np.random.default_rng(0)
        lie = [self.h_expr]
        r = None
        lg = None
        for k in range(model.n):
            grad = sp.Matrix([lie[k]]).jacobian(x)
            lg_k = grad * model.g_expr
            if not all(_is_identically_zero(e, self.states, rng) for e in lg_k):
                r = k + 1
                lg = lg_k
                lie.append((grad * model.f_expr)[0])
                break
            lie.append((grad * model.f_expr)[0])
        if r is None or lg is None:
            raise RelativeDegreeError(
                f"barrier {self.name!r} has no relative degree with respect to model "
                f"{model.name!r}: L_g L_f^k h is identically zero for every k < n = {model.n}"
            )
        d = BarrierDerivatives(
            relative_degree=r,
            lie_f=tuple(lie),
            lg_lf=lg,
            eta=compile_vector(lie[:r], self.states),
            lf_r=compile_vector([lie[r]], self.states),
            lg_lf_r1=compile_vector(list(lg), self.states),
            viol_fast=compile_scalar_tuple([*lie[: r + 1], *list(lg)], self.states),
            viol_batch=batch_function([*lie[: r + 1], *list(lg)], self.states),
        )
        self._cache[model] = d
        return d

    def check_states(self, model: ControlAffineModel) -> None:
        """Raise :class:`ParameterError` unless the model's states are the barrier's, in order."""
        if tuple(model.states) != self.states:
            raise ParameterError(
                f"barrier {self.name!r} is written in states {[str(s) for s in self.states]} "
                f"but the model {model.name!r} has states {list(model.state_names)}"
            )

    def relative_degree(self, model: ControlAffineModel) -> int:
        """The relative degree r of h with respect to ``model`` (Definition 3.1)."""
        return self.derivatives(model).relative_degree

    def eta(self, model: ControlAffineModel, x: npt.ArrayLike) -> Array:
        r""":math:`\eta_b(x) = [h, L_f h, \dots, L_f^{r-1} h]` (3.4), shape (r,) or (B, r)."""
        return self.derivatives(model).eta(self._state_array(x))

    def lf_r(self, model: ControlAffineModel, x: npt.ArrayLike) -> Array:
        r""":math:`L_f^r h(x)` of (3.2), shape () or (B,)."""
        return self.derivatives(model).lf_r(self._state_array(x))[..., 0]

    def lg_lf_r1(self, model: ControlAffineModel, x: npt.ArrayLike) -> Array:
        r""":math:`L_g L_f^{r-1} h(x)` of (3.2), shape (m,) or (B, m)."""
        return self.derivatives(model).lg_lf_r1(self._state_array(x))


def symmetric_limit(
    q: sp.Symbol, q_max: float, states: Sequence[sp.Symbol], label: str, eq: str
) -> dict[str, tuple[Barrier, ...]]:
    r"""Barriers for :math:`|q| \le q_{max}`.

    ``"quadratic"``: :math:`q_{max}^2 - q^2` (one barrier; zero gradient at q = 0);
    ``"pair"``: :math:`q_{max} - q` and :math:`q_{max} + q` (two affine barriers).
    ``eq`` names the thesis equation of the quadratic form, for labels.
    """
    return {
        "quadratic": (Barrier(q_max**2 - q**2, states, name=f"{label}_limit {eq}"),),
        "pair": (
            Barrier(q_max - q, states, name=f"{label}_upper"),
            Barrier(q_max + q, states, name=f"{label}_lower"),
        ),
    }
