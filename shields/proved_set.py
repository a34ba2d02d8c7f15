r"""A proved set of certified states: grid cells from which the backup plan is proved, not sampled.

The backup shield (:mod:`shields.backup`) rolls the backup law out from every
candidate's next state until the state enters the backup set :math:`S_B`.
Most of that time is spent far from :math:`S_B`, on states whose rollout
passes anyway. :func:`prove_cells` proves, offline, for every cell of a grid
over the state space, that the backup rollout from *every* state of the cell
passes; the shield's rollout then stops as soon as it enters a proved cell
(its one-step certificate when the candidate's next state is in one).

The proof for a cell :math:`C` with centre :math:`g` (a tube around the
centre's rollout, in the norm :math:`\|z\|_P = \sqrt{z^T P z}` of the backup
set's level set :math:`\{V = z^T P z \le c\}`). Let :math:`x_k` be the
centre's rollout under the clipped backup law (RK4, the shield's own period
and model) and :math:`\delta_k` a bound on :math:`\|y_k - x_k\|_P` for every
:math:`y_0 \in C`: :math:`\delta_0` the cell's radius, and

.. math:: \delta_{k+1} = \max_{\sigma} \|\Psi_x - \Psi_u \,\mathrm{diag}(\sigma) K\|_P\, \delta_k
          + \tfrac12 M_\Psi (1 + \kappa^2)\, \delta_k^2 + \epsilon

with :math:`\Psi_x, \Psi_u` the exact derivatives of the RK4 period at
:math:`x_k` (the variational RK4), :math:`\sigma_i \in \{0, 1\}` the slopes of
the clip an input can take over the ball (both where the ball straddles a
bound: the clip's difference quotient lies in :math:`[0, 1]` and the norm is
convex in it), :math:`\kappa = \|K P^{-1/2}\|_2`, and :math:`M_\Psi` a bound on
the RK4 period's second derivative over a region that holds every ball,
from an interval enclosure (:mod:`mpmath.iv`) of the model's second
derivatives and the recursion of the RK4 stages (:func:`rk4_curvature`).
The cell is proved when, for every :math:`k` until the ball lies in
:math:`S_B` (:math:`\sqrt{V(x_N)} + \delta_N \le \sqrt{c (1 - \text{tol})}`),
every barrier keeps

.. math:: h_i(x_k) - \|\nabla h_i(x_k)\|_{P^{-1}}\, \delta_k - \tfrac12 \|\nabla^2 h_i\|_P\, \delta_k^2
          \ge \text{margin} + \text{tol}

(barriers of constant Hessian: the pendulums' :math:`h = a^2 - \theta^2`),
and the ball stays in the region. Then every state of the cell has a
backup rollout that keeps every barrier :math:`\ge` margin + tol and enters
:math:`S_B` within :math:`N` periods: the rollout from it passes. The
shield counts a cell only when the periods already rolled out plus
:math:`N` fit the horizon, so a rollout that stops at a proved cell passes
exactly when the full rollout does (the actions are the same; only the
reported ``certified_margin`` is the proof's lower bound there).

States a backup law leaves free (cyclic: the Furuta's arm angle, on which
neither the model, the law nor the barriers depend) are left out: the grid
and the proof are over the other states, and hold for any value of the free
ones (``R`` is then k x n, zero at the free states).

Not covered: backup sets given in closed form (the cars), barriers whose
Hessian is not constant, substeps > 1.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mpmath
import numba
import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.errors import ParameterError
from safe_envs.kernels import array_leaf
from safe_envs.types import Array

__all__ = [
    "CellGrid",
    "ProvedCells",
    "prove_cells",
    "interval_bound",
    "rk4_curvature",
    "STORE",
    "load_rows",
    "save_rows",
]

#: the proofs shipped with the package (``make proofs``: :func:`shields.backup.regenerate_proofs`)
STORE = Path(__file__).resolve().parent / "data" / "proved_cells.npz"

iv = mpmath.iv


@dataclasses.dataclass(frozen=True)
class CellGrid:
    r"""A grid of ``counts[i]`` cells over ``[low[i], high[i]]`` of each coordinate :math:`\xi_i` of
    :math:`\xi = R (x - x_{eq})`, :math:`P = R^T R` the backup set's matrix (so a cell's radius in the norm of
    the proof is its half-diagonal)."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    counts: tuple[int, ...]

    def __post_init__(self) -> None:
        n = len(self.low)
        if not (len(self.high) == len(self.counts) == n) or n == 0:
            raise ParameterError(f"a cell grid needs low, high and counts of one length, got {self!r}")
        for lo, hi, k in zip(self.low, self.high, self.counts):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi) or not (isinstance(k, int) and k >= 1):
                raise ParameterError(f"a cell grid needs finite low < high and counts >= 1, got {self!r}")

    @property
    def size(self) -> int:
        return int(np.prod(self.counts))

    @property
    def widths(self) -> Array:
        return (np.array(self.high) - np.array(self.low)) / np.array(self.counts)

    @property
    def strides(self) -> Array:
        """The flat index of cell (i_0, ..., i_{n-1}) is sum(i_j * strides[j]) (C order)."""
        c = np.array(self.counts, dtype=np.int64)
        return np.array([int(np.prod(c[j + 1 :])) for j in range(len(c))], dtype=np.int64)

    def centres(self) -> Array:
        """The cells' centres (size, n), in the order of the flat index."""
        axes = [lo + (np.arange(k) + 0.5) * w for lo, k, w in zip(self.low, self.counts, self.widths)]
        return np.ascontiguousarray(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes)))


