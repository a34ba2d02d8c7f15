r"""Solvers of the shield problem: project the agent's action onto the certified set.

.. math::

    u^* = \arg\min_u \|u - u_{agent}\|^2 \quad \text{s.t.} \quad A u \ge b,\; u_{lo} \le u \le u_{hi}

(the objective :math:`u^Tu - 2u_{no}^Tu` of (2.18), (3.9), (4.6), (4.20), (5.7)).
Four solvers, chosen by name:

``"active_set"`` (the default)
    the dual active-set method of Goldfarb and Idnani (:mod:`shields.active_set`), compiled: the exact
    optimum in finitely many steps, or a certificate that the rows are infeasible, with no tolerance to
    tune and no library call; its batch runs in one compiled loop.
``"osqp"``
    OSQP, one workspace per problem shape set up once and updated (``update``) every step, warm-started,
    polished; its answer is OSQP's, within its tolerances (``eps_abs``, ``eps_rel``).
``"hildreth"``
    Hildreth's dual coordinate procedure (Hildreth 1957, the thesis's embedded solver), compiled,
    batched; a problem with a row that no action within the bounds satisfies is infeasible without a
    sweep, and a problem whose sweeps run out without holding is infeasible.
``"explicit"``
    the closed-form projection (2.19), (3.10), (4.21) for one row; exact with bounds for a scalar input,
    on any number of rows.

The solvers share everything but the QP (:mod:`shields.projection`): the check of the agent's action, the
scaling, the restoration below (solved exactly, by the active-set method, whichever the solver) and the
snap onto the rows.

Infeasibility. When the rows and the bounds cannot all hold, the solvers solve
the restoration problem

.. math::

    \min_{u,\sigma} \|u - u_{agent}\|^2_{s} + \rho\,\|\sigma\|^2 \quad \text{s.t.}\quad
    \hat A u + \sigma \ge \hat b,\; \sigma \ge 0,\; u_{lo} \le u \le u_{hi},

whose solution is the bounded action that (nearly) minimizes the violation of
the rows, with :data:`SLACK_WEIGHT` :math:`\rho = 10^6` on rows normalized to unit
norm and actions scaled to [-1, 1] by their bounds (the correction then costs
at most 4 per unit of scaled action). The result says ``feasible=False``.

Numerics. Actions are scaled by their bounds and every row is divided by its
norm before solving: the maglev rows have coefficients of 1e-5 per unit of
input, for which OSQP reports false infeasibility unscaled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np
import numpy.typing as npt
import scipy.sparse as sps

from safe_envs.errors import ParameterError, is_integer, is_real
from safe_envs.types import AnyArray, Array, BoolArray, IntArray
from shields import projection
from shields.active_set import restore_qp_batch, solve_qp_batch
from shields.hildreth import QP_STATUS as HILDRETH_STATUS
from shields.hildreth import hildreth
from shields.hildreth import qp as hildreth_qp
from shields.problem import feasible, held_batch, row_violations_batch, snap

__all__ = [
    "Solution",
    "Solver",
    "ActiveSetSolver",
    "OSQPSolver",
    "HildrethSolver",
    "ExplicitSolver",
    "make_solver",
    "hildreth",
    "SOLVERS",
    "SLACK_WEIGHT",
]


SLACK_WEIGHT = 1.0e6
#: a row whose (scaled) norm is below this is "input-free": 0 >= b
ROW_NORM_EPS = 1e-12
#: an input-free row 0 >= b holds when b is below this
INPUT_FREE_TOL = 1e-12
#: tolerance (scaled action units along the row normal) to call a solution feasible
FEASIBILITY_TOL = 1e-7


@dataclass
class Solution:
    """What a solver returns for one problem.

    Attributes
    ----------
    u : (m,) certified action (physical units), within the bounds.
    feasible : whether every row holds (within :data:`FEASIBILITY_TOL`, scaled units).
    status : solver status text.
    slack : (k,) violation of each row, ``max(0, b_i - A_i u) / ||A_i||`` (units of u).
    iterations : solver iterations (0 for the closed form).
    """

    u: Array
    feasible: bool
    status: str
    slack: Array
    iterations: int = 0


@dataclass(frozen=True)
class _BoundScaling:
    """z = (u - c) / s maps finite bounds to [-1, 1]; the objective weight is w = s^2 / max s^2."""

    #: the objective's diagonal ``2 w``
    P: Array
    #: the rows ``lo, hi, c, s, zlo, zhi`` (6, m), as :func:`shields.projection.prepare` reads them
    packed: Array


def _bound_scaling(lo: Array, hi: Array) -> _BoundScaling:
    finite = np.isfinite(lo) & np.isfinite(hi)
    lo_f, hi_f = np.where(finite, lo, 0.0), np.where(finite, hi, 0.0)
    c = 0.5 * (lo_f + hi_f)
    s = np.where(finite & (hi > lo), 0.5 * (hi_f - lo_f), 1.0)
    w = s**2 / np.max(s**2)
    zlo = np.where(np.isfinite(lo), (lo - c) / s, -np.inf)
    zhi = np.where(np.isfinite(hi), (hi - c) / s, np.inf)
    packed = np.ascontiguousarray(np.vstack([lo, hi, c, s, zlo, zhi]), dtype=np.float64)
    return _BoundScaling(np.diag(2.0 * w), packed)


def row_violation(u: Array, A: Array, b: Array) -> Array:
    """max(0, b_i - A_i u) / ||A_i|| per row (units of u); input-free rows give max(0, b_i). Any leading
    batch axes: u (..., m), A (..., k, m), b (..., k)."""
    A = np.asarray(A, dtype=np.float64)
    k, m = A.shape[-2:]
    lead = np.broadcast_shapes(np.shape(u)[:-1], A.shape[:-2], np.shape(b)[:-1])
    flat = [np.ascontiguousarray(np.broadcast_to(v, lead + shape)).reshape((-1,) + shape)
            for v, shape in ((u, (m,)), (A, (k, m)), (b, (k,)))]  # fmt: skip
    return row_violations_batch(*flat, ROW_NORM_EPS).reshape(lead + (k,))


#: a row violated by at most this (relative to the row's scale) after a solve is round-off: see snap_to_rows
SNAP_TOL = 1e-9


def snap_to_rows(u: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, BoolArray, Array]:
    r"""Solved actions (B, m) with the round-off of the scaled coordinates removed from their active rows.

    A solver works in :math:`z = (u - c)/s`; mapped back, an action on an active row can miss it by an ulp
    (ACC at h = 0: 4.4e-16 where the row requires u <= 0), which the next-sample check then reports as
    unsafe. The rule of every solver: a row violated by at most :data:`SNAP_TOL` of its scale
    (:math:`|b| + \|a\| \|u\| + 1`) gets the closed form's step onto it,
    :math:`u \leftarrow u + \max(0, b - a u)/\|a\|^2 a^T`, then the bounds. Returns ``(u, moved, slack)``:
    the actions (a copy), which of them moved and, for those, their largest row violation.
    """
    out = np.ascontiguousarray(u, dtype=np.float64).copy()
    moved, slack = _snap_rows(out, _f64(A), _f64(b), _f64(lo), _f64(hi), SNAP_TOL, ROW_NORM_EPS)
    return out, moved, slack


@numba.njit(cache=True)
def _clip_rows(u: Array, lo: Array, hi: Array) -> tuple[Array, npt.NDArray[np.bool_]]:
    """:func:`in_bounds` of a batch (B, m) in one loop, and which rows it changed (NaN stays NaN)."""
    out = u.copy()
    outside = np.zeros(u.shape[0], dtype=np.bool_)
    for p in range(u.shape[0]):
        for j in range(u.shape[1]):
            if u[p, j] < lo[j]:
                out[p, j] = lo[j]
                outside[p] = True
            elif u[p, j] > hi[j]:
                out[p, j] = hi[j]
                outside[p] = True
    return out, outside


@numba.njit(cache=True)
def _snap_rows(
    u: Array, A: Array, b: Array, lo: Array, hi: Array, tol: float, eps: float
) -> tuple[npt.NDArray[np.bool_], Array]:
    """:func:`snap_to_rows` in place, one compiled loop over the problems (:func:`shields.problem.snap`);
    returns which moved and, for those, the largest row violation after the step (:func:`row_violation`'s
    units)."""
    B = A.shape[0]
    moved = np.zeros(B, dtype=np.bool_)
    slack = np.zeros(B)
    for p in range(B):
        moved[p], slack[p] = snap(u[p], A[p], b[p], lo, hi, tol, eps)
    return moved, slack


#: the status of a problem whose (clipped) agent action already holds
NO_ACTIVE_ROW = "solved (no active row)"


def in_bounds(u_ref: Array, lo: npt.ArrayLike, hi: npt.ArrayLike) -> tuple[Array, npt.NDArray[np.bool_]]:
    r"""The agents' actions (B, m) clipped to the bounds, what every solver projects (NaN stays NaN), and which
    rows the clip changed (one compiled loop, :func:`_clip_rows`).

    An agent's action outside the bounds is legal input (a Gaussian policy's sample) and may be of any size;
    a QP in :math:`\|u - u_{ref}\|^2` with :math:`|u_{ref}|` = 1e17 loses every digit of the answer to
    its tolerances. The shields' rule: project the clipped action. With one input it is the exact projection
    of :math:`u_{ref}` (the certified set is an interval inside the bounds); with several it is the
    projection of the nearest admissible action, whatever the agent's magnitude.
    """
    return _clip_rows(_f64(u_ref), _f64(lo), _f64(hi))


def _kept(u_ref: Array, outside: bool, A: Array, b: Array, lo: Array, hi: Array) -> Solution | None:
    """The solution of :meth:`Solver.project` when the clipped agent action ``u_ref`` already holds (None
    when it does not); ``outside``: whether the clip moved it (a bound was active: "solved")."""
    rows_finite = np.isfinite(A).all() and np.isfinite(b).all()  # (a diverged state is not certified)
    if rows_finite and np.all(u_ref >= lo) and np.all(u_ref <= hi) and np.all(A @ u_ref >= b):
        status = "solved" if outside else NO_ACTIVE_ROW
        return Solution(u=u_ref.copy(), feasible=True, status=status, slack=np.zeros(b.size))
    return None


class Solver:
    """Base of the QP solvers: scaling, feasibility check and restoration are shared.

    A solver says what it handles in its class attributes, which :meth:`check_problem` reads (the shields
    and the CLF-CBF QP ask it, not its type).
    """

    name = "solver"
    #: the most rows ``A u >= b`` it projects onto (None: any number)
    max_rows: ClassVar[int | None] = None
    #: whether it handles finite action bounds with several inputs
    bounds_with_several_inputs: ClassVar[bool] = True
    #: whether it minimizes a general quadratic cost (the CLF-CBF QP), not only the distance to an action
    general_qp: ClassVar[bool] = True
    #: whether its projection of a scalar input is the closed form, which then runs inside the compiled
    #: certification (:mod:`shields.certify`)
    closed_form: ClassVar[bool] = False

    def check_problem(self, rows: int, inputs: int, bounded: bool, barriers: int | None = None) -> None:
        """A :class:`ParameterError` when this solver cannot handle ``rows`` rows on ``inputs`` inputs (with
        finite action bounds when ``bounded``); ``barriers``: how many barriers gave the rows (for the
        message)."""
        if self.max_rows is not None and rows > self.max_rows:
            given = f"{barriers} barrier(s) give {rows} rows" if barriers is not None else f"the problem has {rows}"
            raise ParameterError(
                f"the {self.name} solution handles {'one row' if self.max_rows == 1 else f'{self.max_rows} rows'}, "
                f"but {given}: use solver='active_set', 'osqp' or 'hildreth'"
            )
        if inputs > 1 and bounded and not self.bounds_with_several_inputs:
            raise ParameterError(
                f"the {self.name} solution handles action bounds only for a scalar input; "
                "use solver='active_set', 'osqp' or 'hildreth'"
            )

    _bounds_key: tuple[bytes, bytes] | None = None
    _bounds: _BoundScaling | None = None

    def project(
        self, u_ref: npt.ArrayLike, A: npt.ArrayLike, b: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike
    ) -> Solution:
        """Certified action closest to ``u_ref`` clipped to the bounds (:func:`in_bounds`) with ``A u >= b`` and
        ``lo <= u <= hi``, with the violation of each row and the solver's iterations."""
        clipped, outside = in_bounds(np.asarray(u_ref, dtype=np.float64).reshape(1, -1), lo, hi)
        m = clipped.shape[1]
        A, b, lo, hi = _f64(A).reshape(-1, m), _f64(b).reshape(-1), _f64(lo), _f64(hi)
        kept = _kept(clipped[0], outside[0], A, b, lo, hi)
        if kept is not None:
            return kept
        u, feasible_, status, _, iterations = self._one(clipped[0], A, b, lo, hi)
        return Solution(u, feasible_, status, row_violation(u, A, b), iterations)

    def project_batch(
        self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array
    ) -> tuple[Array, BoolArray, AnyArray, Array]:
        """:meth:`project` for a batch: ``u_ref`` (B, m), ``A`` (B, k, m), ``b`` (B, k).

        The check that the agent's action already holds is vectorized; each problem that needs the solver is
        solved as :meth:`project_one` solves it alone. Returns ``(u (B, m), feasible (B,), status (B,) object,
        slack (B,) the largest row violation)``; ``u_ref`` is clipped to the bounds first (:func:`in_bounds`;
        a clipped action that holds is "solved": a bound was active).
        """
        u_ref, A, b, lo, hi = _f64(u_ref), _f64(A), _f64(b), _f64(lo), _f64(hi)
        u, outside = in_bounds(u_ref, lo, hi)
        feasible_ = np.ones(len(u), dtype=bool)
        status = np.where(outside, "solved", NO_ACTIVE_ROW).astype(object)
        slack = np.zeros(len(u))
        for i in np.flatnonzero(~held_batch(u, A, b, lo, hi)):
            u[i], feasible_[i], status[i], slack[i], _ = self._one(u_ref[i], A[i], b[i], lo, hi)
        return u, feasible_, status, slack

    def project_one(self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, bool, str, float]:
        """:meth:`project_batch` of one problem, float arrays ``u_ref`` (m,), ``A`` (k, m), ``b`` (k,), bounds
        (m,): ``(u, feasible, status, slack)``."""
        return self._one(u_ref, A, b, lo, hi)[:4]

    def _one(self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, bool, str, float, int]:
        """The projection of one problem (float arrays as :meth:`project_one` takes them): ``(u, feasible,
        status, slack, iterations)``, ``u_ref`` clipped to the bounds first."""
        raise NotImplementedError

    def _buffer(self, k: int, m: int) -> Array:
        """The buffer of :func:`shields.projection.prepare` for problems of ``k`` rows on ``m`` inputs (one per
        shape, kept)."""
        buffers = self.__dict__.setdefault("_buffers", {})
        D = buffers.get((k, m))
        if D is None:
            D = buffers[(k, m)] = np.empty(projection.layout(m, k)[-1])
        return D

    def _scaling_of(self, lo: Array, hi: Array) -> _BoundScaling:
        """The scaling of the bounds ``lo``, ``hi`` (computed once while they stay the same)."""
        key = (lo.tobytes(), hi.tobytes())
        if self._bounds_key != key or self._bounds is None:
            self._bounds_key, self._bounds = key, _bound_scaling(lo, hi)
        return self._bounds

    def minimize(
        self,
        P: npt.ArrayLike,
        q: npt.ArrayLike,
        A: npt.ArrayLike,
        b: npt.ArrayLike,
        lo: npt.ArrayLike,
        hi: npt.ArrayLike,
    ) -> Solution:
        r"""General QP :math:`\min \tfrac12 z^TPz + q^Tz` s.t. :math:`Az \ge b`, :math:`lo \le z \le hi`.

        Rows are normalized; infeasible problems are restored as in :meth:`project`.
        """
        P = np.asarray(P, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        A = np.asarray(A, dtype=np.float64).reshape(-1, q.size)
        b = np.asarray(b, dtype=np.float64).reshape(-1)
        lo = np.asarray(lo, dtype=np.float64).reshape(-1)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1)
        nrm = np.linalg.norm(A, axis=1)
        finite = np.isfinite(nrm) & np.isfinite(b)  # (a row that is not finite cannot be certified)
        kept = finite & (nrm >= ROW_NORM_EPS)
        impossible = bool(np.any(~finite | (~kept & (b > INPUT_FREE_TOL))))
        An, bn = A[kept] / nrm[kept, None], b[kept] / nrm[kept]
        z, status, ok, it = self.solve_qp(P, q, An, bn, lo, hi)
        feasible = ok and not impossible
        if not feasible:
            z, solved, it2 = restore(P, q, An, bn, lo, hi)
            status, it = restored(status, solved), it + it2
        z = np.clip(z, lo, hi)
        return Solution(u=z, feasible=feasible, status=status, slack=row_violation(z, A, b), iterations=it)

    def minimize_batch(self, P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, Array]:
        """:meth:`minimize` for B problems with a shared ``P``: q (B, n), A (B, k, n), b (B, k), bounds (B, n).
        Returns ``(z (B, n), feasible (B,))``, each problem's as :meth:`minimize` gives it."""
        sols = [self.minimize(P, q[i], A[i], b[i], lo[i], hi[i]) for i in range(q.shape[0])]
        return np.array([s.u for s in sols]).reshape(q.shape), np.array([s.feasible for s in sols], dtype=bool)

    def solve_qp(self, P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, str, bool, int]:
        r"""Solve :math:`\min \tfrac12 z^TPz + q^Tz` s.t. :math:`Az \ge b`, :math:`lo \le z \le hi`.

        The unconstrained optimum is returned at once when it is feasible (no
        row is active). Returns ``(z, status, solved, iterations)``; ``solved`` is False when the
        problem is infeasible (or the solver failed).
        """
        z0 = np.asarray(-np.linalg.solve(P, q))
        if _feasible(z0, A, b, lo, hi):
            return z0, "solved (no active row)", True, 0
        return self._solve_qp(P, q, A, b, lo, hi)

    def _solve_qp(self, P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, str, bool, int]:
        r"""Solve :math:`\min \tfrac12 z^TPz + q^Tz` s.t. :math:`Az \ge b`, :math:`lo \le z \le hi`."""
        raise NotImplementedError


