r"""Shield conditions: each turns a state into linear rows :math:`A(x)\,u \ge b(x)` in the input.

One sign convention (the thesis's): the safe set is :math:`\{h(x) \ge 0\}`
and every condition is written as rows ``A u >= b``. Rows of several barriers
are stacked. Every ``rows`` method accepts one state ``(n,)`` or a batch
``(B, n)`` and returns ``A`` of shape ``(..., k, m)`` and ``b`` of shape ``(..., k)``.

With :math:`\mu_b = L_f^r h + L_g L_f^{r-1} h\,u` (3.2) and
:math:`\eta_b = [h, \dots, L_f^{r-1}h]` (3.4):

========== ================================================================ ==========
condition  rows                                                             thesis
========== ================================================================ ==========
CBF        :math:`L_g h\,u \ge -L_f h - \gamma h`                            (2.13), (2.18)
ECBF       :math:`L_gL_f^{r-1}h\,u \ge -L_f^r h - K_b\eta_b`                 (3.7), (3.9)
RECBF      :math:`(1\pm\Delta_2)L_gL_f^{r-1}h\,u \ge -(1\pm\Delta_2)L_f^rh - K_b\eta_b + \Delta_1` (4.1)-(4.6)
SMCBF      :math:`L_gL_f^{r-1}h\,u \ge \mu_{eq} - K_{smc}\,\mathrm{sat}(s/\Phi) - L_f^rh` (4.10)-(4.20)
DCBF       :math:`\nabla h\,H\,u \ge (1-\gamma_d)h(x_k) - h(\bar x_{k+1})`      (5.7), (6.21)-(6.24)
========== ================================================================ ==========
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.barrier import Barrier
from safe_envs.errors import ParameterError, RelativeDegreeError, checked_number, float_array, is_real
from safe_envs.kernels import affine_map, batch_function
from safe_envs.model import ControlAffineModel, compile_scalar_tuple, compile_vector, zoh
from safe_envs.types import AnyArray, Array

__all__ = [
    "Condition",
    "CBFCondition",
    "ECBFCondition",
    "RECBFCondition",
    "SMCBFCondition",
    "DCBFCondition",
    "hocbf_gains",
    "check_hurwitz_gains",
]


#: the parameters of a time-invariant condition: none
_NO_PARAMS = np.empty(0)
_NO_PARAMS.flags.writeable = False


def _positive(name: str, value: float) -> float:
    return checked_number(value, name, low=0.0, open_low=True)


def _non_negative(name: str, value: float) -> float:
    if not is_real(value) or not math.isfinite(value) or value < 0:
        raise ParameterError(f"{name} must be a non-negative finite number, got {value!r}")
    return float(value)


class Condition:
    """Base: one barrier, one model; ``rows(x, t)`` gives ``(A, b)`` with ``A u >= b``."""

    #: the name the thesis uses, for messages
    kind: str = "condition"

    def __init__(self, barrier: Barrier, model: ControlAffineModel) -> None:
        self.barrier = barrier
        self.model = model
        self.r = barrier.relative_degree(model)

    @property
    def n_rows(self) -> int:
        return 1

    def rows(self, x: npt.ArrayLike, t: float | Array = 0.0) -> tuple[Array, Array]:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget any memory between episodes (none by default)."""

    #: the symbols of the rows' parameters, in the expressions of :meth:`row_exprs` beside the states, whose
    #: values at time t :meth:`row_params` gives (none: a time-invariant condition)
    params: tuple[sp.Symbol, ...] = ()

    def row_exprs(self) -> tuple[list[list[sp.Expr]], list[sp.Expr]] | None:
        """The rows ``A(x) u >= b(x)`` as SymPy expressions of the states and :attr:`params`, ``(A (k x m),
        b (k))``; every compiled certification evaluates them. None: only :meth:`rows` knows them (evaluated
        in Python)."""
        return None

    def row_params(self, t: float) -> Array:
        """The values of :attr:`params` at time ``t`` (s)."""
        return _NO_PARAMS

    def _rows_from_exprs(self, x: Array, t: float | Array = 0.0) -> tuple[Array, Array]:
        """:meth:`rows` from :meth:`row_exprs`: one compiled function for a state, one kernel for a batch."""
        k, m = self.n_rows, self.model.m
        tt = np.asarray(t, dtype=np.float64)
        if x.ndim == 1:
            if self._row_scalar is None:
                self._row_scalar = compile_scalar_tuple(self.flat_rows(), [*self.barrier.states, *self.params])
            q = self.row_params(float(tt)) if self.params else _NO_PARAMS
            v = np.array(self._row_scalar(*x.tolist(), *q.tolist()), dtype=np.float64)
            return v[: k * m].reshape(k, m), v[k * m :]
        xs = x.reshape(-1, x.shape[-1])
        if self.params:
            times = np.broadcast_to(tt, x.shape[:-1]).reshape(-1)
            q = np.stack([self.row_params(float(v)) for v in times])
        else:
            q = np.empty((xs.shape[0], 0))
        if self._row_fn is None:
            self._row_fn = batch_function(self.flat_rows(), self.barrier.states, self.params)
        v = self._row_fn(xs, q)
        lead = x.shape[:-1]
        return v[:, : k * m].reshape(lead + (k, m)), v[:, k * m :].reshape(lead + (k,))

    #: the compiled rows of :meth:`row_exprs`, each built on first use: for one state, for a batch
    _row_scalar: Any = None
    _row_fn: Any = None

    def flat_rows(self) -> list[sp.Expr]:
        """The entries of :meth:`row_exprs`' ``A`` row by row, then its ``b``."""
        A_e, b_e = self.row_exprs()  # type: ignore[misc]
        return [sp.sympify(e) for row in A_e for e in row] + [sp.sympify(e) for e in b_e]

    def __getstate__(self) -> dict[str, Any]:
        """Without the compiled rows (a cache: rebuilt from :meth:`row_exprs` on first use after loading)."""
        state = dict(self.__dict__)
        state.pop("_row_scalar", None)
        state.pop("_row_fn", None)
        return state


