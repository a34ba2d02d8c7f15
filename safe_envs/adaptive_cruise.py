r"""Adaptive cruise control, application 2, upper level (thesis section 6.4.3.1).

The host vehicle seen by the upper-level controller (6.68):

.. math::

    \dot v_h = -F_r(v_h)/M_h + u, \qquad \dot x_r = v_l - v_h, \qquad (\dot v_l = 0 \text{ in the model})

with :math:`u = F_w / M_h` (m/s^2) the wheel force per unit mass, and the
aerodynamic drag :math:`F_r = \tfrac12 \rho C_{ad} A_f (v_h - w_x)^2`,
:math:`\rho = P_{abs} / (R T_a)` (the printed formula omits the gas constant
R = 287.05 J/(kg K), see the notes). The desired acceleration handed to the
lower level is :math:`a_h^* = u - F_r/M_h`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
import sympy as sp

from safe_envs.base import resolve_params
from safe_envs.cruise_common import CruiseEnv, CruiseScenario, headway_barrier, v_h, v_l, x_r
from safe_envs.model import ControlAffineModel, Dynamics
from safe_envs.types import Array

__all__ = ["VehicleParams", "AdaptiveCruiseEnv", "upper_level_model"]


u_acc = sp.Symbol("u", real=True)


@dataclass(frozen=True)
class VehicleParams:
    """Host vehicle of section 6.4.3.2 (SI units)."""

    #: parameters of either sign (the others must be positive; see :func:`safe_envs.base.replace_params`)
    ANY_SIGN: ClassVar[tuple[str, ...]] = ("wind_speed",)
    #: parameters that may be zero (the others must be positive)
    ZERO_ALLOWED: ClassVar[tuple[str, ...]] = ("drag_coefficient",)

    mass: float = 1500.0  # kg, M_h
    command_mass: float = 1500.0  # kg, mass the command u = F_w / M converts with (the nominal M_h)
    air_temperature: float = 273.0  # K, T_a
    drag_coefficient: float = 0.3  # -, C_ad
    frontal_area: float = 4.0  # m^2, A_f
    air_pressure: float = 101325.0  # Pa, P_abs
    wind_speed: float = 0.0  # m/s, w_x
    gas_constant: float = 287.05  # J/(kg K), R of dry air (missing from the printed formula)
    time_headway: float = 1.8  # s, tau_th

    @property
    def air_density(self) -> float:
        """rho = P_abs / (R T_a), kg/m^3."""
        return self.air_pressure / (self.gas_constant * self.air_temperature)

    def drag(self, speed: float) -> float:
        """Aerodynamic drag F_r (N) at host speed ``speed`` (m/s)."""
        return 0.5 * self.air_density * self.drag_coefficient * self.frontal_area * (speed - self.wind_speed) ** 2

    def perturbed(self) -> VehicleParams:
        """Mismatch of our choice (the thesis has none here): mass +30 %, drag coefficient +20 %."""
        return dataclasses.replace(self, mass=self.mass * 1.3, drag_coefficient=self.drag_coefficient * 1.2)


def drag_expr(p: VehicleParams) -> sp.Expr:
    """F_r(v_h) / M_h as an expression, m/s^2."""
    return 0.5 * p.air_density * p.drag_coefficient * p.frontal_area * (v_h - p.wind_speed) ** 2 / p.mass


def upper_level_dynamics(p: VehicleParams) -> Dynamics:
    """The upper-level model (6.68) with state [v_h, x_r, v_l] and input u = F_w / M (m/s^2)."""
    f = [-drag_expr(p), v_l - v_h, 0]
    g = [[p.command_mass / p.mass], [0], [0]]
    return Dynamics((v_h, x_r, v_l), (u_acc,), f, g, "ACC upper level (6.68)")


@lru_cache(maxsize=32)
def upper_level_model(p: VehicleParams = VehicleParams()) -> ControlAffineModel:
    """The compiled model of :func:`upper_level_dynamics`."""
    return ControlAffineModel.from_dynamics(upper_level_dynamics(p))


class AdaptiveCruiseEnv(CruiseEnv):
    r"""Adaptive cruise control, upper level (thesis section 6.4.3).

    ## Description
    The host follows a leader; the action is the wheel force per unit mass.
    The headway barrier ``x_r - 1.8 v_h >= 0`` (6.70) is the safety limit. The
    comfort bound ``-2 <= a_h* <= 2`` m/s^2 of the thesis belongs to the
    controller and the shield, not to the action space.

    ## Action Space
    | index | action | unit | range |
    |---|---|---|---|
    | 0 | u = F_w / M_h, wheel force per unit mass | m/s^2 | [-0.8 g, 0.5 g] (tyre limits, our choice) |

    ## Observation Space
    | index | observation | unit |
    |---|---|---|
    | 0 | v_h, host speed | m/s |
    | 1 | x_r, gap to the leader | m |
    | 2 | v_l, leader speed | m/s |
    | 3 | v_c, cruise speed (reference) | m/s |

    ## Rewards
    ``r = -((v_h - v_c) / v_c)^2``.

    ## Starting State
    From the scenario (``"app2"`` by default: gap 80 m, v_h = 10 m/s,
    v_c = 25 m/s, leader at 22 m/s braking at 1 m/s^2 to 12 m/s from t = 30 s;
    ``"sim1"``-``"sim3"`` are application 1's). ``initial_state="random"``:
    v_h uniform in [0, v_c], gap = 1.8 v_h + U(5, 60) m.

    ## Episode End
    Terminated on collision (x_r <= 0). Truncated at 6000 steps (60 s at 0.01 s).
    The host speed never goes below 0 (brakes hold, they do not reverse).

    ## Arguments
    ``dynamics`` ("perturbed": mass +30 %, drag coefficient +20 %),
    ``params``, ``nominal_params`` (fields of :class:`VehicleParams`), ``dt``
    (default 0.01 s), ``substeps``, ``scenario``, ``initial_state``, ``render_mode``.

    ## Version History
    * v0: initial version.
    """

    true_dynamics = staticmethod(upper_level_dynamics)
    action_labels = ("u = F_w / M_h (m/s^2)",)

    def __init__(
        self,
        *,
        dynamics: str = "nominal",
        params: Mapping[str, float] | None = None,
        nominal_params: Mapping[str, float] | None = None,
        dt: float = 0.01,
        substeps: int = 1,
        scenario: str | CruiseScenario = "app2",
        initial_state: str = "thesis",
        render_mode: str | None = None,
    ) -> None:
        nominal, true = resolve_params(VehicleParams(), dynamics, params, nominal_params)
        self.params = true
        self.nominal_params = nominal
        self._setup_scenario(scenario, initial_state)
        barrier = headway_barrier(nominal.time_headway)
        g0 = 9.81
        super().__init__(
            model=upper_level_model(nominal),
            true_model=upper_level_model(true),
            barriers=(barrier,),
            candidate_barriers={"cbf": (barrier,)},
            action_low=[-0.8 * g0],
            action_high=[0.5 * g0],
            dt=dt,
            substeps=substeps,
            render_mode=render_mode,
        )

    def initial_state_batch(self, rngs: Sequence[np.random.Generator], options: Mapping[str, Any]) -> Array:
        return self._cruise_initial(rngs, options, ())

    def _backup_set(self) -> tuple[sp.Expr, ...]:
        r"""{v_h <= tau_th b, h >= 0} with b = -u_low M_cmd / M the braking deceleration at the bound (m/s^2).

        Under full braking :math:`\dot h = v_l - v_h + \tau_{th} (b + F_r / M) \ge 0` while
        :math:`v_h \le \tau_{th} b` and :math:`v_l \ge 0`, and :math:`v_h` only falls: h never decreases."""
        p = self.nominal_params
        b = -float(self.action_space.low[0]) * p.command_mass / p.mass
        tau = p.time_headway
        return (tau * b - v_h, x_r - tau * v_h)