def restore_batch(P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, Array, Array]:
    r"""The restoration QP of B problems (shared ``P``; bounds (m,) or (B, m)), solved exactly.

    :math:`\min_{z,\sigma} \tfrac12 z^TPz + q^Tz + \rho\|\sigma\|^2` s.t.
    :math:`Az + \sigma \ge b`, :math:`\sigma \ge 0`, :math:`lo \le z \le hi`, with
    :math:`\rho` = :data:`SLACK_WEIGHT`. Its condition number is about
    :math:`\rho`, where ADMM (OSQP) and coordinate ascent (Hildreth) stall; the
    dual active-set method (:mod:`shields.active_set`) is exact. Returns
    ``(z (B, m), solved (B,), steps (B,))``.
    """
    x, code, steps = restore_qp_batch(P, q, A, b, lo, hi, SLACK_WEIGHT)
    z = np.clip(x, lo, hi)
    return z, (code == 0) & np.isfinite(z).all(axis=1), steps


def restored(status: str, solved: bool) -> str:
    """The status of a problem the solver could not certify, after its restoration."""
    return f"{status}; restored (restoration ({'solved' if solved else 'failed'}))"


def restore(P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, bool, int]:
    """:func:`restore_batch` for one problem; returns ``(z, solved, steps)``."""
    z, ok, steps = restore_batch(P, q[None], A[None], b[None], lo, hi)
    return z[0], bool(ok[0]), int(steps[0])


