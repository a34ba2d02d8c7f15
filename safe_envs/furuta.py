r"""Furuta pendulum (thesis section 6.2).

An arm rotating in the horizontal plane, driven by a 12 V DC motor through a
PWM duty cycle in [-1, 1], carries a pendulum rotating in the vertical plane.

The equations of motion come from the Lagrangian (6.25)-(6.35), derived here
with SymPy:

.. math::

    V = m_1 g l_1 \cos\theta_1 \quad (6.26), \qquad
    K_0 = \tfrac12 I_0 \dot\theta_0^2,\; I_0 = \tfrac{m_0 (2 l_0)^2}{12} + m_0 d^2
    \quad (6.27)-(6.28), \\
    K_1 = \tfrac12 I_1 \dot\theta_1^2 + \tfrac{m_1}{2}\big(l_1^2\dot\theta_1^2
    + r^2\dot\theta_0^2 + l_1^2\dot\theta_0^2\sin^2\theta_1
    + 2 r l_1 \dot\theta_0\dot\theta_1\cos\theta_1\big),\; I_1 = \tfrac{m_1 (2 l_1)^2}{12}
    \quad (6.29)-(6.30), \\
    Q_0 = \tau - b_0\dot\theta_0,\; Q_1 = -b_1\dot\theta_1,\;
    \tau = \tfrac{K_t}{R_m}(12\,\mathrm{PWM} - K_e\dot\theta_0) \quad (6.33)-(6.35),

state :math:`x = [\theta_0, \theta_1, \dot\theta_0, \dot\theta_1]` (arm angle,
pendulum angle from upright, rad; their rates, rad/s). Its linearization about
upright is (6.37).

Safety limit: :math:`|\theta_1| \le 0.061` rad (3.5 deg). "Real dynamics": the
arm mass :math:`m_0` increased by 65.14 %.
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

from safe_envs.barrier import symmetric_limit
from safe_envs.base import check_choice, resolve_params
from safe_envs.model import ControlAffineModel, Dynamics
from safe_envs.pendulum_common import AngleLimitedEnv
from safe_envs.scenarios import PulseReference, make_pulse_reference, pulses_batch
from safe_envs.types import Array

__all__ = ["FurutaParams", "FurutaPendulumEnv", "furuta_model", "STATES", "INPUTS"]


theta0, theta1, theta0_dot, theta1_dot = sp.symbols("theta0 theta1 theta0_dot theta1_dot", real=True)
pwm = sp.Symbol("pwm", real=True)
STATES = (theta0, theta1, theta0_dot, theta1_dot)
INPUTS = (pwm,)
STATE_UNITS = {"theta0": "rad", "theta1": "rad", "theta0_dot": "rad/s", "theta1_dot": "rad/s"}


@dataclass(frozen=True)
class FurutaParams:
    """Parameters of section 6.2.1 (SI units)."""

    #: parameters of either sign (the others must be positive; see :func:`safe_envs.base.replace_params`)
    ANY_SIGN: ClassVar[tuple[str, ...]] = ("arm_com",)
    #: parameters that may be zero (the others must be positive)
    ZERO_ALLOWED: ClassVar[tuple[str, ...]] = ("arm_damping", "pendulum_damping", "gravity")

    arm_mass: float = 0.393  # kg, m_0
    pendulum_mass: float = 0.068  # kg, m_1
    arm_length: float = 0.365  # m, 2 l_0 (full length)
    pendulum_length: float = 0.207  # m, 2 l_1 (full length)
    pendulum_radius: float = 0.210  # m, r: fixed axis to pendulum
    arm_com: float = 0.022  # m, d: centre of mass of the arm w.r.t. the fixed axis
    gravity: float = 9.81  # m/s^2
    torque_constant: float = 0.02  # N m / A, K_t
    back_emf_constant: float = 0.08  # V s / rad, K_e
    armature_resistance: float = 2.4  # ohm, R_m
    arm_damping: float = 1e-4  # N m / (rad/s), b_0
    pendulum_damping: float = 1e-6  # N m / (rad/s), b_1
    supply_voltage: float = 12.0  # V, PWM = 1 gives this voltage (6.32)
    theta1_max: float = 0.061  # rad, safety bound on |theta1| (3.5 deg)

    @property
    def arm_inertia(self) -> float:
        """I_0 = m_0 (2 l_0)^2 / 12 + m_0 d^2 (6.28), kg m^2."""
        return self.arm_mass * self.arm_length**2 / 12 + self.arm_mass * self.arm_com**2

    @property
    def pendulum_inertia(self) -> float:
        """I_1 = m_1 (2 l_1)^2 / 12 (6.30), kg m^2."""
        return self.pendulum_mass * self.pendulum_length**2 / 12

    def perturbed(self) -> FurutaParams:
        """The thesis's "real dynamics": arm mass m_0 increased by 65.14 % (section 6.2.2)."""
        return dataclasses.replace(self, arm_mass=self.arm_mass * 1.6514)


