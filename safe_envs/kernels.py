"""Batch kernels: SymPy expressions compiled by Numba into one loop over a batch.

The vector envs and the batched shields evaluate the same few expressions
(the dynamics, the barriers, their Lie derivatives) on thousands of states
per step. As NumPy calls, each expression costs dozens of array operations
and an RK4 step four times that; here each becomes one compiled loop over the
rows, so the per-step cost is one call.

The scalar code of a row is printed by SymPy's Python printer after
common-subexpression elimination: the same text ``lambdify(modules="math")``
runs in the scalar envs, compiled without ``fastmath``, so a row gives the
same floating-point operations as the scalar env (the tests compare both to
1e-9).

Only the leaves are generated, as source text from SymPy (:func:`array_leaf`,
:func:`row_function`); the loops over them (a batch, the RK4 stages of
:func:`rk4_step`) are ordinary Numba code. Kernels are compiled on their first
call and cached per expression tuple for the life of the process.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
import sympy as sp
from numba.np.unsafe.ndarray import to_fixed_tuple
from sympy.printing.pycode import PythonCodePrinter

from safe_envs.errors import ParameterError
from safe_envs.types import Array

__all__ = [
    "batch_function",
    "rk4_function",
    "stage_times",
    "affine_map",
    "affine_row",
    "row_function",
    "array_leaf",
    "compile_kernel",
    "rk4_step",
    "derivative_leaves",
    "compiled_cache_is_warm",
]


_counter = itertools.count()


def _check_symbols(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol]) -> None:
    extra = set().union(*(e.free_symbols for e in exprs)) - set(args) if exprs else set()
    if extra:
        raise ParameterError(
            f"the expressions contain symbols {sorted(map(str, extra))} that are not arguments "
            f"(arguments: {[str(a) for a in args]})"
        )


def _row_source(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol], header: str, loads: Sequence[str]) -> str:
    """The source of a function ``header`` that evaluates ``exprs`` (CSE, the ``math`` printer) and returns them
    as a tuple, the value of ``args[i]`` being named ``a{i}`` (bound by the lines ``loads``)."""
    printer = PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})
    rename = dict(zip(args, sp.symbols([f"a{i}" for i in range(len(args))], real=True)))
    exprs = [sp.sympify(e).xreplace(rename) for e in exprs]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"))
    lines = [header, *(f"    {line}" for line in loads)]
    lines += [f"    {s} = {printer.doprint(e)}" for s, e in subs]
    values = [printer.doprint(sp.Float(e) if e.is_number else e) for e in reduced]
    lines.append(f"    return ({', '.join(values)}{',' if len(values) == 1 else ''})")
    return "\n".join(lines)


def row_function(exprs: Sequence[sp.Expr], args: Sequence[sp.Symbol]) -> Any:
    """A Numba scalar function ``f(*args) -> tuple`` of the expressions (CSE, the ``math`` printer)."""
    arg_names = ", ".join(f"a{i}" for i in range(len(args)))
    return compile_kernel(_row_source(exprs, args, f"def row({arg_names}):", []), "row")


@lru_cache(maxsize=256)
def _array_leaf(
    exprs: tuple[sp.Expr, ...], groups: tuple[tuple[sp.Symbol, ...], ...], shifted: bool, rows: bool
) -> Any:
    ins = [f"z{j}" for j in range(len(groups))]
    at = "b, " if rows else ""
    loads = [f"{z}[{at}{i}]" for z, g in zip(ins, groups) for i in range(len(g))]
    if shifted:  # (the first group at z0 + c * k)
        loads[: len(groups[0])] = [f"z0[{i}] + c * k[{i}]" for i in range(len(groups[0]))]
    head = f"def leaf({'b, ' if rows else ''}{', '.join(ins[:1] + ['k', 'c'] * shifted + ins[1:])}):"
    source = _row_source(exprs, [s for g in groups for s in g], head, [f"a{k} = {v}" for k, v in enumerate(loads)])
    return compile_kernel(source, "leaf", inline=not rows)  # (a row leaf is called with *args: Numba inlines none)


def array_leaf(
    exprs: Sequence[sp.Expr], *groups: Sequence[sp.Symbol], shifted: bool = False, rows: bool = False
) -> Any:
    """A compiled ``leaf(z_0, z_1, ...) -> tuple`` of the expressions' values, each ``z_j`` a 1-D array or a tuple
    whose entries are the symbols of ``groups[j]``: the form in which compiled code (:mod:`shields.rollout`,
    the batch loops below) calls a model's derivative, a law or a barrier on one state. The values come back
    as a tuple, not an array, so that they stay in registers. ``shifted``: ``leaf(z_0, k, c, z_1, ...)``, the
    values at ``z_0 + c * k`` (an RK4 stage, with no array written for it); ``rows``: ``leaf(b, Z_0, ...)``,
    the entries of row ``b`` of 2-D arrays. The arithmetic of :func:`row_function`; cached per expressions for
    the life of the process."""
    key = (tuple(sp.sympify(e) for e in exprs), tuple(tuple(g) for g in groups))
    _check_symbols(key[0], [s for g in key[1] for s in g])
    return _array_leaf(*key, bool(shifted), bool(rows))


def rk4_step(f: Any, fs: Any, n: int) -> Any:
    """One RK4 step as compiled code: ``step(y, u, p, w0, w1, w2, h, h2, h6)`` advances the state ``y`` (n,) in
    place by ``h`` (s; ``h2 = h / 2``, ``h6 = h / 6``), the input ``u`` and the parameters ``p`` held, the
    signals ``w0``, ``w1``, ``w2`` at the stage times t, t + h/2, t + h; ``f(x, u, p, w)`` and ``fs(x, k, c, u,
    p, w)`` (at ``x + c k``) are :func:`array_leaf` leaves of the derivative. The arithmetic of
    :func:`safe_envs.integrators.rk4`, the scalar envs' integrator."""

    @numba.njit(inline="always")
    def step(
        y: Array, u: Any, p: Any, w0: Any, w1: Any, w2: Any, h: float, h2: float, h6: float
    ) -> None:  # pragma: no cover
        k = f(y, u, p, w0)
        l = fs(y, k, h2, u, p, w1)
        m = fs(y, l, h2, u, p, w1)
        q = fs(y, m, h, u, p, w2)
        for i in range(n):
            y[i] = y[i] + h6 * (k[i] + 2 * l[i] + 2 * m[i] + q[i])

    return step


