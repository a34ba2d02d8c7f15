r"""Control-affine models :math:`\dot x = f(x) + g(x) u` built from SymPy.

The model is written once symbolically and compiled once (with
common-subexpression elimination) into plain numeric functions. No SymPy work
happens at step time.

Every numeric function accepts a single state of shape ``(n,)`` or a batch of
shape ``(B, n)`` (leading batch axis); inputs likewise ``(m,)`` or ``(B, m)``.

Thesis reference: the control-affine system (2.1).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.linalg
import sympy as sp

from safe_envs.errors import ParameterError, checked_number, float_array
from safe_envs.expm import expm_batch
from safe_envs.kernels import batch_function, rk4_function
from safe_envs.types import Array

__all__ = [
    "ControlAffineModel",
    "Dynamics",
    "ParametricDynamics",
    "compile_vector",
    "compile_scalar_tuple",
    "state_array",
]


def _states_only(exprs: Sequence[sp.Expr], states: Sequence[sp.Symbol], inputs: Sequence[sp.Symbol], what: str) -> None:
    """Raise :class:`ParameterError` when ``exprs`` (f or g of x' = f(x) + g(x) u) hold a symbol that is not a
    state: an input (the model would not be control-affine) or a parameter left symbolic."""
    allowed = set(states)
    for e in exprs:
        extra = sp.sympify(e).free_symbols - allowed
        if extra:
            names = sorted(map(str, extra))
            found = [str(s) for s in inputs if s in extra]
            why = (
                f"inputs {found} in {what} make the model not control-affine (x' = f(x) + g(x) u: f and g are "
                "functions of the states alone)"
                if found
                else "substitute numeric parameters first"
            )
            raise ParameterError(
                f"{what} contains symbols {names} that are not states ({[str(s) for s in states]}): {why}"
            )


def state_array(x: npt.ArrayLike, states: Sequence[sp.Symbol], owner: str, name: str) -> Array:
    """``x`` as floats whose last axis holds ``states`` (one state, or a batch (B, n)); anything else raises
    :class:`ParameterError` naming the states of the ``owner`` (``"model"``, ``"barrier"``) called ``name``."""
    n = len(states)
    if type(x) is np.ndarray and x.dtype == np.float64:  # (the usual case: no message to format)
        a = x
    else:
        a = float_array(x, f"a state of {owner} {name!r}")
    if a.shape[-1:] != (n,):
        raise ParameterError(
            f"a state of {owner} {name!r} has {n} entries {[str(s) for s in states]} (a batch: shape (B, {n})), "
            f"got shape {a.shape}"
        )
    return a


def state_rows(x: npt.ArrayLike, states: Sequence[sp.Symbol], owner: str, name: str, batch: bool) -> Array:
    """``x`` as a C-contiguous (B, n) float array for a compiled loop: a batch (B, n) when ``batch``, else one
    state (n,) (returned as (1, n)). Any other shape raises :class:`ParameterError` naming the states: the
    compiled loops read exactly n entries per row, so a shorter row would be read past its end."""
    if (  # (the usual case, a plant's own state array: nothing to convert or to format)
        type(x) is np.ndarray
        and x.dtype == np.float64
        and x.ndim == (2 if batch else 1)
        and x.shape[-1] == len(states)
        and x.flags.c_contiguous
    ):
        return x if batch else x[None]
    a = state_array(x, states, owner, name)
    if a.ndim != (2 if batch else 1):
        n = len(states)
        raise ParameterError(
            f"{'a batch of states' if batch else 'one state'} of {owner} {name!r} must have shape "
            f"{'(B, ' + str(n) + ')' if batch else '(' + str(n) + ',)'} {[str(s) for s in states]}, got shape {a.shape}"
        )
    return np.ascontiguousarray(a if batch else a[None])


def compile_vector(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol]) -> Callable[..., Array]:
    """Compile expressions into a NumPy function of stacked arguments.

    The returned function takes one array whose last axis holds ``args`` (shape
    ``(k,)`` or ``(B, k)``) and returns an array of shape ``(len(exprs),)`` or
    ``(B, len(exprs))``. Constant entries are broadcast to the batch.
    """
    return VectorFunction(tuple(exprs), tuple(args))


class VectorFunction:
    """The callable of :func:`compile_vector`, pickled as its expressions (lambdified again on loading)."""

    def __init__(self, exprs: tuple[sp.Expr, ...], args: tuple[sp.Symbol, ...]) -> None:
        self.exprs, self.args = exprs, args
        self._fn = lambdified(exprs, args, "numpy")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.exprs, self.args))

    def __call__(self, z: Array) -> Array:
        z = np.asarray(z, dtype=np.float64)
        values = self._fn(*(z.T if z.ndim == 2 else np.moveaxis(z, -1, 0)))
        out = np.empty(z.shape[:-1] + (len(self.exprs),), dtype=np.float64)
        for i, v in enumerate(values):
            out[..., i] = v
        return out


def compile_scalar_tuple(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol]) -> Callable[..., tuple[float, ...]]:
    """Compile expressions into a fast scalar function of floats (``math`` module).

    Used on the hot path of a single environment step: ``fn(*floats)`` returns a
    tuple of floats.
    """
    return lambdified(tuple(exprs), tuple(args), "math")


@lru_cache(maxsize=1024)
def lambdified(exprs: tuple[sp.Expr, ...], args: tuple[sp.Symbol, ...], modules: str) -> Callable[..., Any]:
    """``sympy.lambdify`` of the expressions (with CSE) on ``modules``, once per process: every shield made
    for the same plant and barrier prints the same Lie derivatives."""
    return sp.lambdify(list(args), list(exprs) if modules == "numpy" else exprs, modules=modules, cse=True)


class Dynamics(NamedTuple):
    """The symbolic pieces of a control-affine model: ``x' = f(x) + g(x) u``."""

    states: Sequence[sp.Symbol]
    inputs: Sequence[sp.Symbol]
    f: Sequence[sp.Expr] | sp.Matrix
    g: Sequence[Sequence[sp.Expr]] | sp.Matrix
    name: str


class ParametricDynamics:
    """``x' = f(x, theta) + g(x, theta) u`` compiled once with the parameters as arguments.

    ``dynamics_fn(params)`` is a plant's :class:`Dynamics` builder and ``params``
    its frozen dataclass of parameters: every float field becomes a SymPy
    symbol, so one compiled function serves a batch of plants that each have
    their own parameters (the vector envs' per-env mismatch).
    """

    def __init__(self, dynamics_fn: Callable[[Any], Dynamics], params: Any) -> None:
        self.names: tuple[str, ...] = tuple(
            f.name for f in dataclasses.fields(params) if isinstance(getattr(params, f.name), float)
        )
        syms = [sp.Symbol(f"param_{n}", real=True) for n in self.names]
        d = dynamics_fn(dataclasses.replace(params, **dict(zip(self.names, syms))))
        xdot = sp.Matrix(d.f).reshape(len(d.states), 1) + sp.Matrix(d.g).reshape(
            len(d.states), len(d.inputs)
        ) * sp.Matrix(d.inputs)
        self.n, self.m = len(d.states), len(d.inputs)
        free = xdot.free_symbols
        #: the parameters that enter the dynamics (the others, e.g. safety bounds, do not)
        self.used: tuple[str, ...] = tuple(n for n, s in zip(self.names, syms) if s in free)
        #: the symbolic pieces: x' (n expressions), the states, the inputs, the parameter symbols (as ``names``)
        self.x_dot_expr: list[sp.Expr] = list(xdot)
        self.states, self.inputs, self.symbols = tuple(d.states), tuple(d.inputs), tuple(syms)
        self._fn = batch_function(self.x_dot_expr, d.states, d.inputs, syms)

    def values(self, params: Any) -> tuple[float, ...]:
        """The parameter vector of one parameter dataclass, in the order of ``names``."""
        return tuple(float(getattr(params, n)) for n in self.names)

    def __call__(self, x: Array, u: Array, theta: Array) -> Array:
        """x' for states ``(B, n)``, inputs ``(B, m)`` and parameters ``theta`` ``(B, len(names))``."""
        return self._fn(x, u, theta)


@dataclass(frozen=True)
class _Compiled:
    f: Callable[[Array], Array]
    g_flat: Callable[[Array], Array]
    x_dot: Callable[[Array], Array]
    x_dot_scalar: Callable[..., tuple[float, ...]]
    jac_x: Callable[[Array], Array]
    jac_u: Callable[[Array], Array]


class ControlAffineModel:
    r"""A control-affine model :math:`\dot x = f(x) + g(x) u` (thesis (2.1)).

    Build it with :meth:`from_sympy` (or :meth:`from_linear`). The symbolic
    pieces stay available (``states``, ``inputs``, ``f_expr``, ``g_expr``) for
    the Lie derivatives of :class:`safe_envs.Barrier`; the numeric functions
    are compiled once.

    Parameters
    ----------
    states : sequence of sympy.Symbol, length n
    inputs : sequence of sympy.Symbol, length m
    f : sympy.Matrix, shape (n, 1)
    g : sympy.Matrix, shape (n, m)
    name : str, optional
    state_names, input_names : sequence of str, optional
        Human-readable names (default: the symbol names).
    """

    def __init__(
        self,
        states: Sequence[sp.Symbol],
        inputs: Sequence[sp.Symbol],
        f: sp.Matrix,
        g: sp.Matrix,
        name: str | None = None,
    ) -> None:
        self.states: tuple[sp.Symbol, ...] = tuple(states)
        self.inputs: tuple[sp.Symbol, ...] = tuple(inputs)
        self.f_expr: sp.Matrix = sp.Matrix(f).reshape(len(self.states), 1)
        self.g_expr: sp.Matrix = sp.Matrix(g).reshape(len(self.states), len(self.inputs))
        self.name: str = name or "model"
        syms = self.states + self.inputs
        _states_only(list(self.f_expr), self.states, self.inputs, "f")
        _states_only(list(self.g_expr), self.states, self.inputs, "g")
        xdot = self.f_expr + self.g_expr * sp.Matrix(self.inputs)
        jx = xdot.jacobian(sp.Matrix(self.states))
        ju = xdot.jacobian(sp.Matrix(self.inputs))
        self.x_dot_expr: sp.Matrix = xdot
        self._rk4 = rk4_function(list(xdot), self.states, self.inputs)
        self._c = _Compiled(
            f=compile_vector(list(self.f_expr), self.states),
            g_flat=compile_vector(list(self.g_expr), self.states),
            x_dot=compile_vector(list(xdot), syms),
            x_dot_scalar=compile_scalar_tuple(list(xdot), syms),
            jac_x=compile_vector(list(jx), syms),
            jac_u=compile_vector(list(ju), syms),
        )

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its symbolic definition; the compiled functions are rebuilt on loading (the same code,
        so the same numbers)."""
        return (type(self), (self.states, self.inputs, self.f_expr, self.g_expr, self.name))

    # ------------------------------------------------------------------ build
    @classmethod
    def from_sympy(
        cls,
        states: Sequence[sp.Symbol],
        inputs: Sequence[sp.Symbol],
        f: Sequence[sp.Expr] | sp.Matrix,
        g: Sequence[Sequence[sp.Expr]] | sp.Matrix,
        name: str | None = None,
    ) -> ControlAffineModel:
        """Build a model from SymPy expressions with numeric parameters substituted.

        Parameters
        ----------
        states : sequence of n SymPy symbols.
        inputs : sequence of m SymPy symbols.
        f : n expressions of the states (the drift).
        g : an n-by-m matrix of expressions of the states (the input matrix).
        name : optional label.
        """
        states = tuple(states)
        inputs = tuple(inputs)
        if len(states) == 0 or len(inputs) == 0:
            raise ParameterError(
                f"a model needs at least one state and one input, got {len(states)} states and {len(inputs)} inputs"
            )
        n, m = len(states), len(inputs)
        try:
            fm, gm = sp.Matrix(f), sp.Matrix(g)
        except ValueError as e:  # SymPy's "mismatched dimensions" for ragged rows
            raise ParameterError(f"f must be {n} expressions and g a matrix of {n} rows of {m} entries: {e}") from e
        if fm.shape not in ((n, 1), (1, n)):
            raise ParameterError(f"f must have {n} entries (one per state), got shape {fm.shape}")
        if gm.shape != (n, m):
            if m == 1 and gm.shape in ((1, n),):
                gm = gm.T
            else:
                raise ParameterError(f"g must have shape ({n}, {m}), got {gm.shape}")
        return cls(states, inputs, fm.reshape(n, 1), gm, name=name)

    @classmethod
    def from_dynamics(cls, d: Dynamics) -> ControlAffineModel:
        """Build a model from a plant's :class:`Dynamics` (numeric parameters substituted)."""
        return cls.from_sympy(d.states, d.inputs, d.f, d.g, name=d.name)

    @classmethod
    def from_linear(
        cls,
        A: npt.ArrayLike,
        B: npt.ArrayLike,
        states: Sequence[sp.Symbol],
        inputs: Sequence[sp.Symbol],
        c: npt.ArrayLike | None = None,
        name: str | None = None,
    ) -> ControlAffineModel:
        r"""Build the linear (affine) model :math:`\dot x = A x + c + B u`."""
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
        c = np.zeros(A.shape[0]) if c is None else np.asarray(c, dtype=float)
        x = sp.Matrix(states)
        f = sp.Matrix(A.tolist()) * x + sp.Matrix(c.tolist())
        return cls.from_sympy(states, inputs, f, sp.Matrix(B.tolist()), name=name)

    # ------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(str(s) for s in self.states)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(str(s) for s in self.inputs)

    def __repr__(self) -> str:
        return f"ControlAffineModel(name={self.name!r}, states={self.state_names}, inputs={self.input_names})"

    # ------------------------------------------------------------- numerics
    def as_states(self, x: npt.ArrayLike) -> Array:
        """``x`` as one state (n,) or a batch (B, n) of this model, floats; another shape raises
        :class:`ParameterError` naming the states."""
        return state_array(x, self.states, "model", self.name)

    def _check_u(self, u: npt.ArrayLike) -> Array:
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 0:
            u = u.reshape(1)
        if u.shape[-1:] != (self.m,):
            raise ParameterError(f"input must have last axis {self.m}, got shape {u.shape}")
        return u

    def f(self, x: npt.ArrayLike) -> Array:
        """Drift f(x), shape (n,) or (B, n)."""
        return self._c.f(self.as_states(x))

    def g(self, x: npt.ArrayLike) -> Array:
        """Input matrix g(x), shape (n, m) or (B, n, m)."""
        x = self.as_states(x)
        return self._c.g_flat(x).reshape(x.shape[:-1] + (self.n, self.m))

    def x_dot(self, x: npt.ArrayLike, u: npt.ArrayLike) -> Array:
        """State derivative f(x) + g(x) u, shape (n,) or (B, n)."""
        x = self.as_states(x)
        u = self._check_u(u)
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = np.broadcast_to(x, batch + (self.n,))
        u = np.broadcast_to(u, batch + (self.m,))
        return self._c.x_dot(np.concatenate([x, u], axis=-1))

    def x_dot_batch(self, x: Array, u: Array) -> Array:
        """Batch hot path: states (B, n) and inputs (B, m) as float arrays in, (B, n) out (shapes checked)."""
        z = np.concatenate([x, u], axis=1)
        if x.shape[1] != self.n or z.shape[1] != self.n + self.m:
            raise ParameterError(
                f"x_dot_batch needs states (B, {self.n}) and inputs (B, {self.m}), got {x.shape}, {u.shape}"
            )
        return self._c.x_dot(z)

    def rk4_batch(self, x: Array, u: Array, h: float, steps: int) -> Array:
        """Batch hot path: ``steps`` RK4 steps of ``h`` s from states (B, n), inputs (B, m) held.

        The arithmetic of :func:`safe_envs.integrators.rk4` on :meth:`x_dot_fast`, per row, in one compiled loop.
        Only the shapes are checked (a wrong one raises :class:`ParameterError`; the loop reads n and m
        entries per row); the values are not (NaN in, NaN out).
        """
        if not (
            type(x) is np.ndarray and type(u) is np.ndarray and x.ndim == 2 and u.ndim == 2
            and x.shape[1] == self.n and u.shape == (x.shape[0], self.m)
            and x.dtype == np.float64 and u.dtype == np.float64
        ):  # fmt: skip
            x = state_rows(x, self.states, "model", self.name, batch=True)
            u = float_array(u, "inputs")
            if u.shape != (x.shape[0], self.m):
                raise ParameterError(
                    f"inputs must have shape ({x.shape[0]}, {self.m}) {list(self.input_names)}, got {u.shape}"
                )
        return self._rk4(x, u, np.empty((x.shape[0], 0)), h, steps)

    @property
    def rk4_function(self) -> Any:
        """The :func:`safe_envs.kernels.rk4_function` under :meth:`rk4_batch` (its ``kernel(X, U, P, W, h, steps,
        out)`` called with ``P`` (B, 0) and ``W`` (B, 3 steps, 0) empty), for a compiled function that calls
        it."""
        return self._rk4

    def x_dot_fast(self, x: Sequence[float], u: Sequence[float]) -> tuple[float, ...]:
        """Scalar hot path: floats in, tuple of floats out (no validation)."""
        return self._c.x_dot_scalar(*x, *u)

    def advance(self, x: Array, u: Array, dt: float, substeps: int = 1) -> Array:
        """One control period of ``dt`` s from states (B, n) under held inputs (B, m): :meth:`rk4_batch` with
        ``substeps`` steps (what a discrete model's step is to :class:`safe_envs.discrete.DiscreteModel`)."""
        return self.rk4_batch(x, u, dt / substeps, substeps)

    def linearize(self, x0: npt.ArrayLike, u0: npt.ArrayLike | None = None) -> tuple[Array, Array]:
        r"""Exact Jacobians :math:`A = \partial \dot x/\partial x`, :math:`B = \partial \dot x/\partial u` at (x0, u0).

        Returns
        -------
        A : ndarray, shape (n, n), or (B, n, n) for states (B, n)
        B : ndarray, shape (n, m), or (B, n, m)
        """
        x0 = self.as_states(x0)
        u0 = np.zeros(self.m) if u0 is None else self._check_u(u0)
        batch = np.broadcast_shapes(x0.shape[:-1], u0.shape[:-1])
        z = np.concatenate([np.broadcast_to(x0, batch + (self.n,)), np.broadcast_to(u0, batch + (self.m,))], axis=-1)
        A = self._c.jac_x(z).reshape(batch + (self.n, self.n))
        B = self._c.jac_u(z).reshape(batch + (self.n, self.m))
        return A, B

    def linearized(
        self, x0: npt.ArrayLike | None = None, u0: npt.ArrayLike | None = None, name: str | None = None
    ) -> ControlAffineModel:
        r"""The affine model :math:`\dot x \approx \dot x(x_0,u_0) + A (x-x_0) + B (u-u_0)` as a model."""
        x0 = np.zeros(self.n) if x0 is None else self.as_states(x0)
        u0 = np.zeros(self.m) if u0 is None else self._check_u(u0)
        A, B = self.linearize(x0, u0)
        c = self.x_dot(x0, u0) - A @ x0 - B @ u0
        c[np.abs(c) < 1e-14] = 0.0
        return ControlAffineModel.from_linear(
            A, B, self.states, self.inputs, c=c, name=name or f"{self.name} (linearized)"
        )

    def discretize(
        self, dt: float, x0: npt.ArrayLike | None = None, u0: npt.ArrayLike | None = None
    ) -> tuple[Array, Array]:
        r"""Zero-order-hold discretization of the linearization at (x0, u0).

        :math:`G = e^{A T}`, :math:`H = \int_0^T e^{A s} ds\, B` (thesis (6.16)-(6.17)).

        Returns
        -------
        G : ndarray, shape (n, n)
        H : ndarray, shape (n, m)
        """
        checked_number(dt, "dt (s)", low=0.0, open_low=True)
        x0 = np.zeros(self.n) if x0 is None else x0
        A, B = self.linearize(x0, u0)
        return zoh(A, B, dt)

    def discretize_affine(self, dt: float) -> tuple[Array, Array, Array]:
        r"""ZOH of an affine model :math:`\dot x = A x + c + B u`: :math:`x_{k+1} = G x_k + H u_k + w`.

        Exact when the model is affine in the state (f affine, g constant).
        """
        A, B = self.linearize(np.zeros(self.n), np.zeros(self.m))
        c = self.x_dot(np.zeros(self.n), np.zeros(self.m))
        n = self.n
        Bc = np.concatenate([B, c.reshape(n, 1)], axis=1)
        G, Hc = zoh(A, Bc, dt)
        return G, Hc[:, : self.m], Hc[:, self.m]

    def is_affine(self) -> bool:
        """True when f is affine in the state and g is constant (decided once per expressions)."""
        return _is_affine(tuple(self.f_expr), tuple(self.g_expr), tuple(self.states))


@lru_cache(maxsize=128)
def _is_affine(f: tuple[sp.Expr, ...], g: tuple[sp.Expr, ...], states: tuple[sp.Symbol, ...]) -> bool:
    jac = sp.Matrix(f).jacobian(sp.Matrix(states))
    return all(sp.diff(e, s) == 0 for e in list(jac) + list(g) for s in states)


def zoh(A: npt.ArrayLike, B: npt.ArrayLike, dt: float) -> tuple[Array, Array]:
    """Zero-order-hold discretization of (A, B) over ``dt`` seconds via one matrix exponential.

    ``A`` (..., n, n) and ``B`` (..., n, m) may have leading batch axes (one exponential per matrix):
    a stack is exponentiated in one compiled loop (:func:`safe_envs.expm.expm_batch`, the scaling and
    squaring method SciPy uses, without its per-matrix cost), a single pair by SciPy's ``expm``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape[-2:]
    M = np.zeros(B.shape[:-2] + (n + m, n + m))
    M[..., :n, :n] = A * dt
    M[..., :n, n:] = B * dt
    E = scipy.linalg.expm(M) if M.ndim == 2 else expm_batch(M)
    return E[..., :n, :n], E[..., :n, n:]