def furuta_dynamics(p: FurutaParams) -> Dynamics:
    """The nonlinear control-affine Furuta model from the Lagrangian (6.25)-(6.35)."""
    t = sp.Symbol("t")
    q0, q1 = sp.Function("q0")(t), sp.Function("q1")(t)
    d0, d1 = sp.diff(q0, t), sp.diff(q1, t)
    l1 = p.pendulum_length / 2
    r = p.pendulum_radius
    m1 = p.pendulum_mass
    K0 = p.arm_inertia * d0**2 / 2
    K1 = p.pendulum_inertia * d1**2 / 2 + m1 / 2 * (
        l1**2 * d1**2 + r**2 * d0**2 + l1**2 * d0**2 * sp.sin(q1) ** 2 + 2 * r * l1 * d0 * d1 * sp.cos(q1)
    )
    V = m1 * p.gravity * l1 * sp.cos(q1)
    L = K0 + K1 - V
    c = p.torque_constant / p.armature_resistance
    tau = c * (p.supply_voltage * pwm - p.back_emf_constant * d0)
    Q = [tau - p.arm_damping * d0, -p.pendulum_damping * d1]
    eqs = [sp.diff(sp.diff(L, dq), t) - sp.diff(L, qq) - Qi for qq, dq, Qi in zip((q0, q1), (d0, d1), Q)]
    a0, a1 = sp.symbols("a0 a1")
    subs_dd = {sp.diff(q0, t, 2): a0, sp.diff(q1, t, 2): a1}
    subs_x = {d0: theta0_dot, d1: theta1_dot, q0: theta0, q1: theta1}
    eqs = [e.subs(subs_dd).subs(subs_x) for e in eqs]
    M, rhs = sp.linear_eq_to_matrix(eqs, [a0, a1])
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    acc = [(M[1, 1] * rhs[0] - M[0, 1] * rhs[1]) / det, (M[0, 0] * rhs[1] - M[1, 0] * rhs[0]) / det]
    xdot = [theta0_dot, theta1_dot, acc[0], acc[1]]
    f = [e.subs(pwm, 0) for e in xdot]
    g = [[sp.diff(e, pwm)] for e in xdot]
    return Dynamics(STATES, INPUTS, f, g, "Furuta pendulum")


@lru_cache(maxsize=32)
def furuta_model(p: FurutaParams = FurutaParams()) -> ControlAffineModel:
    """The compiled model of :func:`furuta_dynamics`."""
    return ControlAffineModel.from_dynamics(furuta_dynamics(p))