def derivative_leaves(xdot: Sequence[sp.Expr], *groups: Sequence[sp.Symbol]) -> tuple[Any, Any]:
    """The leaves ``(f, fs)`` of :func:`rk4_step` for the derivative ``xdot`` of the symbols ``groups`` (states,
    inputs, parameters, signals)."""
    return array_leaf(xdot, *groups), array_leaf(xdot, *groups, shifted=True)


def compile_kernel(source: str, name: str, inline: bool = False, **namespace: Any) -> Any:
    """Compile the Python function ``name`` defined in ``source`` with Numba (``math`` and ``namespace`` in scope),
    on its first call; ``inline``: inlined into each caller by Numba (no call, and no reference counts for the
    arrays it reads). For the symbolic leaves only: every loop is ordinary code."""
    import math

    ns: dict[str, Any] = {"math": math, **namespace}
    exec(compile(source, f"<shieldgym kernel {next(_counter)}>", "exec"), ns)
    return numba.njit(inline="always")(ns[name]) if inline else numba.njit(ns[name])


@lru_cache(maxsize=256)
def _batch_kernel(exprs: tuple[sp.Expr, ...], groups: tuple[tuple[sp.Symbol, ...], ...]) -> Any:
    leaf, k = array_leaf(exprs, *groups, rows=True), len(exprs)

    @numba.njit
    def kernel(*args: Array) -> None:  # (Z_0, ..., out)  # pragma: no cover (compiled)
        out = args[-1]
        for b in range(out.shape[0]):
            v = leaf(b, *args[:-1])
            for i in range(k):
                out[b, i] = v[i]

    return kernel


def batch_function(exprs: Sequence[sp.Expr], *groups: Sequence[sp.Symbol]) -> BatchFunction:
    """``fn(Z_0, Z_1, ...) -> (B, len(exprs))``: the expressions on B rows, one compiled loop.

    Each ``Z_j`` is a (B, len(groups[j])) array whose columns are the symbols of
    ``groups[j]`` (e.g. states, inputs, parameters); every other symbol is an error.
    """
    return BatchFunction(tuple(sp.sympify(e) for e in exprs), tuple(tuple(g) for g in groups))


