r"""Discrete-time models :math:`x_{k+1} = F(x_k, u_k)`: any env's own step as the shield's model.

Most Gymnasium envs are maps, not ODEs: ``Pendulum-v1`` is a semi-implicit
Euler step with its speed clipped, ``MountainCarContinuous-v0`` clips its
position. :class:`DiscreteModel` takes such a step as it is, a function of
one state ``(n,)`` and one input ``(m,)`` that returns the next state (one
control period later), clipping and all; nothing needs to be control-affine.
The backup-set shield rolls it out (:mod:`shields.rollout`) and the
backup law is designed on its numerical linearization
(:func:`shields.design_backup`).

The step is compiled with Numba when it can be (a function of NumPy scalars
and arrays usually can; a Numba ``@njit`` function is used as given) and
called as Python otherwise: the same results, at Python's speed.
:class:`StateBarriers` does the same for the safety limits, functions
:math:`h_i(x)` of the state (safe where every :math:`h_i \ge 0`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.errors import ParameterError, float_array, is_integer
from safe_envs.model import state_rows
from safe_envs.types import Array

__all__ = ["DiscreteModel", "StateBarriers", "jit_or_python"]


@lru_cache(maxsize=256)
def jit_or_python(fn: Callable[..., Any], *sizes: int) -> tuple[Callable[..., Any], bool]:
    """``(fn compiled by Numba, True)`` when Numba compiles it for float arrays of ``sizes`` as arguments (a
    Numba dispatcher is taken as it is), else ``(fn, False)``: the caller then runs its loops in Python around
    it. Once per function and sizes in a process (the shields of one env share the compiled code)."""
    example = [np.zeros(k) for k in sizes]
    if isinstance(fn, numba.core.registry.CPUDispatcher):
        fn(*example)
        return fn, True
    try:
        jitted = numba.njit(cache=False)(fn)
        jitted(*example)
    except Exception:  # (Numba cannot type it: a Python object, a closure over one, an unsupported call)
        return fn, False
    return jitted, True


def _n(v: Any, what: str) -> int:
    if not is_integer(v) or int(v) < 1:
        raise ParameterError(f"{what} must be an integer >= 1, got {v!r}")
    return int(v)


class DiscreteModel:
    r""":math:`x_{k+1} = F(x_k, u_k)` over one control period: ``step(x, u) -> x_next``.

    Parameters
    ----------
    step : callable
        ``step(x, u)``: ``x`` float array (n,), ``u`` float array (m,) within the action bounds; returns the
        next state (n,). Clipping inside is allowed. It must not keep state between calls.
    n, m : int
        State and input dimensions.
    name : str
        Shown in errors.
    state_names : sequence of str, optional
        The states' names (default ``x0, x1, ...``), in errors and in the backup set's expression.

    ``compiled`` says whether Numba compiled ``step`` (see the module docstring).
    """

    def __init__(
        self,
        step: Callable[[Array, Array], npt.ArrayLike],
        n: int,
        m: int,
        name: str = "discrete model",
        state_names: Sequence[str] | None = None,
    ) -> None:
        if not callable(step):
            raise ParameterError(f"step must be a function step(x, u) -> x_next, got {step!r}")
        self.n, self.m, self.name = _n(n, "n (the number of states)"), _n(m, "m (the number of inputs)"), str(name)
        labels = [f"x{i}" for i in range(self.n)] if state_names is None else [str(s) for s in state_names]
        if len(labels) != self.n or len(set(labels)) != self.n:
            raise ParameterError(f"state_names must be {self.n} distinct names, got {state_names!r}")
        #: SymPy symbols of the states (the backup law's and backup set's expressions are written in them)
        self.states: tuple[sp.Symbol, ...] = tuple(sp.Symbol(s, real=True) for s in labels)
        self.inputs: tuple[sp.Symbol, ...] = tuple(sp.Symbol(f"u{i}", real=True) for i in range(self.m))
        x0, u0 = np.zeros(self.n), np.zeros(self.m)
        try:
            out = np.asarray(step(x0, u0), dtype=np.float64)
        except Exception as e:
            raise ParameterError(f"step(x, u) of {self.name!r} fails at x = 0, u = 0: {type(e).__name__}: {e}") from e
        if out.shape != (self.n,):
            raise ParameterError(
                f"step(x, u) of {self.name!r} must return the next state, shape ({self.n},), got {out.shape}"
            )
        self.step, self.compiled = jit_or_python(step, self.n, self.m)
        self._rows = _rows_kernel(self.step, self.n) if self.compiled else None

    def __repr__(self) -> str:
        return f"DiscreteModel({self.name!r}, n={self.n}, m={self.m}, compiled={self.compiled})"

    def step_batch(self, x: npt.ArrayLike, u: npt.ArrayLike) -> Array:
        """The next states (B, n) of states ``x`` (B, n) under inputs ``u`` (B, m)."""
        X = state_rows(x, self.states, "model", self.name, batch=True)
        U = np.ascontiguousarray(float_array(u, "inputs u"))
        if U.shape != (X.shape[0], self.m):
            raise ParameterError(f"inputs u must have shape ({X.shape[0]}, {self.m}), got {U.shape}")
        if self._rows is not None:
            return self._rows(X, U)
        return np.array([np.asarray(self.step(X[b], U[b]), dtype=np.float64) for b in range(X.shape[0])]).reshape(
            X.shape
        )

    def advance(self, x: Array, u: Array, dt: float, substeps: int = 1) -> Array:
        """One control period from states (B, n) under held inputs (B, m): :meth:`step_batch` (``dt`` and
        ``substeps`` belong to the step itself)."""
        return self.step_batch(x, u)

    def linearize(self, x_eq: npt.ArrayLike, u_eq: npt.ArrayLike, eps: float = 1e-6) -> tuple[Array, Array]:
        r"""The Jacobians :math:`(\partial F / \partial x, \partial F / \partial u)` at ``(x_eq, u_eq)`` by central
        differences (relative step ``eps``): the discrete linearization :math:`x_{k+1} \approx G x_k + H u_k`."""
        x0 = np.asarray(x_eq, dtype=np.float64).reshape(self.n)
        u0 = np.asarray(u_eq, dtype=np.float64).reshape(self.m)
        z0 = np.concatenate([x0, u0])
        steps = eps * np.maximum(1.0, np.abs(z0))
        Z = np.concatenate([z0 + np.diag(steps), z0 - np.diag(steps)])
        F = self.step_batch(Z[:, : self.n], Z[:, self.n :])
        J = (F[: len(z0)] - F[len(z0) :]).T / (2 * steps)
        return J[:, : self.n], J[:, self.n :]


@lru_cache(maxsize=64)
def _rows_kernel(step: Any, n: int) -> Any:
    """A compiled loop of ``step`` over the rows of (B, n) states and (B, m) inputs."""

    @numba.njit(cache=False)
    def rows(X: Array, U: Array) -> Array:  # pragma: no cover (compiled)
        out = np.empty((X.shape[0], n))
        for b in range(X.shape[0]):
            out[b] = step(X[b], U[b])
        return out

    return rows


class StateBarriers:
    r"""Safety limits :math:`h_i(x) \ge 0` given as functions of the state (one float each).

    ``StateBarriers([lambda x: 0.3 - x[0], lambda x: 0.3 + x[0]], n=2)``. ``values(x)`` is the (k,) array of
    one state and :meth:`batch` the (B, k) array of many; both compiled by Numba when every function can be.
    """

    def __init__(self, functions: Sequence[Callable[[Array], float]], n: int, names: Sequence[str] | None = None):
        fns: list[Any] = list(functions) if isinstance(functions, (list, tuple)) else [functions]
        if not fns or not all(callable(f) for f in fns):
            raise ParameterError(
                f"the barriers of a discrete model are functions h(x) -> float of the state, got {functions!r}"
            )
        self.n = _n(n, "n (the number of states)")
        self.names = tuple(names) if names is not None else tuple(f"h{i}" for i in range(len(fns)))
        x0 = np.zeros(self.n)
        for i, f in enumerate(fns):
            try:
                v = f(x0)
            except Exception as e:
                raise ParameterError(f"barrier {self.names[i]!r} fails at x = 0: {type(e).__name__}: {e}") from e
            if not isinstance(v, (int, float, np.number)) or isinstance(v, (bool, np.bool_)):
                raise ParameterError(f"barrier {self.names[i]!r} must return one float h(x), got {v!r}")
        jitted = [jit_or_python(f, self.n) for f in fns]
        self.compiled = all(ok for _, ok in jitted)
        self.functions = tuple(f for f, _ in jitted)
        self.k = len(fns)
        #: ``values(x) -> (k,)`` of one state
        self.values = _stacked(self.functions, self.compiled)
        self._rows = _barrier_rows(self.values, self.k) if self.compiled else None

    def __len__(self) -> int:
        return self.k

    def batch(self, x: Array) -> Array:
        """The barrier values (B, k) at states (B, n)."""
        X = np.ascontiguousarray(x, dtype=np.float64)
        if self._rows is not None:
            return self._rows(X)
        return np.array([self.values(X[b]) for b in range(X.shape[0])]).reshape(X.shape[0], self.k)

    def __call__(self, x: Array) -> Array:
        return self.batch(x)


@lru_cache(maxsize=64)
def _stacked(fns: tuple[Any, ...], compiled: bool) -> Any:
    """``values(x) -> (k,)``: the functions' values in one array (compiled as a chain of closures, one per
    function, when all compile)."""
    k = len(fns)
    if not compiled:
        return lambda x: np.array([float(f(x)) for f in fns])
    fill = _fill_chain(fns)

    @numba.njit(cache=False)
    def values(x: Array) -> Array:  # pragma: no cover (compiled)
        out = np.empty(k)
        fill(x, out, 0)
        return out

    return values


def _fill_chain(fns: tuple[Any, ...]) -> Any:
    """``fill(x, out, i)``: ``out[i + j] = fns[j](x)`` for every j (a compiled chain, as Numba has no loop over
    a tuple of functions)."""
    first = fns[0]
    if len(fns) == 1:

        @numba.njit(cache=False)
        def last(x: Array, out: Array, i: int) -> None:  # pragma: no cover (compiled)
            out[i] = first(x)

        return last
    rest = _fill_chain(fns[1:])

    @numba.njit(cache=False)
    def fill(x: Array, out: Array, i: int) -> None:  # pragma: no cover (compiled)
        out[i] = first(x)
        rest(x, out, i + 1)

    return fill


@lru_cache(maxsize=64)
def _barrier_rows(values: Any, k: int) -> Any:
    @numba.njit(cache=False)
    def rows(X: Array) -> Array:  # pragma: no cover (compiled)
        out = np.empty((X.shape[0], k))
        for b in range(X.shape[0]):
            out[b] = values(X[b])
        return out

    return rows