def _f64(v: npt.ArrayLike) -> Array:
    return np.ascontiguousarray(v, dtype=np.float64)


def _feasible(z: Array, A: Array, b: Array, lo: Array, hi: Array) -> bool:
    """:func:`shields.problem.feasible` within :data:`FEASIBILITY_TOL` (the check Hildreth's loop makes)."""
    return bool(feasible(_f64(z), _f64(A), _f64(b), _f64(lo), _f64(hi), FEASIBILITY_TOL))


#: the tolerances of :func:`shields.projection.prepare` and :func:`~shields.projection.finish`, in their order
TOLERANCES = np.array([ROW_NORM_EPS, INPUT_FREE_TOL, FEASIBILITY_TOL, SLACK_WEIGHT, SNAP_TOL])
#: the status of a problem whose data OSQP does not accept (non-finite, or a row beyond OSQP's infinity)
OSQP_REFUSED = "not solved (data non-finite or beyond 1e30, which OSQP refuses)"


def _settled(exact: str, osqp: str) -> str:
    """The status of a problem OSQP did not certify, settled by the exact method."""
    return f"{exact} (exact method; OSQP: {osqp})"


class OSQPSolver(Solver):
    """OSQP with one workspace per problem shape, set up once and updated every step.

    OSQP warm-starts from its last problem, so its iterate on a problem depends on what it solved before.
    Its answer is kept where it certifies (it holds every row within the feasibility tolerance: the problem is
    feasible, whatever the history). Where it does not, the exact method (:class:`ActiveSetSolver`, which has
    no warm start) settles the problem and its answer is returned: a problem's verdict, feasible or not, is
    the same whatever was solved before, and the same as the default solver's.

    Parameters
    ----------
    eps_abs, eps_rel : float
        OSQP tolerances (default 1e-9, tight enough for rows to hold to 1e-6).
    max_iter : int
    polishing : bool
        Polish the solution (default on).
    setup_every_step : bool
        Build a fresh workspace for every problem (for the benchmark only).
    """

    name = "osqp"

    def __init__(
        self,
        eps_abs: float = 1e-9,
        eps_rel: float = 1e-9,
        max_iter: int = 20000,
        polishing: bool = True,
        setup_every_step: bool = False,
    ) -> None:
        import osqp

        self._osqp = osqp
        self.settings = dict(
            eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, polishing=polishing, verbose=False, warm_starting=True
        )
        self.setup_every_step = setup_every_step
        S = osqp.SolverStatus
        #: OSQP's status codes: solved, and the two that call the problem infeasible
        self._solved = int(S.OSQP_SOLVED)
        self._infeasible = (int(S.OSQP_PRIMAL_INFEASIBLE), int(S.OSQP_PRIMAL_INFEASIBLE_INACCURATE))
        self._work: dict[tuple[int, int], Any] = {}  # (OSQP workspaces, each with its compiled solver)
        self._P: dict[tuple[int, int], bytes] = {}  # (the bytes of each workspace's P)
        self.setups = 0

    def __getstate__(self) -> dict[str, Any]:
        """For copies and pickles: the settings, without the module and the workspaces (C objects that do not
        copy); a copy sets up its own on its first problems."""
        state = dict(self.__dict__)
        state.pop("_osqp")
        state["_work"], state["_P"] = {}, {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        import osqp

        self.__dict__.update(state)
        self._osqp = osqp

    @staticmethod
    def _dense_csc(M: Array) -> sps.csc_matrix:
        """CSC with every entry stored (zeros included), so the pattern never changes."""
        r, c = M.shape
        indptr = np.arange(0, r * c + 1, r)
        indices = np.tile(np.arange(r), c)
        return sps.csc_matrix((M.T.reshape(-1).copy(), indices, indptr), shape=(r, c))

    @staticmethod
    def _upper_csc(P: Array) -> sps.csc_matrix:
        """Upper triangle of P in CSC with every entry of the triangle stored."""
        n = P.shape[0]
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        indices = np.concatenate([np.arange(j + 1) for j in range(n)])
        data = np.concatenate([P[: j + 1, j] for j in range(n)])
        return sps.csc_matrix((data, indices, indptr), shape=(n, n))

    def _solve_qp(self, P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, str, bool, int]:
        P, q, A, b, lo, hi = (_f64(v) for v in (P, q, A, b, lo, hi))
        Cx, lower, upper, accepted = projection.osqp_data(P, q, A, b, lo, hi)
        if not accepted:  # (a diverged state): OSQP would raise, or keep the last data
            return np.clip(np.zeros(q.size), lo, hi), OSQP_REFUSED, False, 0
        x, status, code, iters = self._run(P, q, Cx, lower, upper, A.shape[0])
        z, solved = projection.osqp_answer(x, code in self._infeasible, A, b, lo, hi, FEASIBILITY_TOL)
        if not solved:  # (the verdict is the problem's, not the warm-started iterate's: see the class docstring)
            z, exact_status, solved, steps = _EXACT._solve_qp(P, q, A, b, lo, hi)
            return z, _settled(exact_status, status), solved, iters + steps
        return z, status, solved, iters

    def _one(self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, bool, str, float, int]:
        """One compiled call before OSQP's update and solve and one after (:mod:`shields.projection`), through
        a buffer kept per problem shape."""
        bs = self._scaling_of(lo, hi)
        m = A.shape[1]
        D = self._buffer(*A.shape)
        u = np.empty(m)
        stage, kept, outside, impossible = projection.prepare(u_ref, A, b, bs.packed, bs.P, TOLERANCES, D, u, True)
        if stage == projection.HELD:
            return u, True, "solved" if outside else NO_ACTIVE_ROW, 0.0, 0
        x, status, code = u, OSQP_REFUSED if stage == projection.REFUSED else NO_ACTIVE_ROW, self._solved
        iterations = 0
        if stage == projection.BY_SOLVER:
            q, _, _, _, cx, lower, upper, end = projection.layout(m, kept)
            x, status, code, iterations = self._run(bs.P, D[q : q + m], D[cx:lower], D[lower:upper], D[upper:end], kept)
        feasible, restore, slack = projection.osqp_finish(
            stage, x, code in self._infeasible, A, b, bs.packed, bs.P, TOLERANCES, D, kept, impossible, u
        )
        if stage == projection.BY_SOLVER and not feasible:  # (the problem's verdict: see the class docstring)
            u, feasible, exact_status, slack, steps = _EXACT._one(u_ref, A, b, lo, hi)
            return u, feasible, _settled(exact_status, status), slack, iterations + steps
        if restore:
            status = restored(status, restore == 1)
        elif outside and status == NO_ACTIVE_ROW:
            status = "solved"
        return u, feasible, status, slack, iterations

    def _run(self, P: Array, q: Array, Cx: Array, lower: Array, upper: Array, k: int) -> tuple[Array, str, int, int]:
        """OSQP on the problem of ``P``, ``q`` and :func:`shields.projection.osqp_data`'s ``Cx``, ``lower``,
        ``upper`` (``k`` rows beside the bounds), in the workspace of its shape (set up on its first problem,
        updated after): ``(x, status, status code, iterations)``.

        The update and the solve go through OSQP's compiled solver where :meth:`_compiled` finds it: the
        Python interface's ``update`` and ``solve`` cost more per problem than OSQP's solve of a shield's
        problem itself (docs/speed.md), for what a shield does not use (a cache for derivatives, a namespace of
        the info). Its one step on the data, the bounds clipped to OSQP's infinity, ``osqp_data`` has done."""
        n = q.size
        key = (n, k)
        entry = None if self.setup_every_step else self._work.get(key)
        P_bytes = P.tobytes()  # (what tells a new P: a comparison of arrays costs more than the solve's update)
        if entry is None:
            work = self._osqp.OSQP()
            C = Cx.reshape(n, k + n).T
            work.setup(self._upper_csc(P), q, self._dense_csc(C), lower, upper, **self.settings)
            ext = self._compiled(work)
            self._work[key] = (work, ext)
            self._P[key] = P_bytes
            self.setups += 1
            return self._solve(work, ext)
        work, ext = entry
        Px = None
        if P_bytes != self._P[key]:
            self._P[key] = P_bytes
            Px = self._upper_csc(P).data
        if ext is None:
            work.update(q=q, l=lower, u=upper, Ax=Cx, **({} if Px is None else {"Px": Px}))
        else:
            ext.update_data_vec(q=q, l=lower, u=upper)
            ext.update_data_mat(P_x=Px, P_i=None, A_x=Cx, A_i=None)
        return self._solve(work, ext)

    @staticmethod
    def _compiled(work: Any) -> Any:
        """OSQP's compiled solver under its Python interface (``OSQP._solver``, osqp >= 1.0), or None."""
        ext = getattr(work, "_solver", None)
        return ext if hasattr(ext, "update_data_vec") and hasattr(ext, "solution") else None

    @staticmethod
    def _solve(work: Any, ext: Any) -> tuple[Array, str, int, int]:
        """Solve the workspace's problem as it stands, through its compiled solver ``ext`` (None: the Python
        interface): ``(x, status, status code, iterations)``."""
        if ext is None:
            res = work.solve(raise_error=False)
            x, info = res.x, res.info
        else:
            ext.solve()
            x, info = ext.solution.x, ext.info
        return np.array(x, dtype=np.float64), str(info.status), int(info.status_val), int(info.iter)


#: the words :func:`restored` adds to a status, by :func:`shields.projection.finish`'s ``restored``
RESTORED = ("", "; restored (restoration (solved))", "; restored (restoration (failed))")


class CompiledSolver(Solver):
    """A solver whose QP runs inside the compiled projection (:func:`shields.projection.project_one`): the
    check of the agent's action, the scaling, its QP, the restoration and the snap in one call, for one
    problem or a batch (:func:`~shields.projection.project_many`)."""

    #: the QP method of :func:`shields.projection.project_one`
    method: ClassVar[int]
    #: the statuses of the method's codes
    qp_status: ClassVar[tuple[str, ...]]
    max_iter = 0
    tol = 0.0
    _statuses: ClassVar[AnyArray]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        #: the statuses by ``3 * code + restored``, and "solved" last (:data:`shields.projection.CLIPPED`)
        cls._statuses = np.array([s + r for s in cls.qp_status for r in RESTORED] + ["solved"], dtype=object)

    def _codes(self, code: IntArray, restored: IntArray) -> AnyArray:
        """The statuses of :func:`shields.projection.project_many`'s codes."""
        return self._statuses.take(np.where(code == projection.CLIPPED, -1, 3 * code + restored))

    def _one(self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, bool, str, float, int]:
        bs = self._scaling_of(lo, hi)
        u = np.empty(A.shape[1])
        code, restored_, feasible_, slack, iterations = projection.project_one(
            u_ref, A, b, bs.packed, bs.P, TOLERANCES, self._buffer(*A.shape), self.method, self.max_iter,
            self.tol, u,
        )  # fmt: skip
        status = self._statuses[-1 if code == projection.CLIPPED else 3 * code + restored_]
        return u, feasible_, status, slack, iterations

    def project_batch(
        self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array
    ) -> tuple[Array, BoolArray, AnyArray, Array]:
        bs = self._scaling_of(lo, hi)
        u, feasible_, code, restored_, slack, _ = projection.project_many(
            _f64(u_ref), _f64(A), _f64(b), bs.packed, bs.P, TOLERANCES, self.method, self.max_iter, self.tol
        )
        return u, feasible_, self._codes(code, restored_), slack


class ActiveSetSolver(CompiledSolver):
    """The exact QP: the dual active-set method of Goldfarb and Idnani (:mod:`shields.active_set`), compiled.

    It finds the optimum in finitely many steps, or certifies that the rows and the bounds are infeasible;
    there is no tolerance to set. The default solver (:func:`make_solver`).
    """

    name = "active_set"
    method = projection.EXACT
    qp_status = projection.EXACT_STATUS

    def _solve_qp(self, P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, str, bool, int]:
        z = np.empty(q.shape[0])
        code, steps = projection.exact_qp(_f64(P), _f64(q), _f64(A), _f64(b), _f64(lo), _f64(hi), FEASIBILITY_TOL, z)
        return z, projection.EXACT_STATUS[code], code == 1, int(steps)

    def minimize_batch(self, P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, Array]:
        """:meth:`Solver.minimize_batch` in one compiled loop (every problem solved exactly, the infeasible ones
        restored)."""
        nrm = np.linalg.norm(A, axis=-1)
        finite = np.isfinite(nrm) & np.isfinite(b)  # (a row that is not finite cannot be certified)
        kept = finite & (nrm >= ROW_NORM_EPS)
        impossible = np.any(~finite | (~kept & (b > INPUT_FREE_TOL)), axis=-1)
        scale = np.where(kept, nrm, 1.0)
        An = np.where(kept[..., None], A / scale[..., None], 0.0)
        bn = np.where(kept, b / scale, np.minimum(np.nan_to_num(b), 0.0))  # an input-free row only decides `impossible`
        z, code, _ = solve_qp_batch(P, q, An, bn, lo, hi)
        feasible_ = (code == 0) & ~impossible
        bad = np.flatnonzero(~feasible_)
        if bad.size:
            z[bad] = restore_batch(P, q[bad], An[bad], bn[bad], lo[bad], hi[bad])[0]
        return np.clip(z, lo, hi), feasible_


#: the exact method that settles the problems OSQP does not certify
_EXACT = ActiveSetSolver()


class HildrethSolver(CompiledSolver):
    """Hildreth's QP procedure (the thesis's embedded solver), compiled (:mod:`shields.hildreth`).

    Parameters
    ----------
    max_iter : int
        Maximum number of sweeps (default 1000). A problem whose sweeps run out is "solved (max sweeps)"
        when the last one holds every row, and otherwise infeasible (restored): the multipliers of an
        infeasible problem diverge.
    tol : float
        Relative change of the multipliers that ends the sweeps (default 1e-12).
    """

    name = "hildreth"
    method = projection.HILDRETH
    qp_status = HILDRETH_STATUS

    def __init__(self, max_iter: int = 1000, tol: float = 1e-12) -> None:
        if not is_integer(max_iter) or max_iter < 1:
            raise ParameterError(f"max_iter must be a positive integer, got {max_iter!r}")
        if not (is_real(tol) and tol > 0):
            raise ParameterError(f"tol must be positive, got {tol!r}")
        self.max_iter = int(max_iter)
        self.tol = float(tol)

    def _solve_qp(self, P: Array, q: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, str, bool, int]:
        return hildreth_qp(P, q, A, b, lo, hi, self.max_iter, self.tol, FEASIBILITY_TOL)


#: the statuses of :func:`interval_projection_one`'s codes, as the scalar shield words them
INTERVAL_STATUS = np.array(["solved (no active row)", "solved", "infeasible; bounded best effort"], dtype=object)


class ExplicitSolver(Solver):
    r"""The explicit solution (2.19), (3.10), (4.21): closed-form projection onto one row, and, for a scalar
    input, onto any number of rows.

    One row: :math:`u = u_{ref} + \max(0, b - a u_{ref}) / \|a\|^2\, a^T`. With a scalar input
    each row is an interval (:math:`u \ge b_i / a_i` or :math:`u \le b_i / a_i`), and their intersection
    with the action bounds gives the exact solution (:func:`interval_rows_one`: the reaction wheel's linear
    pair (6.21) without a QP). With several inputs the bounds must be infinite and the row one.
    """

    name = "explicit"
    max_rows = 1
    bounds_with_several_inputs = False
    general_qp = False
    closed_form = True

    def check_problem(self, rows: int, inputs: int, bounded: bool, barriers: int | None = None) -> None:
        """As :meth:`Solver.check_problem`, and any number of rows on a scalar input."""
        super().check_problem(1 if inputs == 1 else rows, inputs, bounded, barriers)

    def _one(self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, bool, str, float, int]:
        u, feasible_, status, slack = self.project_batch(u_ref[None], A[None], b[None], lo, hi)
        return u[0], bool(feasible_[0]), status[0], float(slack[0]), 0

    def project_batch(
        self, u_ref: Array, A: Array, b: Array, lo: Array, hi: Array
    ) -> tuple[Array, BoolArray, AnyArray, Array]:
        """:meth:`Solver.project_batch` in closed form: for one input, the check and the intervals in one
        compiled loop; for several, the row's step (vectorized). The solved actions are snapped onto the rows
        they miss by round-off (:func:`snap_to_rows`)."""
        u_ref, A, b, lo, hi = _f64(u_ref), _f64(A), _f64(b), _f64(lo), _f64(hi)
        clipped, outside = in_bounds(u_ref, lo, hi)
        if A.shape[2] == 1:
            u, feasible_, code, slack = _interval_rows(clipped[:, 0], A[:, :, 0], b, float(lo[0]), float(hi[0]))
            u = u[:, None]
        else:
            u, feasible_ = clipped, np.ones(len(u_ref), dtype=bool)
            code, slack = np.zeros(len(u_ref), dtype=np.int8), np.zeros(len(u_ref))
            need = np.flatnonzero(~held_batch(clipped, A, b, lo, hi))
            if need.size:
                u[need], feasible_[need] = explicit_projection(clipped[need], A[need], b[need], lo, hi)
                code[need] = np.where(feasible_[need], 1, 2)
                slack[need] = np.max(row_violation(u[need], A[need], b[need]), axis=-1, initial=0.0)
        solved = np.flatnonzero(feasible_ & (code != 0))
        if solved.size:
            snapped, moved, new_slack = snap_to_rows(u[solved], A[solved], b[solved], lo, hi)
            idx = solved[moved]
            u[idx], slack[idx] = snapped[moved], new_slack[moved]
        status = INTERVAL_STATUS[code]
        status[outside & (code == 0)] = "solved"
        return u, feasible_, status, slack


def explicit_projection(u_ref: Array, A: Array, b: Array, lo: Array, hi: Array) -> tuple[Array, BoolArray]:
    """Closed form, batched over leading axes: ``u_ref`` (…, m), ``A`` (…, 1, m), ``b`` (…, 1).

    Returns ``(u, feasible)``. For m = 1 the row ``a u >= b`` is the interval
    ``u >= b/a`` (a > 0) or ``u <= b/a`` (a < 0); intersected with the bounds
    it gives the exact QP solution, and when empty the bound that violates the
    row least. For m > 1 the bounds must be infinite.
    """
    if A.shape[-2] != 1:
        raise ParameterError(f"the explicit solution handles exactly one row, got {A.shape[-2]} rows")
    a = A[..., 0, :]
    bb = b[..., 0]
    nrm2 = np.einsum("...m,...m->...", a, a)
    viol = bb - np.einsum("...m,...m->...", a, u_ref)
    if u_ref.shape[-1] == 1:
        shape = bb.shape
        u, feasible, _, _ = _interval_rows(_f64(u_ref.reshape(-1)), _f64(a.reshape(-1, 1)), _f64(bb.reshape(-1, 1)),
                                           float(lo[..., 0]), float(hi[..., 0]))  # fmt: skip
        return u.reshape(shape + (1,)), feasible.reshape(shape)
    if np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)):
        raise ParameterError(
            "the explicit solution handles action bounds only for a scalar input; "
            "use solver='active_set', 'osqp' or 'hildreth'"
        )
    has_input = nrm2 > ROW_NORM_EPS**2
    step = np.where(has_input, np.maximum(viol, 0.0) / np.where(has_input, nrm2, 1.0), 0.0)
    u = u_ref + step[..., None] * a
    return u, (nrm2 > ROW_NORM_EPS**2) | (bb <= INPUT_FREE_TOL)