class BatchFunction:
    """The callable of :func:`batch_function`; its kernel is compiled on the first call (scalar users never
    pay for it), and it pickles as its expressions."""

    def __init__(self, exprs: tuple[sp.Expr, ...], groups: tuple[tuple[sp.Symbol, ...], ...]) -> None:
        _check_symbols(exprs, [s for g in groups for s in g])
        self.exprs, self.groups = exprs, groups
        self._widths = tuple(len(g) for g in groups)
        self._kernel: Any = None

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.exprs, self.groups))

    @property
    def kernel(self) -> Any:
        """The compiled loop ``kernel(Z_0, ..., out)`` itself (compiled on first use), for a compiled function
        that calls it: no checks of the shapes, which the caller owns."""
        if self._kernel is None:
            self._kernel = _batch_kernel(self.exprs, self.groups)
        return self._kernel

    def __call__(self, *zs: Array) -> Array:
        kernel = self.kernel
        w = self._widths
        if len(zs) == 1 and len(w) == 1:  # (the usual call: one array of states)
            bad = zs[0].ndim != 2 or zs[0].shape[1] != w[0]
        else:
            B = zs[0].shape[0] if zs and zs[0].ndim == 2 else -1
            bad = len(zs) != len(w) or not all(z.shape == (B, k) for z, k in zip(zs, w))
        if bad:
            raise ParameterError(  # (the loop reads exactly these columns: a narrower array would be read past)
                f"expected {len(w)} arrays of shapes {[('B', k) for k in w]} (columns "
                f"{[[str(s) for s in g] for g in self.groups]}), got {[np.shape(z) for z in zs]}"
            )
        out = np.empty((zs[0].shape[0], len(self.exprs)))
        kernel(*zs, out)
        return out


@lru_cache(maxsize=64)
def _rk4_kernel(
    xdot: tuple[sp.Expr, ...],
    states: tuple[sp.Symbol, ...],
    inputs: tuple[sp.Symbol, ...],
    params: tuple[sp.Symbol, ...],
    signals: tuple[sp.Symbol, ...],
) -> Any:
    n, m, p, q = len(states), len(inputs), len(params), len(signals)
    step = rk4_step(*derivative_leaves(xdot, states, inputs, params, signals), n)

    @numba.njit(inline="always")
    def advance(  # pragma: no cover (compiled)
        y: Array, u: Any, pb: Any, Wb: Array, s: int, h: float, h2: float, h6: float
    ) -> None:
        """Step ``s`` of the row, its signals ``Wb[3 s : 3 s + 3]`` at the stage times."""
        w0, w1, w2 = to_fixed_tuple(Wb[3 * s], q), to_fixed_tuple(Wb[3 * s + 1], q), to_fixed_tuple(Wb[3 * s + 2], q)
        step(y, u, pb, w0, w1, w2, h, h2, h6)

    @numba.njit
    def kernel(X: Array, U: Array, P: Array, W: Array, h: float, steps: int, out: Array) -> None:  # pragma: no cover
        h2, h6 = h / 2, h / 6
        for b in range(X.shape[0]):
            y = out[b]
            for i in range(n):
                y[i] = X[b, i]
            u, pb, Wb = to_fixed_tuple(U[b], m), to_fixed_tuple(P[b], p), W[b]
            if steps > 0:  # (the first step outside the loop: one step is straight-line code)
                advance(y, u, pb, Wb, 0, h, h2, h6)
            for s in range(1, steps):
                advance(y, u, pb, Wb, s, h, h2, h6)

    return kernel


def stage_times(t0: Array, h: float, steps: int) -> Array:
    """The times (B, 3 steps) at which RK4 evaluates a derivative: ``t``, ``t + h/2``, ``t + h`` per step,
    with ``t = t0 + i h`` (the arithmetic of :func:`safe_envs.integrators.rk4`), s."""
    return _stage_times(np.ascontiguousarray(t0, dtype=np.float64).reshape(-1), float(h), int(steps))


@numba.njit(cache=True)
def _stage_times(t0: Array, h: float, steps: int) -> Array:
    out = np.empty((t0.shape[0], 3 * steps))
    for b in range(t0.shape[0]):
        for i in range(steps):
            t = t0[b] + i * h
            out[b, 3 * i], out[b, 3 * i + 1], out[b, 3 * i + 2] = t, t + h / 2, t + h
    return out


