r"""Adaptive cruise control, application 2, lower level: a vehicle driven by pedals.

The thesis's lower-level simulation uses a MathWorks vehicle model (engine
maps, driveline, gear shifts) that cannot be used here. Its honest stand-in is
a vehicle whose throttle and brake reach the wheels through lags and a
nonlinearity that the controller does not know (appendix G, model-free control):

.. math::

    \dot v_h = a_{th} - a_{br} - F_r(v_h)/M_h - c_{rr} g, \qquad
    \dot a_{th} = \frac{A_{th}\, P(v_h)\, u_{th}/100 - a_{th}}{\tau_{th}}, \qquad
    \dot a_{br} = \frac{A_{br}\, u_{br}/100 - a_{br}}{\tau_{br}},

with :math:`P(v) = 1/(1 + v / v_{knee})` (traction falling with speed, as an
engine of limited power), state :math:`[v_h, x_r, v_l, a_{th}, a_{br}]`.

``model`` is the upper-level model (6.68) on :math:`[v_h, x_r, v_l]`, the one the
upper-level controller and a shield on :math:`a_h^*` may use; the pedal
dynamics are the plant's only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
import sympy as sp

from safe_envs.adaptive_cruise import VehicleParams, drag_expr, upper_level_model
from safe_envs.base import resolve_params
from safe_envs.cruise_common import CruiseEnv, CruiseScenario, headway_barrier, v_h, v_l, x_r
from safe_envs.model import ControlAffineModel, Dynamics
from safe_envs.types import Array

__all__ = ["PedalVehicleParams", "AdaptiveCruisePedalsEnv", "pedal_model"]

a_th, a_br = sp.symbols("a_th a_br", real=True)
u_th, u_br = sp.symbols("u_th u_br", real=True)


@dataclass(frozen=True)
class PedalVehicleParams:
    """Pedal-level vehicle (our stand-in for the thesis's Simulink vehicle)."""

    #: parameters that may be zero (the others must be positive)
    ZERO_ALLOWED: ClassVar[tuple[str, ...]] = ("rolling_resistance", "drag_coefficient")

    mass: float = 1500.0  # kg, M_h
    max_traction: float = 4.0  # m/s^2 at full throttle and low speed, A_th
    max_braking: float = 8.0  # m/s^2 at full brake, A_br
    throttle_lag: float = 0.5  # s, tau_th
    brake_lag: float = 0.3  # s, tau_br
    knee_speed: float = 25.0  # m/s, v_knee of the traction fall-off
    rolling_resistance: float = 0.01  # -, c_rr
    drag_coefficient: float = 0.3  # -, C_ad (air and car as in VehicleParams)

    def perturbed(self) -> PedalVehicleParams:
        """Mismatch of our choice: mass +30 % (a loaded car)."""
        return dataclasses.replace(self, mass=self.mass * 1.3)

    def vehicle(self) -> VehicleParams:
        """The upper-level view of this vehicle."""
        return VehicleParams(mass=self.mass, command_mass=self.mass, drag_coefficient=self.drag_coefficient)


def pedal_dynamics(p: PedalVehicleParams) -> Dynamics:
    """The pedal vehicle, state [v_h, x_r, v_l, a_th, a_br], inputs [u_th, u_br] in %."""
    grav = 9.81
    f = [
        a_th - a_br - drag_expr(p.vehicle()) - p.rolling_resistance * grav,
        v_l - v_h,
        0,
        -a_th / p.throttle_lag,
        -a_br / p.brake_lag,
    ]
    P = 1 / (1 + v_h / p.knee_speed)
    g = [
        [0, 0],
        [0, 0],
        [0, 0],
        [p.max_traction * P / (100 * p.throttle_lag), 0],
        [0, p.max_braking / (100 * p.brake_lag)],
    ]
    return Dynamics((v_h, x_r, v_l, a_th, a_br), (u_th, u_br), f, g, "pedal vehicle")


@lru_cache(maxsize=32)
def pedal_model(p: PedalVehicleParams = PedalVehicleParams()) -> ControlAffineModel:
    """The compiled model of :func:`pedal_dynamics`."""
    return ControlAffineModel.from_dynamics(pedal_dynamics(p))


class AdaptiveCruisePedalsEnv(CruiseEnv):
    r"""Adaptive cruise control with throttle and brake pedals (thesis section 6.4.3.3).

    ## Description
    The same road as ``AdaptiveCruise-v0``, but the actions are pedals that
    reach the wheels through lags unknown to the controller (see
    :mod:`safe_envs.cruise_pedals`). For the upper level + model-free lower
    level architecture of the thesis.

    ## Action Space
    | index | action | unit | range |
    |---|---|---|---|
    | 0 | throttle u_th | % | [0, 100] |
    | 1 | brake u_br | % | [0, 100] |

    ## Observation Space
    | index | observation | unit |
    |---|---|---|
    | 0 | v_h | m/s |
    | 1 | x_r | m |
    | 2 | v_l | m/s |
    | 3 | a_h, measured host acceleration | m/s^2 |
    | 4 | v_c (reference) | m/s |

    ``measured_state`` is [v_h, x_r, v_l], the state of ``model`` (6.68).

    ## Rewards
    ``r = -((v_h - v_c) / v_c)^2``.

    ## Starting State
    As ``AdaptiveCruise-v0`` (scenario "app2" by default), the lags at rest.

    ## Episode End
    As ``AdaptiveCruise-v0``: terminated on collision (x_r <= 0), truncated at 6000 steps (60 s at
    0.01 s); the host speed never goes below 0.

    ## Arguments
    ``dynamics`` ("perturbed": mass +30 %), ``params``, ``nominal_params``
    (fields of :class:`PedalVehicleParams`), ``dt`` (default 0.01 s),
    ``substeps``, ``scenario``, ``initial_state``, ``render_mode``.

    ## Version History
    * v0: initial version.
    """

    extra_observation_names = ("a_h",)

    true_dynamics = staticmethod(pedal_dynamics)
    action_state = "state"
    action_labels = ("throttle u_th (%)", "brake u_br (%)")

    #: the lag-state deceleration a_br - a_th (m/s^2) the backup set requires, as a fraction of A_br
    BACKUP_DECEL_FRACTION: ClassVar[float] = 0.5

    @property
    def action_model(self) -> ControlAffineModel:
        """The pedal vehicle's model at the nominal parameters (:func:`pedal_model`), on the full state
        [v_h, x_r, v_l, a_th, a_br]: a shield on the pedals is given the lags (our choice; the thesis's
        model-free lower level does not know them)."""
        return pedal_model(self.nominal_params)

    def braking_action(self) -> tuple[float, ...]:
        """No throttle, full brake (%)."""
        return (0.0, 100.0)

    def _backup_set(self) -> tuple[sp.Expr, ...]:
        r"""{v_h <= tau_th d_0, h >= 0, a_br - a_th >= d_0}, d_0 = ``BACKUP_DECEL_FRACTION`` A_br (m/s^2).

        Under no throttle and full brake, :math:`\dot a_{br} = (A_{br} - a_{br})/\tau_{br} \ge 0` (a_br
        never exceeds A_br from rest) and :math:`\dot a_{th} = -a_{th}/\tau_{th} \le 0` (a_th >= 0):
        a_br - a_th never decreases. So the host decelerates by at least d_0 (drag and rolling resistance only
        add), v_h only falls, and :math:`\dot h = v_l - v_h + \tau_{th}(a_{br} - a_{th} + F_r/M + c_{rr} g)
        \ge -v_h + \tau_{th} d_0 \ge 0` for any leader with v_l >= 0: h never decreases."""
        p = self.nominal_params
        d0 = self.BACKUP_DECEL_FRACTION * p.max_braking
        tau = p.vehicle().time_headway
        return (tau * d0 - v_h, x_r - tau * v_h, a_br - a_th - d0)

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
        nominal, true = resolve_params(PedalVehicleParams(), dynamics, params, nominal_params)
        self.params = true
        self.nominal_params = nominal
        self._setup_scenario(scenario, initial_state)
        barrier = headway_barrier(nominal.vehicle().time_headway)
        super().__init__(
            model=upper_level_model(nominal.vehicle()),
            true_model=pedal_model(true),
            barriers=(barrier,),
            candidate_barriers={"cbf": (barrier,)},
            action_low=[0.0, 0.0],
            action_high=[100.0, 100.0],
            dt=dt,
            substeps=substeps,
            render_mode=render_mode,
        )

    @property
    def acceleration(self) -> float:
        """Host acceleration a_h (m/s^2) at the current state and applied pedals."""
        return float(self._derivative(self.t, self._xs, self._u_applied)[0])

    def extra_obs_batch(self, t: Array, x: Array, u_applied: Array, memory: dict[str, Array], deriv: Any) -> Array:
        return deriv(t, x, u_applied)[:, :1]

    def _extra_obs(self) -> tuple[float, ...]:
        return (self.acceleration,)

    def initial_state_batch(self, rngs: Sequence[np.random.Generator], options: Mapping[str, Any]) -> Array:
        return self._cruise_initial(rngs, options, (0.0, 0.0))