@numba.njit(cache=True)
def interval_projection_one(ur: float, aa: float, bb: float, lo: float, hi: float) -> tuple[float, bool, int, float]:
    """The scalar-input closed form of :func:`explicit_projection` for one problem (compiled).

    Row ``aa u >= bb`` is ``u >= bb/aa`` (aa > 0) or ``u <= bb/aa`` (aa < 0); intersected
    with ``[lo, hi]`` the clipped ``ur`` is the QP's solution; when the
    intersection is empty, the bound on the row's side (least violation).
    Returns ``(u, feasible, code, slack)``: code 0 when ``ur`` already holds
    (kept as is), 1 solved, 2 infeasible; slack the row violation of ``u`` (units of u).
    """
    if not (math.isfinite(aa) and math.isfinite(bb)):  # a diverged state: nothing to certify against
        return min(max(ur, lo), hi), False, 2, math.inf
    if lo <= ur <= hi and aa * ur >= bb:
        return ur, True, 0, 0.0
    edge = bb / aa if aa != 0.0 else 0.0  # (aa, bb finite: never NaN)
    low = max(lo, edge) if aa > 0.0 else lo
    high = min(hi, edge) if aa < 0.0 else hi
    clipped = min(max(ur, lo), hi)
    if aa * aa <= ROW_NORM_EPS**2:  # no input in the row: it holds or not, whatever u
        ok, v = bb <= INPUT_FREE_TOL, clipped
    else:
        ok, v = low <= high + FEASIBILITY_TOL * max(1.0, abs(high)), min(max(ur, low), max(high, low))
    if not ok:
        v = hi if aa > 0.0 else (lo if aa < 0.0 else clipped)
    v = min(max(v, lo), hi)
    viol = max(bb - aa * v, 0.0)
    return v, ok, 1 if ok else 2, viol / abs(aa) if abs(aa) > ROW_NORM_EPS else viol