@dataclasses.dataclass(frozen=True, eq=False)
class ProvedCells:
    """The proof of :func:`prove_cells`: for each parameter row (V) and cell, the periods ``steps`` (>= 1) the
    proof took to bring the cell's ball into the backup set (-1: not proved) and ``bound``, the proof's lower
    bound on every barrier along the way (units of h; -inf where not proved)."""

    grid: CellGrid
    steps: npt.NDArray[Any]  # (V, size) int32
    bound: Array  # (V, size) float64
    R: Array  # (n, n): the grid's coordinates are R (x - x_eq)
    x_eq: Array  # (n,)
    keys: tuple[str, ...]  # (V,): what each row's proof depends on (:func:`proof_key`)

    def kernel_args(self) -> tuple[Any, ...]:
        """The arrays :data:`shields.rollout.CELLS` of the compiled rollout."""
        g = self.grid
        return (
            np.ascontiguousarray(self.R), np.ascontiguousarray(self.x_eq), np.array(g.low, dtype=float),
            1.0 / g.widths, np.array(g.counts, dtype=np.int64), g.strides,
            np.ascontiguousarray(self.steps, dtype=np.int32), np.ascontiguousarray(self.bound, dtype=np.float64),
        )  # fmt: skip

    def cells_of(self, x: Array) -> Array:
        """The flat cell index of each state (B, n); -1 outside the grid."""
        xi = (np.asarray(x, dtype=float) - self.x_eq) @ self.R.T
        t = np.floor((xi - np.array(self.grid.low)) / self.grid.widths)
        inside = np.all((t >= 0) & (t < np.array(self.grid.counts)), axis=1)
        idx = np.where(inside, (np.where(inside[:, None], t, 0).astype(np.int64) * self.grid.strides).sum(axis=1), -1)
        return idx

    @property
    def fraction(self) -> float:
        """The fraction of the grid's cells proved (over the parameter rows)."""
        return float(np.mean(self.steps >= 0))


def interval_bound(expr: sp.Expr, box: dict[sp.Symbol, tuple[float, float]]) -> float:
    """An upper bound on ``|expr|`` over the box (interval arithmetic, outward rounding: :mod:`mpmath.iv`).

    Supports sums, products, integer and real powers, sin, cos, tan, exp, sqrt of the box's symbols and of
    numbers; anything else raises :class:`ParameterError`."""
    value = _interval(sp.sympify(expr), {s: iv.mpf([lo, hi]) for s, (lo, hi) in box.items()})
    return float(max(abs(value.a), abs(value.b)))


_IV_FUNCTIONS = {sp.sin: iv.sin, sp.cos: iv.cos, sp.tan: iv.tan, sp.exp: iv.exp}


