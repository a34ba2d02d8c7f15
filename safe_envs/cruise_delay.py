r"""Adaptive cruise control, application 1: throttle with an input delay (thesis section 6.4.2).

A Volkswagen Polo on a dynamometer, third gear, identified at 0.5 s (6.59):

.. math:: \frac{V_h(s)}{U_{th}(s)} = \frac{0.1788}{s + 0.2041} e^{-0.5 s},

so :math:`\dot v_h = -0.2041 v_h + 0.1788\, u_{th}(t - 0.5)`, with the throttle
:math:`u_{th}` in [0, 100] %, and :math:`\dot x_r = v_l - v_h` (6.63). Its zero-order
hold at 0.5 s is :math:`0.085/(z - 0.903) z^{-1}` (6.60).

``model`` is the delay-free nominal plant (6.63) (the Smith predictor's
:math:`G_n`); the delay is part of the plant only. ``pending_inputs`` lists the
commands already sent and not yet applied, oldest first.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numba
import numpy as np
import sympy as sp

from safe_envs.base import check_dt, resolve_params
from safe_envs.cruise_common import CruiseEnv, CruiseScenario, headway_barrier, v_h, v_l, x_r
from safe_envs.errors import ParameterError, is_real
from safe_envs.model import ControlAffineModel, Dynamics
from safe_envs.types import Array

__all__ = ["ThrottleVehicleParams", "CruiseDelayEnv", "throttle_model"]

u_th = sp.Symbol("u_th", real=True)


@dataclass(frozen=True)
class ThrottleVehicleParams:
    """Identified vehicle of (6.59)."""

    #: parameters that may be zero (the others must be positive)
    ZERO_ALLOWED: ClassVar[tuple[str, ...]] = ("input_delay",)

    gain: float = 0.1788  # (m/s^2) per % of throttle
    pole: float = 0.2041  # 1/s
    input_delay: float = 0.5  # s
    time_headway: float = 1.8  # s, tau_th

    def perturbed(self) -> ThrottleVehicleParams:
        """Mismatch of our choice (the thesis has none here): gain -15 %, pole +15 %."""
        return dataclasses.replace(self, gain=self.gain * 0.85, pole=self.pole * 1.15)


def throttle_dynamics(p: ThrottleVehicleParams) -> Dynamics:
    """The delay-free plant (6.63), state [v_h, x_r, v_l], input u_th in %."""
    return Dynamics(
        (v_h, x_r, v_l), (u_th,), [-p.pole * v_h, v_l - v_h, 0], [[p.gain], [0], [0]], "ACC application 1 (6.63)"
    )


@lru_cache(maxsize=32)
def throttle_model(p: ThrottleVehicleParams = ThrottleVehicleParams()) -> ControlAffineModel:
    """The compiled model of :func:`throttle_dynamics`."""
    return ControlAffineModel.from_dynamics(throttle_dynamics(p))


@numba.njit(cache=True)
def _push(queue: Array, u: Array) -> Array:
    """Every row of ``queue`` (B, d), oldest first, takes the command ``u[b, 0]`` at its end, in place;
    returns the commands that leave it (B, 1)."""
    B, d = queue.shape
    out = np.empty((B, 1))
    for b in range(B):
        out[b, 0] = queue[b, 0]
        for j in range(d - 1):
            queue[b, j] = queue[b, j + 1]
        queue[b, d - 1] = u[b, 0]
    return out


def _delay_steps(delay: float, dt: float) -> int:
    steps = delay / dt
    if delay < 0 or not math.isclose(steps, round(steps), abs_tol=1e-9):
        raise ParameterError(f"input_delay ({delay} s) must be a non-negative whole number of periods dt = {dt} s")
    return int(round(steps))


class CruiseDelayEnv(CruiseEnv):
    r"""Adaptive cruise control with a delayed throttle (thesis section 6.4.2).

    ## Description
    Throttle-only vehicle (no electronic brake) with a 0.5 s input delay,
    following a leader under the headway barrier ``x_r - 1.8 v_h >= 0``.

    ## Action Space
    | index | action | unit | range |
    |---|---|---|---|
    | 0 | throttle pedal u_th | % | [throttle_min, 100], throttle_min = 0 by default |

    The car has no electronic brake (6.4.2). The thesis's continuous-time
    CLF-CBF simulations solve the QP in closed form, without input bounds, on
    the linear model (6.59), which then reads a negative throttle as braking:
    ``throttle_min=-100`` reproduces that set-up.

    ## Observation Space
    | index | observation | unit |
    |---|---|---|
    | 0 | v_h | m/s |
    | 1 | x_r | m |
    | 2 | v_l | m/s |
    | 3 .. 2 + d | the last d throttle commands sent, oldest first (d = delay / dt) | % |
    | 3 + d | v_c (reference) | m/s |

    ## Rewards
    ``r = -((v_h - v_c) / v_c)^2``.

    ## Starting State
    From ``scenario``: ``"sim1"`` (default; gap 30 m, v_c = 15 m/s), ``"sim2"``
    (20 m, 15 m/s), ``"sim3"`` (170 m, 22 m/s); the host starts at rest.

    ## Episode End
    Terminated on collision. Truncated at 240 steps (120 s at 0.5 s).

    ## Arguments
    ``dt`` (default 0.5 s, the thesis's sampling period; the continuous-time
    CLF-CBF set-up uses a shorter one, e.g. 0.01 s; the delay must be a whole
    number of periods), ``dynamics`` ("perturbed": gain -15 %, pole +15 %),
    ``params``, ``nominal_params``, ``substeps`` (default 1), ``scenario``,
    ``initial_state``, ``render_mode``.

    ## Version History
    * v0: initial version.
    """

    true_dynamics = staticmethod(throttle_dynamics)
    action_labels = ("throttle u_th (%)",)

    def __init__(
        self,
        *,
        dynamics: str = "nominal",
        params: Mapping[str, float] | None = None,
        nominal_params: Mapping[str, float] | None = None,
        dt: float = 0.5,
        substeps: int = 1,
        scenario: str | CruiseScenario = "sim1",
        initial_state: str = "thesis",
        throttle_min: float = 0.0,
        render_mode: str | None = None,
    ) -> None:
        nominal, true = resolve_params(ThrottleVehicleParams(), dynamics, params, nominal_params)
        if not (is_real(throttle_min) and -100.0 <= throttle_min <= 0.0):
            raise ParameterError(f"throttle_min must be in [-100, 0] %, got {throttle_min!r}")
        self.params = true
        self.nominal_params = nominal
        self._setup_scenario(scenario, initial_state)
        barrier = headway_barrier(nominal.time_headway)
        check_dt(dt, substeps)
        self.delay_steps = _delay_steps(true.input_delay, dt)
        self.nominal_delay_steps = _delay_steps(nominal.input_delay, dt)
        # the commands already sent and not yet applied are part of the observation: with them the
        # delayed plant is Markov, and a Smith predictor is a function of the observation
        self.extra_observation_names = tuple(f"u_th[k-{i}]" for i in range(self.nominal_delay_steps, 0, -1))
        super().__init__(
            model=throttle_model(nominal),
            true_model=throttle_model(true),
            barriers=(barrier,),
            candidate_barriers={"cbf": (barrier,), "dcbf": (barrier,)},
            action_low=[float(throttle_min)],
            action_high=[100.0],
            dt=dt,
            substeps=substeps,
            render_mode=render_mode,
        )
        self._fifo: deque[float] = deque()
        self._sent: deque[float] = deque()

    @property
    def pending_inputs(self) -> Array:
        """The last commands sent, oldest first (%): with the nominal delay, those not applied yet."""
        return np.array(self._sent)

    def _reset_extra(self) -> None:
        self._fifo = deque([0.0] * self.delay_steps)
        self._sent = deque([0.0] * self.nominal_delay_steps)

    def _extra_obs(self) -> tuple[float, ...]:
        return tuple(self._sent)

    def memory_batch(self, n: int) -> dict[str, Array]:
        return {"fifo": np.zeros((n, self.delay_steps)), "sent": np.zeros((n, self.nominal_delay_steps))}

    def extra_obs_batch(self, t: Array, x: Array, u_applied: Array, memory: dict[str, Array], deriv: Any) -> Array:
        return memory["sent"].copy()

    def actuate_batch(self, u: Array, memory: dict[str, Array]) -> Array:
        if self.nominal_delay_steps:
            _push(memory["sent"], u)
        if self.delay_steps == 0:
            return u
        return _push(memory["fifo"], u)

    def _actuate(self, u: tuple[float, ...]) -> tuple[float, ...]:
        if self.nominal_delay_steps:
            self._sent.append(u[0])
            self._sent.popleft()
        if self.delay_steps == 0:
            return u
        self._fifo.append(u[0])
        return (self._fifo.popleft(),)

    def initial_state_batch(self, rngs: Sequence[np.random.Generator], options: Mapping[str, Any]) -> Array:
        return self._cruise_initial(rngs, options, ())

    def _backup_set(self) -> tuple[sp.Expr, ...]:
        r"""{x_r - v_h / a >= 0}, a the pole of (6.59) (1/s): the gap left after coasting to rest.

        With the throttle at its lowest (:math:`u_{th} \le 0`), :math:`\tfrac{d}{dt}(x_r - v_h/a) =
        v_l - b u_{th} / a \ge 0` for any leader with :math:`v_l \ge 0`, and
        :math:`h = x_r - \tau_{th} v_h \ge x_r - v_h / a` because :math:`1/a \ge \tau_{th}`."""
        p = self.nominal_params
        if 1.0 / p.pole < p.time_headway:
            raise ParameterError(
                f"the delayed car's backup set needs 1 / pole >= time_headway, got 1 / {p.pole} < {p.time_headway} s"
            )
        return (x_r - v_h / p.pole,)