@numba.njit(cache=True)
def interval_rows_one(ur: float, a: Array, b: Array, lo: float, hi: float) -> tuple[float, bool, int, float]:
    """:func:`interval_projection_one` for k rows ``a[i] u >= b[i]`` on a scalar input (compiled).

    Each row with an input is an interval, ``u >= b_i / a_i`` (a_i > 0) or ``u <= b_i / a_i`` (a_i < 0);
    their intersection with ``[lo, hi]`` is ``[L, U]``, and the clipped ``ur`` is the QP's solution. When it
    is empty (or a row without input fails), the bounded action that minimizes the sum of the squared
    violations (in units of u), which for one row is the bound on the row's side. One row is
    :func:`interval_projection_one` itself. Returns ``(u, feasible, code, slack)`` as it does, slack the
    largest violation."""
    k = a.shape[0]
    if k == 1:
        return interval_projection_one(ur, a[0], b[0], lo, hi)
    low, high, free_ok = lo, hi, True
    for i in range(k):
        if not (math.isfinite(a[i]) and math.isfinite(b[i])):  # a diverged state: nothing to certify against
            return min(max(ur, lo), hi), False, 2, math.inf
        if a[i] * a[i] <= ROW_NORM_EPS**2:
            free_ok = free_ok and b[i] <= INPUT_FREE_TOL
        elif a[i] > 0.0:
            low = max(low, b[i] / a[i])
        else:
            high = min(high, b[i] / a[i])
    if lo <= ur <= hi and free_ok:
        held = True
        for i in range(k):
            if a[i] * a[i] > ROW_NORM_EPS**2 and not a[i] * ur >= b[i]:
                held = False
        if held:
            return ur, True, 0, 0.0
    ok = free_ok and low <= high + FEASIBILITY_TOL * max(1.0, abs(high))
    if ok:
        v = min(max(ur, low), max(high, low))
    else:
        v = min(max(_least_squares_violation(ur, a, b), lo), hi)
    v = min(max(v, lo), hi)
    worst = 0.0
    for i in range(k):
        viol = max(b[i] - a[i] * v, 0.0)
        worst = max(worst, viol / abs(a[i]) if abs(a[i]) > ROW_NORM_EPS else viol)
    return v, ok, 1 if ok else 2, worst