def _interval(e: sp.Expr, env: dict[sp.Symbol, Any]) -> Any:
    if e.is_Symbol:
        if e not in env:
            raise ParameterError(f"interval_bound: no range for {e}")
        return env[e]
    if e.is_Number:
        return iv.mpf(float(e)) if e.is_Float else iv.mpf(sp.Rational(e).p) / iv.mpf(sp.Rational(e).q)
    if e.is_Add:
        out = iv.mpf(0)
        for a in e.args:
            out = out + _interval(a, env)
        return out
    if e.is_Mul:
        out = iv.mpf(1)
        for a in e.args:
            out = out * _interval(a, env)
        return out
    if e.is_Pow:
        base, ex = _interval(e.args[0], env), e.args[1]
        if ex.is_Integer:
            k = int(ex)
            if k < 0:
                if base.a <= 0 <= base.b:
                    raise ParameterError(f"interval_bound: {e.args[0]} can be 0 over the box ({e})")
                return iv.mpf(1) / base ** (-k)
            return base**k
        if ex == sp.Rational(1, 2):
            return iv.sqrt(base)
        raise ParameterError(f"interval_bound: the power {e} is not supported")
    fn = _IV_FUNCTIONS.get(type(e))
    if fn is not None:
        return fn(_interval(e.args[0], env))
    raise ParameterError(f"interval_bound: {type(e).__name__} ({e}) is not supported")


def rk4_curvature(h: float, lipschitz: float, curvature: float) -> float:
    """A bound on the second derivative of one RK4 step of ``h`` (s) with the input held, from bounds on the
    derivative (``lipschitz``) and second derivative (``curvature``) of the right-hand side over the region.

    Stage :math:`k_{i+1} = f(\\xi + c_i h k_i, u)`: :math:`a_{i+1} \\le L (1 + c_i h a_i)`,
    :math:`b_{i+1} \\le M (1 + c_i h a_i)^2 + L c_i h b_i` (chain rule), and the step's is
    :math:`h (b_1 + 2 b_2 + 2 b_3 + b_4) / 6`."""
    a, b = [lipschitz], [curvature]
    for c in (0.5, 0.5, 1.0):
        a_prev, b_prev = a[-1], b[-1]
        a.append(lipschitz * (1 + c * h * a_prev))
        b.append(curvature * (1 + c * h * a_prev) ** 2 + lipschitz * c * h * b_prev)
    return h * (b[0] + 2 * b[1] + 2 * b[2] + b[3]) / 6


def _derivative_bounds(
    xdot: Sequence[sp.Expr],
    states: Sequence[sp.Symbol],
    inputs: Sequence[sp.Symbol],
    region: Sequence[tuple[float, float]],
    u_range: Sequence[tuple[float, float]],
    R: Array,
    pieces: int,
) -> tuple[float, float]:
    """Bounds ``(L, M)`` on the first and second derivatives of :math:`\\tilde f(\\xi, u) = R f(R^{-1}\\xi, u)`
    over the region (the states' box and the inputs' bounds), in the Euclidean norm of :math:`(\\xi, u)`: the
    entrywise magnitudes of the interval enclosures over ``pieces`` sub-boxes per state, transformed with
    :math:`|R|`, :math:`|R^{-1}|` and summed as Frobenius norms (each bounds its spectral norm)."""
    n, m = len(states), len(inputs)
    vars_ = [*states, *inputs]
    jac = [[sp.diff(f, v) for v in vars_] for f in xdot]
    hess = [[[sp.diff(d, v) for v in vars_] for d in row] for row in jac]
    J_abs = np.zeros((n, n + m))
    H_abs = np.zeros((n, n + m, n + m))
    edges = [np.linspace(lo, hi, pieces + 1) for lo, hi in region]
    for idx in itertools.product(range(pieces), repeat=n):
        box = {s: (edges[i][j], edges[i][j + 1]) for i, (s, j) in enumerate(zip(states, idx))}
        box.update({s: u_range[i] for i, s in enumerate(inputs)})
        for k in range(n):
            for a in range(n + m):
                if jac[k][a] != 0:
                    J_abs[k, a] = max(J_abs[k, a], interval_bound(jac[k][a], box))
                for b in range(a, n + m):
                    if hess[k][a][b] != 0:
                        H_abs[k, a, b] = H_abs[k, b, a] = max(H_abs[k, a, b], interval_bound(hess[k][a][b], box))
    T = np.zeros((n + m, n + m))
    T[:n, :n] = np.abs(np.linalg.inv(R))
    T[n:, n:] = np.eye(m)
    Rabs = np.abs(R)
    L = float(np.linalg.norm(Rabs @ J_abs @ T))
    M = math.sqrt(sum(np.linalg.norm(T.T @ np.tensordot(Rabs[k], H_abs, axes=1) @ T) ** 2 for k in range(n)))
    return L, M


