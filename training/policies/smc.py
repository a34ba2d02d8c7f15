r"""Sliding-mode control of the MIMO MAGLEV plate (appendix F), designed on the nominal model.

With :math:`y = [r_1, r_2, r_3]` (6.44)-(6.46), :math:`\ddot y = f_y(x) + g_y(x) w` (F.1):
:math:`f_y = L_f^2 y`, :math:`g_y = L_g L_f y`, derived here symbolically from the
model (they are (F.2)-(F.15)). Sliding surface :math:`s = \dot{\tilde y} + \lambda\tilde y`
(F.16), equivalent control (F.19), boundary-layer law (F.22):

.. math::

    w = \bar g_y^{-1}\big(-\bar f_y + \ddot y_d - \lambda\dot{\tilde y} - K\,\mathrm{sat}(s/\Phi)\big).

The gain :math:`K` follows (F.21) for an input-gain mismatch
:math:`g_y^{-1}\bar g_y = \beta I` and :math:`f_y = \bar f_y`:
:math:`K = \beta\eta + (\beta - 1)(|\bar f_y| + |\ddot y_d - \lambda\dot{\tilde y}|)`
(elementwise). ``beta = 1.5`` covers the thesis's plate mass +50 %.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import sympy as sp

from safe_envs.errors import ParameterError
from safe_envs.kernels import batch_function
from safe_envs.maglev import MaglevParams, maglev_model, output_exprs
from safe_envs.types import Array
from training.policies.base import NominalPolicy

__all__ = ["MaglevSMCPolicy"]

ReferenceFn = Callable[[float], tuple[Array, Array, Array]]


class MaglevSMCPolicy(NominalPolicy):
    """SMC (F.16)-(F.22) of the three plate positions.

    Parameters
    ----------
    reference : callable t -> (r_d, r_d', r_d'')
        The reference and its derivatives (``MaglevEnv.reference_derivatives``).
    dt : float
        Control period (s); the policy keeps its own clock (reset on ``reset``).
    lam, eta, phi : sequences of 3
        lambda (1/s), eta (m/s^2), boundary layer Phi (m/s); (6.54): 50, 30, 0.05.
    beta : float
        Input-gain mismatch the gain K covers (F.21).
    params : MaglevParams
        The nominal parameters.
    """

    def __init__(
        self,
        reference: ReferenceFn,
        dt: float,
        lam: Sequence[float] = (50, 50, 50),
        eta: Sequence[float] = (30, 30, 30),
        phi: Sequence[float] = (0.05, 0.05, 0.05),
        beta: float = 1.5,
        params: MaglevParams | None = None,
    ) -> None:
        self.lam, self.eta, self.phi = (np.asarray(v, dtype=float).reshape(3) for v in (lam, eta, phi))
        if np.any(self.lam <= 0) or np.any(self.eta <= 0) or np.any(self.phi <= 0):
            raise ParameterError(f"lam, eta and phi must be positive, got {self.lam}, {self.eta}, {self.phi}")
        if beta < 1:
            raise ParameterError(f"beta must be >= 1 (the mismatch K covers), got {beta!r}")
        self.beta = float(beta)
        self.reference, self.dt = reference, float(dt)
        params = MaglevParams() if params is None else params
        params = MaglevParams() if params is None else params
        model = maglev_model(params)
        y = sp.Matrix(output_exprs(params))
        X = sp.Matrix(model.states)
        ydot = y.jacobian(X) * model.f_expr  # L_f y (L_g y = 0: relative degree 2)
        J = ydot.jacobian(X)
        fy = J * model.f_expr
        gy = J * model.g_expr
        self._y = batch_function(list(y) + list(ydot), model.states)  # (one compiled loop, not a lambdified call)
        self._fg = batch_function(list(fy) + list(gy), model.states)
        self.n = model.n
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    clocked_batch = True

    def act(self, obs: Array) -> Array:
        u = self.act_batch_at(np.asarray(obs)[None, :], self._k)[0]
        self._k += 1
        return u

    def act_batch_at(self, obs: Array, k: int) -> Array:
        """(F.22) for N plates (N, obs_dim) at the policy's ``k``-th period, t = k dt (s); (N, 3) currents."""
        x = obs[:, : self.n]
        yy = self._y(x)
        y, ydot = yy[:, :3], yy[:, 3:]
        fg = self._fg(x)
        fy, gy = fg[:, :3], fg[:, 3:].reshape(-1, 3, 3)
        yd, yd1, yd2 = self.reference(k * self.dt)
        e, e1 = y - yd, ydot - yd1
        s = e1 + self.lam * e  # (F.16)
        nominal = yd2 - self.lam * e1
        K = self.beta * self.eta + (self.beta - 1.0) * (np.abs(fy) + np.abs(nominal))  # (F.21)
        rhs = -fy + nominal - K * np.clip(s / self.phi, -1.0, 1.0)
        return np.linalg.solve(gy, rhs[..., None])[..., 0]  # (F.22)