class CBFCondition(Condition):
    r"""Zeroing CBF of relative degree one, :math:`\alpha(h) = \gamma h` (2.13), (2.18).

    Row: :math:`L_g h(x)\,u \ge -L_f h(x) - \gamma\,h(x)`. ``gamma`` in 1/s.
    """

    kind = "CBF"

    def __init__(self, barrier: Barrier, model: ControlAffineModel, gamma: float) -> None:
        super().__init__(barrier, model)
        if self.r != 1:
            raise RelativeDegreeError(
                f"a CBF condition (CBFShield, ClfCbfQP) needs a barrier of relative degree 1, but "
                f"{barrier.name!r} has relative degree {self.r}: use ECBFShield with {self.r} gains"
            )
        self.gamma = _positive("gamma", gamma)

    def row_exprs(self) -> tuple[list[list[sp.Expr]], list[sp.Expr]]:
        d = self.barrier.derivatives(self.model)
        return [list(d.lg_lf)], [-d.lie_f[1] - self.gamma * d.lie_f[0]]

    def rows(self, x: npt.ArrayLike, t: float | Array = 0.0) -> tuple[Array, Array]:
        return self._rows_from_exprs(np.asarray(x, dtype=np.float64))


def check_hurwitz_gains(gains: Sequence[float], r: int, name: str) -> Array:
    r"""Validate ECBF gains :math:`K_b` (length r) so that :math:`F_b - G_b K_b` (3.5) is Hurwitz.

    Raises :class:`ParameterError` naming the gains and, when they are not
    Hurwitz, the closed-loop poles.
    """
    k = float_array(gains, "gains", f"must be {r} numbers K_b = [k_0, ..., k_{r - 1}]").reshape(-1)
    if k.size != r:
        raise ParameterError(
            f"gains {k.tolist()} have length {k.size}, but barrier {name!r} has "
            f"relative degree {r}: give {r} gains K_b = [k_0, ..., k_{r - 1}]"
        )
    if not np.all(np.isfinite(k)):
        raise ParameterError(f"gains must be finite, got {k.tolist()}")
    poles = closed_loop_poles(k)
    if not np.all(poles.real < 0):
        raise ParameterError(
            f"gains {k.tolist()} do not make F_b - G_b K_b Hurwitz (3.5): its poles are "
            f"{np.round(poles, 6).tolist()}; every pole needs a negative real part"
        )
    return k


def closed_loop_poles(k: Array) -> AnyArray:
    """Eigenvalues of F_b - G_b K_b (3.5): roots of s^r + k_{r-1} s^{r-1} + ... + k_0."""
    return np.roots(np.concatenate([[1.0], k[::-1]]))