@numba.njit(cache=True)
def _p_norm(N: Array, R: Array, Rinv: Array) -> float:
    """:math:`\\|N\\|_P = \\|R N R^{-1}\\|_2` (``P = R^T R``), with a relative allowance for round-off."""
    S = R @ N @ Rinv
    ev = np.linalg.eigvalsh(S.T @ S)
    return math.sqrt(max(ev[-1], 0.0)) * (1.0 + 1e-12) + 1e-15


@functools.lru_cache(maxsize=16)
def _prover(xdot: tuple[sp.Expr, ...], states: tuple[sp.Symbol, ...], inputs: tuple[sp.Symbol, ...],
            barriers: tuple[sp.Expr, ...]) -> Any:  # fmt: skip
    """The compiled prover of :func:`prove_cells` for one model and its barriers: ordinary code closed over the
    leaves (:func:`safe_envs.kernels.array_leaf`) of the model's derivative and its Jacobian, and of the
    barriers and their gradients."""
    n, m, nb = len(states), len(inputs), len(barriers)
    f = array_leaf(xdot, states, inputs)
    jac = array_leaf([sp.diff(e, v) for e in xdot for v in [*states, *inputs]], states, inputs)
    hb = array_leaf(barriers, states)
    gb = array_leaf([sp.diff(b, s) for b in barriers for s in states], states)
    cs, ws = (0.0, 0.5, 0.5, 1.0), (1.0, 2.0, 2.0, 1.0)  # (RK4's stage offsets and weights)

    @numba.njit(parallel=True, cache=False)
    def prove(X0, delta0, R, Rinv, Pinv_diag, K, u_eq, x_eq, low, high, kappa_rows, kappa, m_psi, h_curv, c_level,  # type: ignore[no-untyped-def]  # pragma: no cover
              region_lo, region_hi, dt, horizon, thr_h, tol, steps, bound):  # fmt: skip
        for b in numba.prange(X0.shape[0]):
            x = X0[b].copy()
            delta = delta0
            worst = np.inf
            proved = -1
            Jx = np.empty((n, n))
            Ju = np.empty((n, m))
            for k in range(horizon + 1):
                ok = True
                for i in range(n):  # (the ball must stay in the region of the curvature bound)
                    r = delta * math.sqrt(Pinv_diag[i])
                    if not (x[i] - r >= region_lo[i] and x[i] + r <= region_hi[i]):
                        ok = False
                if not ok:
                    break
                hv, gv = hb(x), gb(x)
                for j in range(nb):
                    gn = 0.0  # ||grad h||_(P^-1) = ||R^-T grad h||
                    for a in range(n):
                        s = 0.0
                        for q in range(n):
                            s += Rinv[q, a] * gv[j * n + q]
                        gn += s * s
                    lower = hv[j] - math.sqrt(gn) * delta - 0.5 * h_curv[j] * delta * delta
                    if lower < worst:
                        worst = lower
                    if not lower >= thr_h:
                        ok = False
                if not ok:
                    break
                V = 0.0
                for a in range(n):
                    s = 0.0
                    for q in range(n):
                        s += R[a, q] * (x[q] - x_eq[q])
                    V += s * s
                if k >= 1 and math.sqrt(V) + delta <= math.sqrt(c_level * (1.0 - 2.0 * tol)):
                    proved = k
                    break
                if k == horizon:
                    break
                # the backup input, and the clip's slopes over the ball
                u = np.empty(m)
                lo_s = np.empty(m)
                hi_s = np.empty(m)
                for i in range(m):
                    v = u_eq[i]
                    for q in range(n):
                        v -= K[i, q] * (x[q] - x_eq[q])
                    u[i] = min(max(v, low[i]), high[i])
                    r = kappa_rows[i] * delta
                    lo_s[i] = 1.0 if (v - r > low[i] and v + r < high[i]) else 0.0
                    hi_s[i] = 0.0 if (v + r <= low[i] or v - r >= high[i]) else 1.0
                # one RK4 period and its exact derivatives (the variational RK4)
                xn = np.empty(n)
                dX = np.zeros((n, n))
                dU = np.zeros((n, m))
                Sx = np.zeros((n, n))
                Su = np.zeros((n, m))
                kk = np.zeros(n)
                for stage in range(4):
                    c = cs[stage] * dt
                    xs = x + c * kk
                    kv, jv = f(xs, u), jac(xs, u)
                    for a in range(n):
                        for q in range(n):
                            Jx[a, q] = jv[a * (n + m) + q]
                        for q in range(m):
                            Ju[a, q] = jv[a * (n + m) + n + q]
                    # d k_stage / dx = Jx (I + c dK_prev), d k_stage / du = Jx c dU_prev + Ju
                    nX = Jx @ (np.eye(n) + c * dX)
                    nU = Jx @ (c * dU) + Ju
                    dX = nX
                    dU = nU
                    for a in range(n):
                        kk[a] = kv[a]
                    Sx += ws[stage] * dX
                    Su += ws[stage] * dU
                    if stage == 0:
                        xn[:] = ws[stage] * kk
                    else:
                        xn += ws[stage] * kk
                Psx = np.eye(n) + dt / 6.0 * Sx
                Psu = dt / 6.0 * Su
                growth = 0.0
                for combo in range(2**m):
                    N = Psx.copy()
                    for i in range(m):
                        sig = hi_s[i] if (combo >> i) & 1 else lo_s[i]
                        if sig != 0.0:
                            for a in range(n):
                                for q in range(n):
                                    N[a, q] -= Psu[a, i] * sig * K[i, q]
                    g = _p_norm(N, R, Rinv)
                    if g > growth:
                        growth = g
                x = x + dt / 6.0 * xn
                delta = growth * delta + 0.5 * m_psi * (1.0 + kappa * kappa) * delta * delta + 1e-13 * (1.0 + delta)
            steps[b] = proved
            bound[b] = worst if proved >= 0 else -np.inf

    return prove