class FurutaPendulumEnv(AngleLimitedEnv):
    r"""Furuta pendulum balanced at upright (thesis section 6.2).

    ## Description
    The arm angle follows its reference (zero) while the pendulum is kept
    upright and its reference receives short pulses; ``|theta1|`` must stay
    within ``theta1_max = 0.061`` rad (3.5 deg). Equations in
    :mod:`safe_envs.furuta`.

    ## Action Space
    | index | action | unit | range |
    |---|---|---|---|
    | 0 | motor PWM duty cycle (sign = direction) | - | [-1, 1] |

    ## Observation Space
    | index | observation | unit |
    |---|---|---|
    | 0 | theta0, arm angle | rad |
    | 1 | theta1, pendulum angle from upright | rad |
    | 2 | theta0_dot | rad/s |
    | 3 | theta1_dot | rad/s |
    | 4 | theta0_ref | rad |
    | 5 | theta1_ref | rad |

    ## Rewards
    ``r = -((theta1 - theta1_ref) / theta1_max)^2 - 0.1 (theta0 - theta0_ref)^2 - 0.01 u^2``.

    ## Starting State
    ``initial_state="thesis"``: at rest upright (theta1_ini = 0). ``"random"``:
    theta0 in [-0.1, 0.1], theta1 in [-0.03, 0.03] rad, rates in [-0.05, 0.05] rad/s.

    ## Episode End
    Terminated when ``|theta1| > pi/4``. Truncated at 10 000 steps (10 s at 1 ms).

    ## Arguments
    ``dynamics`` ("perturbed": arm mass +65.14 %, the thesis's real dynamics),
    ``params``, ``nominal_params``, ``dt`` (default 0.001 s), ``substeps``,
    ``reference`` ("pulses": 0.2 s pulses of +/-0.052 rad on theta1_ref every 2 s
    from t = 1 s, alternating sign), ``initial_state``, ``render_mode``.

    ## Version History
    * v0: initial version.
    """

    reference_names = ("theta0_ref", "theta1_ref")
    ANGLE_INDEX = 1
    limit_label = "|theta_1| / theta_1,max (-)"
    action_labels = ("PWM duty cycle (-)",)
    barrier_unit = "rad^2"
    REFERENCE_INDEX = 1
    BACKUP_GAIN = (-0.1812, -8.8716, -0.2146, -0.9226)  # (6.39)
    BACKUP_SOURCE = "LQR (6.39) without its arm-angle term, saturated"
    BACKUP_SCALES = (3.0, 0.06, 3.0, 3.0)  # rad, rad, rad/s, rad/s
    BACKUP_HORIZON = 2.0  # s
    #: the arm angle theta0 is cyclic (in neither the dynamics nor the barrier): the backup law leaves it
    #: free, and its backup set is a cylinder along it (slowest pole -2.86 1/s, against -1.12 with the term)
    BACKUP_FREE = (0,)

    true_dynamics = staticmethod(furuta_dynamics)

    def __init__(
        self,
        *,
        dynamics: str = "nominal",
        params: Mapping[str, float] | None = None,
        nominal_params: Mapping[str, float] | None = None,
        dt: float = 0.001,
        substeps: int = 1,
        reference: str | dict[str, float] | PulseReference | None = "pulses",
        initial_state: str = "thesis",
        render_mode: str | None = None,
    ) -> None:
        nominal, true = resolve_params(FurutaParams(), dynamics, params, nominal_params)
        check_choice("initial_state", initial_state, ("thesis", "random"))
        self.params = true
        self.nominal_params = nominal
        model = furuta_model(nominal)
        self.linear_model: ControlAffineModel = model.linearized(name="Furuta pendulum (6.37)")
        limit = symmetric_limit(theta1, nominal.theta1_max, STATES, "theta1", "(6.40)")
        super().__init__(
            model=model,
            true_model=furuta_model(true),
            barriers=limit["quadratic"],
            candidate_barriers={  # the thesis's name, and names that say what the barrier is
                "ecbf": limit["quadratic"],
                "pair": limit["pair"],
                "quadratic": limit["quadratic"],
                "linear_pair": limit["pair"],
            },  # fmt: skip
            action_low=[-1.0],
            action_high=[1.0],
            dt=dt,
            substeps=substeps,
            render_mode=render_mode,
        )
        self.pulses = make_pulse_reference(reference, 0.052)
        self.initial_state_mode = initial_state

    @property
    def angle_max(self) -> float:
        return self.nominal_params.theta1_max

    def _reference(self, t: float) -> tuple[float, ...]:
        return (0.0, 0.0 if self.pulses is None else self.pulses(t))

    def reference_batch(self, t: Array) -> Array:
        return np.stack([np.zeros(t.shape), pulses_batch(self.pulses, t)], axis=1)

    def initial_box(self) -> tuple[Array, Array, Array]:
        return np.zeros(4), np.array([-0.1, -0.03, -0.05, -0.05]), np.array([0.1, 0.03, 0.05, 0.05])

    def _reward(self, x: tuple[float, ...], u: tuple[float, ...], ref: tuple[float, ...]) -> float:
        e1 = (x[1] - ref[1]) / self.nominal_params.theta1_max
        e0 = x[0] - ref[0]
        return -(e1 * e1) - 0.1 * e0 * e0 - 0.01 * u[0] * u[0]

    def _draw(self, ax: Any) -> None:
        th0, th1 = float(self._x[0]), float(self._x[1])
        r = self.params.pendulum_radius
        # arm seen from above (top) and pendulum seen along the arm (bottom)
        ax.plot([0, r * math.cos(th0)], [0.3, 0.3 + r * math.sin(th0)], "k-", lw=4)
        L = self.params.pendulum_length
        ax.plot([0, L * math.sin(th1)], [-0.2, -0.2 + L * math.cos(th1)], "b-", lw=4)
        m = self.nominal_params.theta1_max
        for s in (-1, 1):
            ax.plot([0, 1.3 * L * math.sin(s * m)], [-0.2, -0.2 + 1.3 * L * math.cos(s * m)], "r--", lw=1)
        ax.plot([0, 0], [0.3, -0.2], "o", color="0.3", ms=5)  # the two views' pivots: the motor shaft, the arm's tip
        ax.text(-0.28, 0.5, "arm, seen from above (theta0)", fontsize=7)
        ax.text(0.03, -0.23, "pendulum, seen\nalong the arm (theta1)", fontsize=7)
        ax.set_xlim(-0.3, 0.3)
        ax.set_ylim(-0.25, 0.55)
        ax.set_aspect("equal")
        ax.set_title(f"t = {self.t:.2f} s, theta1 = {math.degrees(th1):.2f} deg")
