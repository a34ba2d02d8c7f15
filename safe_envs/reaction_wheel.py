r"""Reaction wheel pendulum (thesis section 6.1).

An inverted pendulum balanced by a reaction wheel driven by a 12 V DC motor
through a PWM duty cycle in [-1, 1].

Equations of motion. As printed, (6.4)-(6.5) do not reproduce the linear model
(6.10); the model that reproduces every printed entry of (6.10) is (see the
project's notes on the thesis)

.. math::

    I_p \ddot\alpha = (m_p l_{cp} + m_r l_p) g \sin\alpha - \tau, \qquad
    J_r(\ddot\alpha + \ddot\theta) = \tau, \\
    \tau = \frac{K_t}{R_m} (12\,\mathrm{PWM} - K_e \dot\theta)  \quad (6.8), \qquad
    I_p = m_p l_{cp}^2 + m_r l_p^2 + J_p,

with state :math:`x = [\alpha, \dot\alpha, \dot\theta]` (pendulum angle from
upright in rad, its rate in rad/s, wheel speed in rad/s). Upright,
:math:`\alpha = 0`, is unstable. Its linearization is (6.10); its zero-order
hold at 0.02 s is (6.17).

Safety limit: :math:`|\alpha| \le \alpha_{max} = 0.087` rad (5 deg).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
import sympy as sp

from safe_envs.barrier import Barrier, symmetric_limit
from safe_envs.base import check_choice, resolve_params
from safe_envs.errors import ParameterError, is_real
from safe_envs.model import ControlAffineModel, Dynamics
from safe_envs.pendulum_common import AngleLimitedEnv
from safe_envs.rendering import circle_patch
from safe_envs.scenarios import PulseReference, make_pulse_reference, pulses_batch
from safe_envs.types import Array

__all__ = ["ReactionWheelParams", "ReactionWheelPendulumEnv", "reaction_wheel_model", "STATES", "INPUTS"]


alpha, alpha_dot, theta_dot = sp.symbols("alpha alpha_dot theta_dot", real=True)
pwm = sp.Symbol("pwm", real=True)
STATES = (alpha, alpha_dot, theta_dot)
INPUTS = (pwm,)
STATE_UNITS = {"alpha": "rad", "alpha_dot": "rad/s", "theta_dot": "rad/s"}


@dataclass(frozen=True)
class ReactionWheelParams:
    """Parameters of section 6.1.1 (SI units)."""

    #: parameters that may be zero (the others must be positive)
    ZERO_ALLOWED: ClassVar[tuple[str, ...]] = ("gravity",)

    pendulum_mass: float = 0.117  # kg, m_p
    wheel_mass: float = 0.119  # kg, m_r
    pendulum_inertia: float = 6.2533e-4  # kg m^2, J_p
    wheel_inertia: float = 9.4559e-4  # kg m^2, J_r
    pendulum_length: float = 0.14298  # m, l_p (pivot to wheel axis)
    com_distance: float = 0.0987  # m, l_cp (pivot to pendulum centre of mass)
    gravity: float = 9.81  # m/s^2, g
    torque_constant: float = 0.0601  # N m / A, K_t
    back_emf_constant: float = 0.1836  # V / (rad/s), K_e
    armature_resistance: float = 2.44  # ohm, R_m
    supply_voltage: float = 12.0  # V, PWM = 1 gives this voltage (6.7)
    alpha_max: float = 0.087  # rad, safety bound on |alpha| (5 deg)

    @property
    def pivot_inertia(self) -> float:
        """I_p = m_p l_cp^2 + m_r l_p^2 + J_p, kg m^2."""
        return (
            self.pendulum_mass * self.com_distance**2
            + self.wheel_mass * self.pendulum_length**2
            + self.pendulum_inertia
        )

    def perturbed(self) -> ReactionWheelParams:
        """ "Real dynamics" option: the thesis has none; we take the pendulum mass +30 %."""
        return dataclasses.replace(self, pendulum_mass=self.pendulum_mass * 1.3)


def reaction_wheel_dynamics(p: ReactionWheelParams) -> Dynamics:
    r"""The nonlinear control-affine model of the reaction wheel pendulum (see the module docstring)."""
    c = p.torque_constant / p.armature_resistance
    # tau = tau_0(x) + tau_u * pwm  (6.8)
    tau_0 = -c * p.back_emf_constant * theta_dot
    tau_u = c * p.supply_voltage
    grav = (p.pendulum_mass * p.com_distance + p.wheel_mass * p.pendulum_length) * p.gravity
    Ip = p.pivot_inertia
    acc_0 = (grav * sp.sin(alpha) - tau_0) / Ip
    f = [alpha_dot, acc_0, tau_0 / p.wheel_inertia - acc_0]
    g = [[0], [-tau_u / Ip], [tau_u / p.wheel_inertia + tau_u / Ip]]
    return Dynamics(STATES, INPUTS, f, g, "reaction wheel pendulum")


@lru_cache(maxsize=32)
def reaction_wheel_model(p: ReactionWheelParams = ReactionWheelParams()) -> ControlAffineModel:
    """The compiled model of :func:`reaction_wheel_dynamics`."""
    return ControlAffineModel.from_dynamics(reaction_wheel_dynamics(p))


def reaction_wheel_barriers(
    p: ReactionWheelParams, c1: float = 0.5, c2: float = 0.001
) -> dict[str, tuple[Barrier, ...]]:
    """The thesis's CBFs for |alpha| <= alpha_max, by name.

    * ``"ecbf"``: (6.15) alpha_max^2 - alpha^2 (relative degree 2),
    * ``"cbf"``: (6.14) c1 (alpha_max^2 - alpha^2 - c2 alpha_dot^2) (relative degree 1),
    * ``"dcbf"``: the linear pair of (6.21), alpha_max - alpha >= 0 and alpha_max + alpha >= 0.

    Names that say what the barrier is, beside the thesis's: ``"quadratic"`` (= ``"ecbf"``; singular at
    alpha = 0, where L_g L_f h = 0), ``"linear_pair"`` (= ``"dcbf"``; never singular), ``"energy"``
    (= ``"cbf"``).
    """
    a = p.alpha_max
    limit = symmetric_limit(alpha, a, STATES, "alpha", "(6.15)")
    cbf = (Barrier(c1 * (a**2 - alpha**2 - c2 * alpha_dot**2), STATES, name="cbf (6.14)"),)
    return {
        "ecbf": limit["quadratic"], "cbf": cbf, "dcbf": limit["pair"],
        "quadratic": limit["quadratic"], "linear_pair": limit["pair"], "energy": cbf,
    }  # fmt: skip


class ReactionWheelPendulumEnv(AngleLimitedEnv):
    r"""Reaction wheel pendulum balanced at upright (thesis section 6.1).

    ## Description
    A pendulum balanced by a DC-motor-driven reaction wheel. The pendulum angle
    must track a reference made of short pulses while ``|alpha|`` stays within
    ``alpha_max = 0.087`` rad (5 deg). See :mod:`safe_envs.reaction_wheel` for
    the equations.

    ## Action Space
    | index | action | unit | range |
    |---|---|---|---|
    | 0 | motor PWM duty cycle (sign = direction) | - | [-1, 1] |

    Actions outside the range saturate (``info["saturated"]``); NaN raises.

    ## Observation Space
    | index | observation | unit |
    |---|---|---|
    | 0 | alpha, pendulum angle from upright | rad |
    | 1 | alpha_dot | rad/s |
    | 2 | theta_dot, wheel speed | rad/s |
    | 3 | alpha_ref, the reference | rad |

    Indices 0-2 are ``measured_state`` (exact by default; with
    ``encoder_noise=True`` angles carry the uniform quantization noise of the
    encoders, 2 pi/2048 and 2 pi/230.7 rad, and with
    ``velocity_estimate="backward_euler"`` rates are backward differences of
    the measured angles, as in the thesis's realistic simulations).

    ## Rewards
    ``r = -((alpha - alpha_ref) / alpha_max)^2 - 0.01 u^2`` per step.

    ## Starting State
    ``initial_state="thesis"``: alpha = 0.069 rad (4 deg), at rest.
    ``"random"``: uniform in alpha in [-0.06, 0.06] rad, alpha_dot in [-0.1, 0.1] rad/s,
    theta_dot in [-5, 5] rad/s (inside the safe set).

    ## Episode End
    Terminated when ``|alpha| > pi/4`` (fallen). Truncated by the registered
    ``max_episode_steps`` (10 000 steps = 10 s at the default 1 ms).
    A safety violation (``|alpha| > alpha_max``) is ``info["cost"] = 1.0``, not an end.

    ## Arguments
    ``dynamics`` ("nominal" / "perturbed": pendulum mass +30 %, the thesis has no
    mismatch case), ``params`` (plant overrides by field name of
    :class:`ReactionWheelParams`), ``nominal_params``, ``dt`` (control period, s,
    default 0.001: a continuous-time shield applied once per step then behaves
    as in the thesis's continuous simulations; the DLQR/DCBF set-up uses 0.02),
    ``substeps`` (RK4 steps per period), ``reference`` ("pulses": 0.2 s pulses of
    +/-0.140 rad every 2 s from t = 1 s, alternating sign; "none"; or a dict),
    ``deadzone`` (PWM dead-zone, thesis 0.13), ``encoder_noise``,
    ``velocity_estimate``, ``initial_state``, ``render_mode``.

    ## Version History
    * v0: initial version.
    """

    reference_names = ("alpha_ref",)
    ENCODER_RESOLUTION = (2 * math.pi / 2048, 2 * math.pi / 230.7)  # rad: pendulum, wheel
    ANGLE_INDEX = 0
    limit_label = "|alpha| / alpha_max (-)"
    action_labels = ("PWM duty cycle (-)",)
    barrier_unit = "rad^2"
    REFERENCE_INDEX = 0
    BACKUP_GAIN = (-3.906, -0.599, -0.0569)  # (6.12)
    BACKUP_SOURCE = "LQR (6.12), saturated"
    BACKUP_SCALES = (0.087, 1.0, 50.0)  # rad, rad/s, rad/s
    #: the grid of the backup shield's proved cells (shields.proved_set): (low, high, count) of each coordinate
    #: of R (x - x_eq), P = R^T R the backup set's matrix (it holds the certified set's states); and the
    #: parameter rows proved and shipped (factors of the nominal parameters: the nominal plant, the heavy one)
    BACKUP_CELLS = ((-19.5, 19.5, 48), (-20.0, 20.0, 48), (-26.7, 26.7, 48))
    BACKUP_CELL_ROWS: tuple[dict[str, float], ...] = ({}, {"pendulum_mass": 1.3})

    true_dynamics = staticmethod(reaction_wheel_dynamics)

    def __init__(
        self,
        *,
        dynamics: str = "nominal",
        params: Mapping[str, float] | None = None,
        nominal_params: Mapping[str, float] | None = None,
        dt: float = 0.001,
        substeps: int = 1,
        reference: str | dict[str, float] | PulseReference | None = "pulses",
        deadzone: float = 0.0,
        encoder_noise: bool = False,
        velocity_estimate: str = "exact",
        initial_state: str = "thesis",
        render_mode: str | None = None,
    ) -> None:
        nominal, true = resolve_params(ReactionWheelParams(), dynamics, params, nominal_params)
        check_choice("velocity_estimate", velocity_estimate, ("exact", "backward_euler"))
        check_choice("initial_state", initial_state, ("thesis", "random"))
        if not (is_real(deadzone) and 0.0 <= deadzone < 1.0):
            raise ParameterError(f"deadzone must be a PWM duty cycle in [0, 1), got {deadzone!r}")
        self.params = true
        self.nominal_params = nominal
        model = reaction_wheel_model(nominal)
        self.linear_model: ControlAffineModel = model.linearized(name="reaction wheel pendulum (6.10)")
        cands = reaction_wheel_barriers(nominal)
        super().__init__(
            model=model,
            true_model=reaction_wheel_model(true),
            barriers=cands["ecbf"],
            candidate_barriers=cands,
            action_low=[-1.0],
            action_high=[1.0],
            dt=dt,
            substeps=substeps,
            render_mode=render_mode,
        )
        self.pulses = make_pulse_reference(reference, 0.140)
        self.deadzone = float(deadzone)
        self.encoder_noise = bool(encoder_noise)
        self.velocity_estimate = velocity_estimate
        self.initial_state_mode = initial_state
        self._reset_extra()

    @property
    def angle_max(self) -> float:
        return self.nominal_params.alpha_max

    def _reference(self, t: float) -> tuple[float, ...]:
        return (0.0 if self.pulses is None else self.pulses(t),)

    def initial_box(self) -> tuple[Array, Array, Array]:
        return np.array([0.069, 0.0, 0.0]), np.array([-0.06, -0.1, -5.0]), np.array([0.06, 0.1, 5.0])

    def _reset_extra(self) -> None:
        # sensor memory: wheel angle (rad, integrated from its speed), last measured angles, last wheel speed
        self._wheel_angle = 0.0
        self._prev_angles = np.zeros(2)
        self._last_theta_dot = 0.0
        self._fresh = True  # no previous sample yet

    def check_vectorizable(self) -> None:
        if self.encoder_noise or self.velocity_estimate != "exact":
            raise ParameterError(
                "the vector env measures the state exactly: use encoder_noise=False and velocity_estimate='exact' "
                "(the sensor models run in the scalar env)"
            )

    def reference_batch(self, t: Array) -> Array:
        return pulses_batch(self.pulses, t)[:, None]

    def actuate_batch(self, u: Array, memory: dict[str, Array]) -> Array:
        return np.where(np.abs(u) < self.deadzone, 0.0, u) if self.deadzone > 0.0 else u

    def _actuate(self, u: tuple[float, ...]) -> tuple[float, ...]:
        if self.deadzone > 0.0 and abs(u[0]) < self.deadzone:
            return (0.0,)
        return u

    def _measure(self, x: tuple[float, ...]) -> tuple[float, ...]:
        if not self.encoder_noise and self.velocity_estimate == "exact":
            return x
        fresh, self._fresh = self._fresh, False
        if not fresh:
            # wheel angle by the trapezoidal rule over the period (the state holds its speed)
            self._wheel_angle += 0.5 * self.dt * (self._last_theta_dot + x[2])
        self._last_theta_dot = float(x[2])
        angles = np.array([x[0], self._wheel_angle])
        if self.encoder_noise:
            res = np.array(self.ENCODER_RESOLUTION)
            angles = angles + self.np_random.uniform(-res / 2, res / 2)
        if self.velocity_estimate == "exact":
            return (float(angles[0]), x[1], x[2])
        rates = np.array([x[1], x[2]]) if fresh else (angles - self._prev_angles) / self.dt
        self._prev_angles = angles
        return (float(angles[0]), float(rates[0]), float(rates[1]))

    def _reward(self, x: tuple[float, ...], u: tuple[float, ...], ref: tuple[float, ...]) -> float:
        e = (x[0] - ref[0]) / self.nominal_params.alpha_max
        return -(e * e) - 0.01 * u[0] * u[0]

    def _draw(self, ax: Any) -> None:
        a = float(self._x[0])
        lp = self.params.pendulum_length
        tip = (lp * math.sin(a), lp * math.cos(a))
        amax = self.nominal_params.alpha_max
        for s in (-1, 1):
            ax.plot([0, 1.3 * lp * math.sin(s * amax)], [0, 1.3 * lp * math.cos(s * amax)], "r--", lw=1)
        ax.plot([0, tip[0]], [0, tip[1]], "k-", lw=4)
        ax.add_patch(circle_patch(tip, 0.04, "tab:blue"))
        ax.set_xlim(-0.2, 0.2)
        ax.set_ylim(-0.05, 0.25)
        ax.set_aspect("equal")
        ax.set_title(f"t = {self.t:.2f} s, alpha = {math.degrees(a):.2f} deg")