@dataclasses.dataclass(frozen=True, eq=False)
class BackupProblem:
    """What a proof of cells is about: the rollout dynamics ``xdot`` (SymPy, of ``states``, ``inputs`` and the
    parameters ``params``), the backup ``law`` (a :class:`safe_envs.backup.BackupLaw` with a gain), the
    ``barriers`` (expressions of the states), the backup set :math:`\\{(x - x_{eq})^T P (x - x_{eq}) \\le c\\}`,
    the action bounds, the control period ``dt`` (s) with its RK4 ``substeps``, and the shield's ``margin`` and
    ``tol`` (units of h)."""

    xdot: tuple[sp.Expr, ...]
    states: tuple[sp.Symbol, ...]
    inputs: tuple[sp.Symbol, ...]
    params: tuple[sp.Symbol, ...]
    law: Any
    barriers: tuple[sp.Expr, ...]
    P: Array
    c: float
    low: Array
    high: Array
    dt: float
    substeps: int
    margin: float
    tol: float

    def key(self, theta_row: Array, grid: CellGrid) -> str:
        """:func:`proof_key` of the proof at one parameter row (the horizon is not part of it: the shield counts
        a cell only when its periods fit its own horizon)."""
        sub = {s: sp.Float(float(val)) for s, val in zip(self.params, theta_row)}
        return proof_key(
            [str(sp.sympify(e).xreplace(sub)) for e in self.xdot], [str(s) for s in self.states],
            [str(s) for s in self.inputs], self.law.x_eq, self.law.u_eq, self.law.K, [str(b) for b in self.barriers],
            np.asarray(self.P), float(self.c), np.asarray(self.low), np.asarray(self.high), float(self.dt),
            float(self.margin), float(self.tol), grid.low, grid.high, [str(k) for k in grid.counts],
        )  # fmt: skip