def hocbf_gains(class_k: Sequence[float]) -> Array:
    r"""ECBF gains equivalent to a HOCBF with linear class-K functions :math:`\alpha_i(\psi) = k_i \psi` (D.5).

    :math:`\psi_r = \prod_i (d/dt + k_i)\, h`, so the ECBF gains are the
    coefficients of :math:`\prod_i (s + k_i)` (remark D.1): :math:`K_b = [c_0, \dots, c_{r-1}]`.
    """
    k = float_array(class_k, "HOCBF class-K gains", "must be numbers [k_1, ..., k_r]").reshape(-1)
    if k.size == 0 or np.any(k <= 0) or not np.all(np.isfinite(k)):
        raise ParameterError(
            f"HOCBF class-K gains must be one or more positive finite numbers [k_1, ..., k_r], got {k.tolist()}"
        )
    poly = np.poly(-k)  # highest power first, leading 1
    return np.array(poly[1:][::-1], dtype=np.float64)


class ECBFCondition(Condition):
    r"""Exponential CBF of relative degree r with gains :math:`K_b` (3.7), (3.9).

    Row: :math:`L_gL_f^{r-1}h\,u \ge -L_f^r h - K_b\,\eta_b(x)`.
    """

    kind = "ECBF"

    def __init__(self, barrier: Barrier, model: ControlAffineModel, gains: Sequence[float]) -> None:
        super().__init__(barrier, model)
        self.gains = check_hurwitz_gains(gains, self.r, barrier.name)

    def _psi0_expr(self) -> sp.Expr:
        r""":math:`\psi_0 = K_b \eta_b` (4.2) as an expression of the states."""
        d = self.barrier.derivatives(self.model)
        return sum((float(k) * e for k, e in zip(self.gains, d.lie_f[: self.r])), sp.Integer(0))

    def row_exprs(self) -> tuple[list[list[sp.Expr]], list[sp.Expr]]:
        d = self.barrier.derivatives(self.model)
        return [list(d.lg_lf)], [-d.lie_f[self.r] - self._psi0_expr()]

    def rows(self, x: npt.ArrayLike, t: float | Array = 0.0) -> tuple[Array, Array]:
        return self._rows_from_exprs(np.asarray(x, dtype=np.float64))


class RECBFCondition(ECBFCondition):
    r"""Robust ECBF in its worst-case form (4.1)-(4.6), two rows per barrier.

    With :math:`h^{(r)} = \mu_b + \Delta_1 + \Delta_2\mu_b`, :math:`|\Delta_1| \le \Delta_{1,max}`,
    :math:`|\Delta_2| \le \Delta_{2,max}`, the ECBF condition
    :math:`\psi_0 + h^{(r)} \ge 0` holds for every admissible uncertainty iff
    :math:`\psi_0 - \Delta_{1,max} + (1 \pm \Delta_{2,max})\mu_b \ge 0` (both signs).
    (4.4)-(4.5) print :math:`\max(\psi_0^p, \psi_0^n)`, the CLF form; for a
    ">= 0" condition the worst case is :math:`\psi_0 - \Delta_{1,max}`.
    ``delta1_max`` is in the units of :math:`h^{(r)}`; ``delta2_max`` in [0, 1).
    """

    kind = "RECBF"

    def __init__(
        self,
        barrier: Barrier,
        model: ControlAffineModel,
        gains: Sequence[float],
        delta1_max: float,
        delta2_max: float,
    ) -> None:
        super().__init__(barrier, model, gains)
        self.delta1_max = _non_negative("delta1_max", delta1_max)
        self.delta2_max = _non_negative("delta2_max", delta2_max)
        if self.delta2_max >= 1.0:
            raise ParameterError(
                f"delta2_max must be in [0, 1) (the input gain may not change sign), got {delta2_max!r}"
            )

    @property
    def n_rows(self) -> int:
        return 2

    def row_exprs(self) -> tuple[list[list[sp.Expr]], list[sp.Expr]]:
        # (4.6): the worst case of (4.1) over delta_2 in [-delta2_max, delta2_max], one row per sign
        d = self.barrier.derivatives(self.model)
        lg, lf, psi0 = list(d.lg_lf), d.lie_f[self.r], self._psi0_expr()
        scales = (1.0 + self.delta2_max, 1.0 - self.delta2_max)
        return [[s * e for e in lg] for s in scales], [-s * lf - psi0 + self.delta1_max for s in scales]


HdSpec = float | Callable[[float], Sequence[float]]