@numba.njit(cache=True)
def _least_squares_violation(ur: float, a: Array, b: Array) -> float:
    """The u that minimizes the sum of the squared violations ``max(0, b_i / a_i - u)`` (a_i > 0) and
    ``max(0, u - b_i / a_i)`` (a_i < 0) of the rows with an input, nearest ``ur`` among the minimizers (a
    convex, piecewise quadratic function: the stationary point of the segment between breakpoints that
    holds it)."""
    k = a.shape[0]
    edges = np.empty(k)
    signs = np.zeros(k)
    n = 0
    for i in range(k):
        if a[i] * a[i] > ROW_NORM_EPS**2:
            edges[n], signs[n] = b[i] / a[i], 1.0 if a[i] > 0.0 else -1.0
            n += 1
    if n == 0:
        return ur
    order = np.argsort(edges[:n])
    points = edges[:n][order]
    lo_zero, hi_zero = -math.inf, math.inf  # (the set where no row is violated, if any)
    for i in range(n):
        if signs[i] > 0.0:
            lo_zero = max(lo_zero, edges[i])
        else:
            hi_zero = min(hi_zero, edges[i])
    if lo_zero <= hi_zero:
        return min(max(ur, lo_zero), hi_zero)
    for s in range(n + 1):  # segment s: between points[s - 1] and points[s]
        left = points[s - 1] if s > 0 else -math.inf
        right = points[s] if s < n else math.inf
        mid = 0.5 * (left + right) if s > 0 and s < n else (right - 1.0 if s == 0 else left + 1.0)
        total, count = 0.0, 0
        for i in range(n):
            if (signs[i] > 0.0 and edges[i] > mid) or (signs[i] < 0.0 and edges[i] < mid):
                total += edges[i]
                count += 1
        if count > 0:
            u = total / count
            if left <= u <= right:
                return u
    return ur