def prove_cells(
    problem: BackupProblem,
    theta: Array,
    horizon: int,
    grid: CellGrid,
    pieces: int = 4,
    region: tuple[Sequence[float], Sequence[float]] | None = None,
    only: Array | None = None,
) -> ProvedCells:
    """Prove the cells of ``grid`` for ``problem`` at each parameter row of ``theta`` (V, p) (see the module
    docstring).

    Raises :class:`ParameterError` when a cell that meets the backup set is not proved (the backup set is then
    not proved recurrent); ``only``: prove these flat cell indices alone (the others -1; no such check).
    ``pieces``: sub-boxes per state of the interval bounds; ``region``: the states' box of the bounds
    (default the grid's, a quarter wider on each side); ``horizon``: the most periods a proof may take."""
    xdot, states, inputs, params, law = problem.xdot, problem.states, problem.inputs, problem.params, problem.law
    barriers, P, c, low, high, dt = problem.barriers, problem.P, problem.c, problem.low, problem.high, problem.dt
    substeps, margin, tol = problem.substeps, problem.margin, problem.tol
    if substeps != 1:
        raise ParameterError(f"the proof of cells takes one RK4 step per period (substeps 1), got {substeps}")
    if law.gain is None:
        raise ParameterError("the proof of cells needs a linear backup law (a gain)")
    # (the states the law leaves free are cyclic: the proof is on the others, and holds for any value of them)
    keep = law.kept_states(states, [*xdot, *barriers])
    states, inputs, xdot = tuple(states[i] for i in keep), tuple(inputs), tuple(xdot[i] for i in keep)
    P = np.asarray(P, dtype=float)[np.ix_(keep, keep)]
    n, m = len(states), len(inputs)
    if len(grid.low) != n:
        raise ParameterError(f"the grid has {len(grid.low)} coordinates; the backup set bounds {n} states")
    h_curv = []
    for b in barriers:
        H = sp.hessian(sp.sympify(b), states)
        if any(sp.sympify(e).free_symbols for e in H):
            raise ParameterError(f"the proof of cells needs barriers of constant Hessian, got {b}")
        h_curv.append(np.asarray(H, dtype=float))
    P = 0.5 * (P + P.T)
    R_full = level_set_factor(problem.P)  # (the shield's own factor: a stored proof is found by it)
    R = np.ascontiguousarray(R_full[:, keep])
    if R.shape != (n, n):
        raise ParameterError("the proof of cells needs P positive definite on the states the law does not leave free")
    Rinv = np.linalg.inv(R)
    curv = np.array([float(np.max(np.abs(np.linalg.eigvalsh(Rinv.T @ H @ Rinv)))) for H in h_curv])
    K = np.ascontiguousarray(law.K[:, keep])
    kappa_rows = np.array([float(np.linalg.norm(K[i] @ Rinv)) for i in range(m)])
    kappa = float(np.linalg.norm(K @ Rinv, 2))
    if region is None:  # (the box of the grid's states, a quarter wider on each side)
        reach = np.abs(Rinv) @ np.maximum(np.abs(grid.low), np.abs(grid.high)) * 1.25
        x_eq_k = np.asarray(law.x_eq, dtype=float)[keep]
        region_lo, region_hi = x_eq_k - reach, x_eq_k + reach
    else:
        region_lo, region_hi = np.asarray(region[0], dtype=float), np.asarray(region[1], dtype=float)
    w = region_hi - region_lo
    x_eq, u_eq = np.asarray(law.x_eq, dtype=float)[keep], np.asarray(law.u_eq, dtype=float)
    cells = np.arange(grid.size) if only is None else np.asarray(only, dtype=np.int64)
    xi_centres = grid.centres()
    centres = np.ascontiguousarray(x_eq + xi_centres[cells] @ Rinv.T)
    delta0 = float(np.linalg.norm(0.5 * grid.widths)) * (1 + 1e-9) + 1e-12
    V = theta.shape[0]
    steps = np.full((V, grid.size), -1, dtype=np.int32)
    bound = np.full((V, grid.size), -np.inf)
    # the bounds hold over a larger box, which holds every RK4 stage of a ball in the region
    outer = list(zip(region_lo - 0.25 * w, region_hi + 0.25 * w))
    for v in range(V):
        sub = {s: sp.Float(float(val)) for s, val in zip(params, theta[v])}
        xd = tuple(sp.sympify(e).xreplace(sub) for e in xdot)
        box = {**{s: r for s, r in zip(states, outer)}, **{s: (lo, hi) for s, lo, hi in zip(inputs, low, high)}}
        for i, e in enumerate(xd):
            if not dt * interval_bound(e, box) <= 0.25 * w[i]:
                raise ParameterError(f"the proof of cells needs dt * |dx_{i}/dt| <= a quarter of the region's width")
        L, M = _derivative_bounds(xd, states, inputs, outer, list(zip(low, high)), R, pieces)
        m_psi = rk4_curvature(dt, L, M)
        prove = _prover(xd, states, inputs, tuple(sp.sympify(b) for b in barriers))
        s_v = np.empty(len(cells), dtype=np.int64)
        b_v = np.empty(len(cells))
        prove(
            centres, delta0, R, Rinv, np.diag(np.linalg.inv(P)).copy(), K, u_eq, x_eq, np.asarray(low, float),
            np.asarray(high, float), kappa_rows, kappa, m_psi, curv, float(c), region_lo, region_hi, float(dt),
            int(horizon), float(margin + 2 * tol), float(tol), s_v, b_v,
        )  # fmt: skip
        steps[v, cells], bound[v, cells] = s_v, b_v
    keys = tuple(problem.key(theta[v], grid) for v in range(V))
    meets = np.linalg.norm(xi_centres, axis=1) - delta0 <= math.sqrt(c)
    for v in range(V if only is None else 0):
        missing = int(np.sum(meets & (steps[v] < 0)))
        if missing:
            raise ParameterError(
                f"the backup set is not proved recurrent at parameter row {v}: {missing} of the {int(meets.sum())} "
                "cells that meet it are not proved (a finer grid, or a smaller backup set)"
            )
    return ProvedCells(grid, steps, bound, R_full, np.asarray(law.x_eq, dtype=float), keys)