def rk4_function(
    xdot: Sequence[sp.Expr],
    states: Sequence[sp.Symbol],
    inputs: Sequence[sp.Symbol],
    params: Sequence[sp.Symbol] = (),
    signals: Sequence[sp.Symbol] = (),
) -> RK4Function:
    """``fn(X, U, P, h, steps, W=None) -> X_next``: ``steps`` RK4 steps of ``h`` (s), input held, on every row.

    ``X`` (B, n) states, ``U`` (B, m) inputs, ``P`` (B, p) parameters (columns
    ``params``), ``W`` (B, 3 steps, len(signals)) the values of time-varying
    signals in the derivative at the :func:`stage_times` (omit without signals).
    The arithmetic of :func:`safe_envs.integrators.rk4` (the scalar envs'
    integrator) row by row, fused with the derivative into one loop.
    """
    key = (tuple(sp.sympify(e) for e in xdot), tuple(states), tuple(inputs), tuple(params), tuple(signals))
    _check_symbols(key[0], [*states, *inputs, *params, *signals])
    if len(key[0]) != len(states):
        raise ParameterError(f"rk4_function needs one derivative per state: {len(key[0])} for {len(states)} states")
    return RK4Function(key)


class RK4Function:
    """The callable of :func:`rk4_function`: compiled on the first call, pickled as its expressions."""

    def __init__(self, key: tuple[tuple[Any, ...], ...]) -> None:
        self.key = key
        self._kernel: Any = None

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.key,))

    @property
    def kernel(self) -> Any:
        """The compiled loop ``kernel(X, U, P, W, h, steps, out)`` itself (compiled on first use), for a compiled
        function that calls it: no checks, which the caller owns."""
        if self._kernel is None:
            self._kernel = _rk4_kernel(*self.key)
        return self._kernel

    def __call__(self, X: Array, U: Array, P: Array, h: float, steps: int, W: Array | None = None) -> Array:
        kernel = self.kernel
        if W is None:
            if self.key[4]:
                raise ParameterError(
                    f"this RK4 kernel needs the values W of its signals {[str(s) for s in self.key[4]]}"
                )
            W = np.empty((X.shape[0], 3 * int(steps), 0))
        out = np.empty(X.shape)
        kernel(X, U, P, W, float(h), int(steps), out)
        return out


def affine_map(M: Array, x: npt.ArrayLike, c: npt.ArrayLike | None = None) -> Array:
    """``M x + c`` on the last axis of ``x`` (any leading axes), one compiled loop: M (k, n), x (..., n),
    c (k,) or (..., k). Each row sums ``M[i, 0] x_0 + M[i, 1] x_1 + ...`` in that order, so one state and a
    batch get the same arithmetic (a BLAS product would not)."""
    x = np.asarray(x, dtype=np.float64)
    k, n = M.shape
    lead = x.shape[:-1]
    cs = np.zeros((1, k)) if c is None else np.asarray(c, dtype=np.float64)
    if x.ndim != 2 or cs.ndim > 2:
        x = x.reshape(-1, n)
        cs = np.broadcast_to(cs if c is not None else cs[0], lead + (k,)).reshape(-1, k)
    out = _affine_rows(M, x, cs if cs.ndim == 2 else cs[None, :])
    return out.reshape(lead + (k,))


@numba.njit(cache=True)
def affine_row(M: Array, x: Array, c: Array, out: Array) -> None:
    """``out = M x + c`` for one state, compiled (the sums of :func:`affine_map`)."""
    for i in range(M.shape[0]):
        acc = 0.0
        for j in range(M.shape[1]):
            acc += M[i, j] * x[j]
        out[i] = acc + c[i]


@numba.njit(cache=True)
def _affine_rows(M: Array, x: Array, c: Array) -> Array:
    """Rows of M x + c; ``c`` has one row (shared) or one per state."""
    shared = c.shape[0] == 1
    out = np.empty((x.shape[0], M.shape[0]))
    for b in range(x.shape[0]):
        affine_row(M, x[b], c[0 if shared else b], out[b])
    return out


def compiled_cache_is_warm() -> bool:
    """Whether Numba's cache of the package's compiled loops holds anything (``*.nbi`` files beside the
    sources): False on a fresh install, whose first run compiles them (about a minute)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    return any(any((root / pkg).rglob("*.nbi")) for pkg in ("safe_envs", "shields", "training"))