class SMCBFCondition(Condition):
    r"""Sliding-mode CBF (4.7)-(4.20).

    Sliding variable :math:`s = (d/dt + \lambda)^{r-1}\tilde h`, :math:`\tilde h = h - h_d` (4.10);
    :math:`\dot s = h^{(r)} - h_d^{(r)} + O(\lambda, \tilde h)` (4.12);
    :math:`\mu_{eq} = h_d^{(r)} - O` (4.13); row (4.19)-(4.20):
    :math:`L_gL_f^{r-1}h\,u \ge \mu_{eq} - K_{smc}\,\mathrm{sat}(s/\Phi) - L_f^r h`.

    Parameters
    ----------
    lam : float
        :math:`\lambda_{cbf} > 0`, 1/s.
    eta : float
        :math:`\eta_{cbf} > 0` of the sliding condition (4.11).
    phi : float
        boundary-layer thickness :math:`\Phi > 0` (4.17), in the units of s.
    delta_max : float
        uncertainty bound :math:`\Delta_{max} \ge 0` (4.9), units of :math:`h^{(r)}`.
    h_d : float or callable
        desired value :math:`h_d \ge 0` (constant), or a function of time
        returning :math:`(h_d, \dot h_d, \dots, h_d^{(r)})`.
    k_smc : float, optional
        :math:`K_{smc} \ge \Delta_{max} + \eta` (4.16); default the bound itself.
    """

    kind = "SMCBF"

    def __init__(
        self,
        barrier: Barrier,
        model: ControlAffineModel,
        lam: float,
        eta: float,
        phi: float,
        delta_max: float,
        h_d: HdSpec = 0.0,
        k_smc: float | None = None,
    ) -> None:
        super().__init__(barrier, model)
        self.lam = _positive("lam", lam)
        self.eta = _positive("eta", eta)
        self.phi = _positive("phi", phi)
        self.delta_max = _non_negative("delta_max", delta_max)
        bound = self.delta_max + self.eta
        self.k_smc = bound if k_smc is None else _positive("k_smc", k_smc)
        if self.k_smc < bound:
            raise ParameterError(
                f"k_smc = {k_smc!r} violates the sliding condition (4.16): it must be >= delta_max + eta = {bound}"
            )
        #: a constant desired value and its (zero) derivatives, else None (``h_d`` a function of time)
        self._constant: list[float] | None = None
        if callable(h_d):
            self._h_d: Callable[[float], Sequence[float]] = h_d
        else:
            self._h_d = functools.partial(constant_h_d, _non_negative("h_d", h_d), self.r)
            self._constant = self._h_d(0.0)
        # binomial weights of (d/dt + lam)^(r-1): s = sum_k c_k htilde^(k)
        r = self.r
        self._c = np.array([math.comb(r - 1, k) * self.lam ** (r - 1 - k) for k in range(r)])

    def h_d(self, t: float) -> Array:
        v = np.asarray(self._h_d(float(t)), dtype=np.float64)
        if v.shape != (self.r + 1,):
            raise ParameterError(f"h_d(t) must return {self.r + 1} values (h_d and {self.r} derivatives), got {v!r}")
        return v

    def sliding(self, eta: Array, hd: Array) -> Array:
        """s (4.10) from eta and the desired-value derivatives."""
        return (eta - hd[..., : self.r]) @ self._c

    @property
    def params(self) -> tuple[sp.Symbol, ...]:  # type: ignore[override]
        r""":math:`h_d, \dot h_d, \dots, h_d^{(r)}`, the desired value and its derivatives, given at each time
        when ``h_d`` is a function (a constant is part of the expressions)."""
        return () if self._constant is not None else sp.symbols(f"h_d0:{self.r + 1}", real=True)

    def row_params(self, t: float) -> Array:
        return self.h_d(t)

    def row_exprs(self) -> tuple[list[list[sp.Expr]], list[sp.Expr]]:
        d = self.barrier.derivatives(self.model)
        r, c = self.r, [float(v) for v in self._c]
        hd = self.params or tuple(sp.Float(v) for v in self._constant)  # type: ignore[union-attr]
        ht = [d.lie_f[i] - hd[i] for i in range(r)]  # htilde and its derivatives up to r-1
        # O = sum_{k=0}^{r-2} c_k htilde^(k+1): the rest of s-dot besides htilde^(r) (4.12)
        O = sum((c[k] * ht[k + 1] for k in range(r - 1)), sp.Integer(0))
        s = sum((c[k] * ht[k] for k in range(r)), sp.Integer(0))
        mu_eq = hd[r] - O  # (4.13)
        sat = sp.Max(-1.0, sp.Min(1.0, s / self.phi))  # (4.17)
        return [list(d.lg_lf)], [mu_eq - self.k_smc * sat - d.lie_f[r]]

    def rows(self, x: npt.ArrayLike, t: float | Array = 0.0) -> tuple[Array, Array]:
        return self._rows_from_exprs(np.asarray(x, dtype=np.float64), t)