def level_set_factor(P: Array) -> Array:
    """:math:`R` with :math:`P = R^T R` (``P`` symmetrized first), of shape (k, n): upper triangular on the k
    states with a positive diagonal entry of ``P`` (all but those a backup law leaves free), zero on the
    others. The grid's coordinates are :math:`R (x - x_{eq})`, where the P-norm of the proof is the
    Euclidean one."""
    P = np.asarray(P, dtype=np.float64)
    P = 0.5 * (P + P.T)
    keep = np.flatnonzero(np.diagonal(P) > 0)
    R = np.zeros((keep.size, P.shape[0]))
    R[:, keep] = np.linalg.cholesky(P[np.ix_(keep, keep)]).T
    return R


def proof_key(*parts: Any) -> str:
    """A digest of what a proof depends on (expressions, numbers to 10 significant digits, the grid), to match
    a stored proof to a shield."""

    def text(p: Any) -> str:
        if isinstance(p, (np.ndarray, float, np.floating)):
            return "[" + ",".join(format(float(v), ".10g") for v in np.ravel(p)) + "]"
        if isinstance(p, (tuple, list)):
            return "(" + ",".join(text(e) for e in p) + ")"
        return str(p)

    return hashlib.sha256("|".join(text(p) for p in parts).encode()).hexdigest()[:20]


def load_rows(keys: Sequence[str], grid: CellGrid, R: Array, x_eq: Array, path: Path = STORE) -> ProvedCells | None:
    """The stored proofs of the rows ``keys`` (rows without one are -1), or None when none is stored."""
    if not path.exists():
        return None
    with np.load(path) as z:
        if not any(f"{k}.steps" in z.files for k in keys):
            return None
        steps = np.full((len(keys), grid.size), -1, dtype=np.int32)
        bound = np.full((len(keys), grid.size), -np.inf)
        for v, k in enumerate(keys):
            if f"{k}.steps" in z.files:
                steps[v], bound[v] = z[f"{k}.steps"], z[f"{k}.bound"]
    return ProvedCells(grid, steps, bound, np.asarray(R, dtype=float), np.asarray(x_eq, dtype=float), tuple(keys))


def save_rows(cells: ProvedCells, path: Path = STORE) -> None:
    """Add the rows of ``cells`` to the store (steps as int16; the bounds as float32 rounded down, so the
    stored bound is still a lower bound)."""
    data: dict[str, Any] = {}
    if path.exists():
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
    for v, k in enumerate(cells.keys):
        b32 = cells.bound[v].astype(np.float32)
        b32 = np.where(b32.astype(np.float64) > cells.bound[v], np.nextafter(b32, np.float32(-np.inf)), b32)
        data[f"{k}.steps"] = cells.steps[v].astype(np.int16)
        data[f"{k}.bound"] = b32
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **data)
