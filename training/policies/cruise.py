r"""The adaptive cruise control laws of section 6.4.

Application 1 (6.4.2): the vehicle has a 0.5 s input delay; a Smith predictor
(6.61)-(6.62) feeds the controller with the delay-free model's prediction. Our
``CruiseDelay-v0`` observes the commands already sent, so the prediction is a
function of the observation: simulate the nominal model (exact zero-order
hold) over the delay with those commands, from the measured state. With an
exact model the prediction error :math:`e_p` of Fig. 30 is zero and this is the
Smith predictor's :math:`\hat y(t + \tau_d) + e_p(t)`; the same predicted state
feeds the CBF (the notes on (6.67): "with the Smith predictor, v_h is the
predicted speed"; we predict the gap too).

* :class:`SmithPIPolicy`: the incremental PI (6.66) on the predicted speed.
* :class:`ClfCbfPolicy`: the CLF-CBF QP (2.15) with V = (v_c - v_h)^2 (6.65)/(6.69).
* :func:`smith_state_fn`: the predicted state, for a shield's ``state_fn``.
* :class:`AccUpperLevel`: Application 2's upper level (6.68)-(6.72), the CLF-CBF QP with drag feedback.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numba
import numpy as np

from safe_envs.cruise_common import headway_barrier, v_h
from safe_envs.cruise_delay import CruiseDelayEnv
from safe_envs.errors import ParameterError
from safe_envs.kernels import affine_row
from safe_envs.model import ControlAffineModel
from safe_envs.types import Array
from shields.clf_cbf import ClfCbfQP
from training.policies.base import NominalPolicy

__all__ = [
    "SmithPredictor",
    "SmithPIPolicy",
    "ClfCbfPolicy",
    "AccUpperLevel",
    "smith_state_fn",
    "smith_state_fn_batch",
]


class SmithPredictor:
    """Predict the state ``d`` periods ahead with the nominal affine model and the pending commands."""

    def __init__(self, model: ControlAffineModel, dt: float, delay_steps: int) -> None:
        G, H, w = model.discretize_affine(dt)  # (views into one exponential: made contiguous for the loop)
        self.G, self.H, self.w = (np.ascontiguousarray(v) for v in (G, H, w))
        self._h = np.ascontiguousarray(self.H[:, 0])
        self.n, self.d = model.n, int(delay_steps)

    def __call__(self, x: Array, pending: Array) -> Array:
        """``x`` (n,) measured state, ``pending`` the last d commands, oldest first (or batches (B, n), (B, d))."""
        x = np.asarray(x, dtype=np.float64)
        pending = np.asarray(pending, dtype=np.float64).reshape(x.shape[:-1] + (-1,))
        if not self.d:
            return x
        rows = x.reshape(-1, self.n)
        cmds = pending.reshape(rows.shape[0], -1)
        out = _predict(self.G, self._h, self.w, rows, cmds, self.d)
        return out.reshape(x.shape)

    def split(self, obs: Array) -> tuple[Array, Array, float]:
        """(state, pending commands, cruise speed) from a ``CruiseDelay-v0`` observation."""
        return obs[: self.n], obs[self.n : self.n + self.d], float(obs[self.n + self.d])


@numba.njit(cache=True)
def _predict(G: Array, H: Array, w: Array, x: Array, pending: Array, d: int) -> Array:
    """Rows of ``x+ = G x + (H u + w)`` over the last ``d`` columns of ``pending``, in one loop
    (:func:`safe_envs.kernels.affine_row`: one state and a batch get the same numbers)."""
    n = G.shape[0]
    out = np.empty(x.shape)
    y, z, c = np.empty(n), np.empty(n), np.empty(n)
    for b in range(x.shape[0]):  # element loops, no views or swaps of arrays (each costs a reference count)
        for i in range(n):
            y[i] = x[b, i]
        for j in range(pending.shape[1] - d, pending.shape[1]):
            for i in range(n):
                c[i] = H[i] * pending[b, j] + w[i]
            affine_row(G, y, c, z)
            for i in range(n):
                y[i] = z[i]
        for i in range(n):
            out[b, i] = y[i]
    return out


def _delay_plant(env: gym.Env) -> CruiseDelayEnv:
    """The ``CruiseDelay-v0`` plant under ``env``'s wrappers; a :class:`ParameterError` for another env."""
    base = env.unwrapped
    if not isinstance(base, CruiseDelayEnv):
        raise ParameterError(f"the Smith-predicted state needs CruiseDelay-v0, got {type(base).__name__}")
    return base


def smith_state_fn(env: gym.Env) -> Callable[[gym.Env], Array]:
    """A shield ``state_fn`` giving the Smith-predicted state of a ``CruiseDelay-v0`` env."""
    base = _delay_plant(env)
    return functools.partial(_smith_state, SmithPredictor(base.model, base.dt, base.nominal_delay_steps))


def smith_state_fn_batch(venv: Any) -> Callable[[Any], Array]:
    """:func:`smith_state_fn` for the vector env of ``CruiseDelay-v0``: the predicted states (N, n)."""
    base = venv.template
    return functools.partial(_smith_states, SmithPredictor(base.model, base.dt, base.nominal_delay_steps))