@numba.njit(cache=True)
def _interval_rows(u_ref: Array, a: Array, b: Array, lo: float, hi: float) -> tuple[Array, BoolArray, AnyArray, Array]:
    """:func:`interval_rows_one` problem by problem in one compiled loop: ``a``, ``b`` (B, k); (u, feasible,
    code, slack)."""
    n = u_ref.shape[0]
    u = np.empty(n)
    feasible = np.empty(n, dtype=np.bool_)
    code = np.empty(n, dtype=np.int8)
    slack = np.empty(n)
    for i in range(n):
        u[i], feasible[i], code[i], slack[i] = interval_rows_one(u_ref[i], a[i], b[i], lo, hi)
    return u, feasible, code, slack


SOLVERS = {"active_set": ActiveSetSolver, "osqp": OSQPSolver, "hildreth": HildrethSolver, "explicit": ExplicitSolver}


def make_solver(solver: str | Solver, options: dict[str, object] | None = None, inputs: int | None = None) -> Solver:
    """A solver by name (``"auto"``, ``"active_set"``, ``"osqp"``, ``"hildreth"``, ``"explicit"``) with options,
    or an instance. ``"auto"`` (the shields' default) is the closed form (:class:`ExplicitSolver`) for a
    problem of ``inputs`` = 1 and the exact QP (:class:`ActiveSetSolver`) otherwise: both the exact
    projection, the closed form without a QP."""
    if isinstance(solver, Solver):
        if options:
            raise ParameterError("solver_options apply to a solver given by name, not to an instance")
        return solver
    if solver == "auto":
        if options:
            raise ParameterError("solver_options apply to a solver named explicitly, not to solver='auto'")
        return ExplicitSolver() if inputs == 1 else ActiveSetSolver()
    if solver not in SOLVERS:
        raise ParameterError(f"solver must be one of {sorted([*SOLVERS, 'auto'])} or a Solver instance, got {solver!r}")
    try:
        return SOLVERS[solver](**(options or {}))
    except TypeError as e:
        raise ParameterError(f"bad solver_options for {solver!r}: {e}") from e