@functools.lru_cache(maxsize=32)
def constant_h_d(value: float, r: int, t: float) -> list[float]:
    """A constant desired value of the SMCBF, ``(h_d, 0, ..., 0)`` with ``r`` zero derivatives at any time ``t``
    (a module-level function, so that a shield with the default ``h_d`` pickles)."""
    return [value] + [0.0] * r


class DCBFCondition(Condition):
    r"""Discrete-time CBF (5.7): :math:`h(x_{k+1}) - h(x_k) + \gamma_d h(x_k) \ge 0`.

    The next state is predicted with the zero-order hold of the model over the
    control period ``dt``: :math:`x_{k+1} = G x_k + H u_k + w`, exact when the
    model is affine (as the thesis's (6.16)); a non-affine model is linearized
    about the current state (the prediction is then first-order in dt). The
    barrier is linearized about the prediction with zero input,
    :math:`\bar x = G x_k + w`: exact for barriers affine in the state, as
    (6.21); for other barriers the row is the first-order expansion of (5.7).

    Row: :math:`\nabla h(\bar x) H u \ge (1 - \gamma_d) h(x_k) - h(\bar x)`,
    which for (6.21)-(6.22) is (6.23)-(6.24). ``gamma_d`` in (0, 1].
    """

    kind = "DCBF"

    def __init__(self, barrier: Barrier, model: ControlAffineModel, gamma_d: float, dt: float) -> None:
        self.barrier = barrier
        self.model = model
        self.r = 1
        barrier.check_states(model)
        g = float(gamma_d) if is_real(gamma_d) else math.nan
        if not (0.0 < g <= 1.0):
            raise ParameterError(f"gamma_d must be in (0, 1], got {gamma_d!r}")
        self.gamma_d = g
        self.dt = _positive("dt", dt)
        self.affine = model.is_affine()
        if self.affine:
            self._G, self._H, self._w = model.discretize_affine(self.dt)
        grad = sp.Matrix([barrier.h_expr]).jacobian(sp.Matrix(barrier.states))
        self._grad = compile_vector(list(grad), barrier.states)

    def predict(self, x: Array) -> tuple[Array, Array]:
        """Prediction with zero input, ``x_bar`` (…, n), and the input matrix ``H`` (…, n, m)."""
        if self.affine:
            return affine_map(self._G, x, self._w), np.broadcast_to(self._H, x.shape[:-1] + self._H.shape)
        # about x_k: e' = A e + f(x_k) + B u, e(0) = 0, so e(dt) = Gamma (f(x_k) + B u), Gamma = int_0^dt e^{As} ds
        n, m = self.model.n, self.model.m
        xs = x.reshape(-1, n)
        zero = np.zeros(m)
        A, B = self.model.linearize(xs, zero)
        f0 = self.model.x_dot(xs, zero)
        _, GB = zoh(A, np.concatenate([B, f0[:, :, None]], axis=2), self.dt)  # one exponential per state
        return (xs + GB[:, :, m]).reshape(x.shape), GB[:, :, :m].reshape(x.shape[:-1] + (n, m))

    def row_exprs(self) -> tuple[list[list[sp.Expr]], list[sp.Expr]] | None:
        r"""For an affine model, the row as expressions: :math:`\bar x = G x + w` substituted (exact)."""
        if not self.affine:
            return None
        xs, h = self.barrier.states, self.barrier.h_expr
        G, H, w = self._G, self._H, self._w
        n, m = H.shape
        xbar = {xs[i]: sum((float(G[i, j]) * xs[j] for j in range(n)), sp.Float(w[i])) for i in range(n)}
        grad = [sp.diff(h, s).xreplace(xbar) for s in xs]
        A = [sum((grad[i] * float(H[i, k]) for i in range(n)), sp.Integer(0)) for k in range(m)]
        return [A], [(1.0 - self.gamma_d) * h - h.xreplace(xbar)]

    def rows(self, x: npt.ArrayLike, t: float | Array = 0.0) -> tuple[Array, Array]:
        x = np.asarray(x, dtype=np.float64)
        if self.affine:
            return self._rows_from_exprs(x)
        return self.rows_from_prediction(x, *self.predict(x))

    def rows_from_prediction(self, x: Array, xbar: Array, H: Array) -> tuple[Array, Array]:
        """The row at ``x`` from a :meth:`predict` of ``x`` (conditions on one model and ``dt`` share it)."""
        h_now = self.barrier.value(x)
        h_bar = self.barrier.value(xbar)
        grad = self._grad(xbar)  # (…, n)
        A = np.einsum("...n,...nm->...m", grad, H)
        b = (1.0 - self.gamma_d) * h_now - h_bar
        return A[..., None, :], b[..., None]