def _smith_state(pred: SmithPredictor, env: gym.Env) -> Array:
    base = _delay_plant(env)
    return pred(base.measured_state, base.pending_inputs)


def _smith_states(pred: SmithPredictor, venv: Any) -> Array:
    return pred(venv.measured_state, venv.memory("sent"))


class SmithPIPolicy(NominalPolicy):
    r"""Incremental PI (6.66) on the Smith-predicted speed, for ``CruiseDelay-v0``.

    :math:`u_k = u_{k-1} + K_P (e_k - e_{k-1}) + K_I T e_k`, :math:`e_k = v_c - \hat v_h(k + d)`,
    with :math:`u_{k-1}` the last command actually sent (read from the observation,
    so that a shield's correction is accounted for), clipped to [0, 100] %.
    """

    def __init__(
        self,
        model: ControlAffineModel,
        dt: float,
        delay_steps: int,
        kp: float = 10.0,
        ki: float = 5.0,
        u_max: float = 100.0,
    ) -> None:
        self.pred = SmithPredictor(model, dt, delay_steps)
        self.kp, self.ki, self.dt, self.u_max = float(kp), float(ki), float(dt), float(u_max)
        self._e_prev: float | None = None
        self._u_prev = 0.0

    def reset(self) -> None:
        self._e_prev, self._u_prev = None, 0.0

    def act(self, obs: Array) -> Array:
        x, pending, vc = self.pred.split(obs)
        e = vc - self.pred(x, pending)[0]
        u_prev = float(pending[-1]) if pending.size else self._u_prev
        e_prev = e if self._e_prev is None else self._e_prev
        u = u_prev + self.kp * (e - e_prev) + self.ki * self.dt * e
        u = min(max(u, 0.0), self.u_max)
        self._e_prev, self._u_prev = e, u
        return np.array([u])


class ClfCbfPolicy(NominalPolicy):
    """The CLF-CBF QP (2.15) on the Smith-predicted state of ``CruiseDelay-v0`` (section 6.4.2.3).

    V = (v_c - v_h)^2 (6.65), h = x_r - tau_th v_h, H = diag(1, p_delta), F = 0, the throttle within
    ``throttle_range`` (%; the thesis's closed form has no bounds, see ``CruiseDelay-v0``).
    """

    def __init__(
        self,
        model: ControlAffineModel,
        dt: float,
        delay_steps: int,
        cruise_speed: float,
        c_v: float = 5.0,
        gamma: float = 10.0,
        p_delta: float = 100.0,
        tau_th: float = 1.8,
        throttle_range: tuple[float, float] = (0.0, 100.0),
    ) -> None:
        self.pred = SmithPredictor(model, dt, delay_steps)
        self.qp = ClfCbfQP(
            model,
            (cruise_speed - v_h) ** 2,
            [headway_barrier(tau_th)],
            c_v=c_v,
            gamma=gamma,
            H=np.diag([1.0, p_delta]),
            input_bounds=throttle_range,
        )

    def act(self, obs: Array) -> Array:
        x, pending, _ = self.pred.split(obs)
        return self.qp(self.pred(x, pending))


class AccUpperLevel(NominalPolicy):
    """Application 2's upper level (6.68)-(6.72): the CLF-CBF QP with drag feedback and comfort bounds.

    Its action is the force per mass ``u`` (m/s^2); :meth:`desired_acceleration` is the
    acceleration a_h* (m/s^2) it asks of the lower level.
    """

    def __init__(
        self, env: Any, c_v: float = 5.0, gamma: float = 1.0, p_delta: float = 100.0, comfort: float = 2.0
    ) -> None:
        p = env.nominal_params.vehicle() if hasattr(env.nominal_params, "vehicle") else env.nominal_params
        self.p, self.n = p, env.model.n
        vc = env.scenario.cruise_speed
        self.qp = ClfCbfQP(
            env.model,
            (v_h - vc) ** 2,
            [headway_barrier(p.time_headway)],
            c_v=c_v,
            gamma=gamma,
            H=2 * np.diag([1.0, p_delta]),
            F=lambda x: -2 * np.stack([self.drag(x), np.zeros_like(self.drag(x))], axis=-1),
            input_bounds=lambda x: (-comfort + self.drag(x), comfort + self.drag(x)),
        )

    #: the QP has no memory: one instance serves a batch of envs (act_batch)
    stateless_batch = True

    def drag(self, x: Array) -> Any:
        """F_r / M_h (m/s^2) at the state x (n,) or states (B, n)."""
        return self.p.drag(x[..., 0]) / self.p.mass

    def act(self, obs: Array) -> Array:
        return self.qp(obs[: self.n])

    def act_batch(self, obs: Array) -> Array:
        return self.qp.solve_batch(obs[:, : self.n])[0]

    def desired_acceleration(self, obs: Array, u: Array) -> float:
        """a_h* = u - F_r / M_h (6.68), m/s^2."""
        return float(u[0] - self.drag(obs[: self.n]))
