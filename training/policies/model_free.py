r"""Model-free control (appendix G, Fliess and Join 2013) and the ACC lower level (6.73)-(6.76).

Ultra-local model of order one, :math:`\dot y = \phi + \alpha u` (G.5), with
:math:`\alpha` chosen by the designer and :math:`\phi` estimated on a sliding window
by the algebraic estimator (G.10), integrals by the trapezoidal rule (G.11)-(G.14):

.. math::

    \hat\phi = -\frac{6}{T^3}\int_0^T (T - 2\tau)\, y(\tau)\, d\tau
               - \frac{6\alpha}{T^3}\int_0^T (T\tau - \tau^2)\, u(\tau)\, d\tau .

Control (G.6): :math:`u = (-\hat\phi + \dot y_d - K_P e)/\alpha`, :math:`e = y - y_d`.

The ACC lower level (6.4.3.3) runs one such controller for the throttle and one
for the brake, with :math:`y = a_h` and :math:`y_d = a_h^*`; the brake's
:math:`\alpha` is negative (it decelerates). The thesis's printed (6.73)-(6.74)
swap y and u (":math:`\dot u_{th} = \phi_{th} + \alpha_{th} a_h`"); (6.75)-(6.76) and
appendix G fix the form used here. Both pedals are off when
:math:`|a_h^*| < 2\times10^{-5}` (dead-zone), and each output passes a unit-gain
low-pass filter of time constant 0.5 s.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from safe_envs.errors import ParameterError
from safe_envs.types import Array

__all__ = ["AlgebraicEstimator", "ModelFreeController", "PedalLowerLevel"]


def _trapezoid(f: Array, h: float) -> float:
    """(G.11): h/2 (f_0 + 2 f_1 + ... + 2 f_{N-1} + f_N)."""
    return float(h * (f.sum() - 0.5 * (f[0] + f[-1])))


class AlgebraicEstimator:
    r"""Sliding-window estimate of :math:`\phi` in :math:`\dot y = \phi + \alpha u` (G.10)-(G.14).

    ``window`` samples of period ``dt`` (s); :math:`T = (window - 1)\,dt`.
    """

    def __init__(self, alpha: float, dt: float, window: int) -> None:
        if window < 3:
            raise ParameterError(f"window must have at least 3 samples, got {window!r}")
        self.alpha, self.dt, self.window = float(alpha), float(dt), int(window)
        T = (self.window - 1) * self.dt
        tau = np.arange(self.window) * self.dt
        self._wy = T - 2 * tau
        self._wu = T * tau - tau**2
        self._c = 6.0 / T**3
        self.y: deque[float] = deque(maxlen=self.window)
        self.u: deque[float] = deque(maxlen=self.window)

    def reset(self) -> None:
        self.y.clear()
        self.u.clear()

    def update(self, y: float, u: float) -> float:
        """Add the sample (y, u) and return the estimate (0 until the window is full)."""
        self.y.append(float(y))
        self.u.append(float(u))
        if len(self.y) < self.window:
            return 0.0
        Y, U = np.array(self.y), np.array(self.u)
        return -self._c * (_trapezoid(self._wy * Y, self.dt) + self.alpha * _trapezoid(self._wu * U, self.dt))


class ModelFreeController:
    """Intelligent proportional controller (G.6) with the algebraic estimator."""

    def __init__(self, alpha: float, kp: float, dt: float, window: int, u_range: tuple[float, float]) -> None:
        if alpha == 0:
            raise ParameterError("alpha must be non-zero")
        self.est = AlgebraicEstimator(alpha, dt, window)
        self.alpha, self.kp, self.lo, self.hi = float(alpha), float(kp), *map(float, u_range)
        self.phi = 0.0

    def reset(self) -> None:
        self.est.reset()
        self.phi = 0.0

    def control(self, y: float, y_d: float, y_d_dot: float, u_applied: float) -> float:
        """Update the estimate with the last applied input and return the next command, within its range."""
        self.phi = self.est.update(y, u_applied)
        u = (-self.phi + y_d_dot - self.kp * (y - y_d)) / self.alpha
        return min(max(u, self.lo), self.hi)


class PedalLowerLevel:
    """Throttle and brake model-free controllers (6.73)-(6.76), dead-zone and 0.5 s output filters."""

    def __init__(
        self,
        dt: float,
        alpha_th: float = 0.05,
        alpha_br: float = -0.25,
        kp_th: float = 2.0,
        kp_br: float = 2.0,
        window: int = 20,
        deadzone: float = 2e-5,
        filter_tau: float = 0.5,
    ) -> None:
        self.dt = float(dt)
        self.throttle = ModelFreeController(alpha_th, kp_th, dt, window, (0.0, 100.0))
        self.brake = ModelFreeController(alpha_br, kp_br, dt, window, (0.0, 100.0))
        self.deadzone, self.filter_tau = float(deadzone), float(filter_tau)
        self.reset()

    def reset(self) -> None:
        self.throttle.reset()
        self.brake.reset()
        self.out = np.zeros(2)
        self._a_ref_prev: float | None = None

    def __call__(self, a_h: float, a_ref: float) -> Array:
        """Pedals [throttle, brake] (%) so that the acceleration a_h (m/s^2) tracks a_ref."""
        a_dot = 0.0 if self._a_ref_prev is None else (a_ref - self._a_ref_prev) / self.dt
        self._a_ref_prev = a_ref
        th = self.throttle.control(a_h, a_ref, a_dot, self.out[0])
        br = self.brake.control(a_h, a_ref, a_dot, self.out[1])
        if abs(a_ref) < self.deadzone:
            cmd = np.zeros(2)
        elif a_ref > 0:
            cmd = np.array([th, 0.0])
        else:
            cmd = np.array([0.0, br])
        k = self.dt / (self.filter_tau + self.dt)  # unit-gain first-order low-pass, backward Euler
        self.out = self.out + k * (cmd - self.out)
        return self.out.copy()
