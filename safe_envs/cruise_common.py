r"""What the three adaptive cruise control plants share (thesis section 6.4).

The host vehicle (speed :math:`v_h`, m/s) follows a leader (speed :math:`v_l`)
at a gap :math:`x_r` (m). The safety condition is the time-headway barrier

.. math:: h = x_r - \tau_{th} v_h \ge 0, \qquad \tau_{th} = 1.8\ \mathrm{s}  \quad (6.70)

((6.67) prints :math:`e_{acc}` in place of :math:`v_h`: a misprint, see the notes).

State convention (our choice). The leader speed is part of the state,
:math:`x = [v_h, x_r, v_l, \dots]`: the radar measures the relative speed, so
:math:`v_l` is measured, and the nominal models treat it as constant
(:math:`\dot v_l = 0`) while the plant moves it along the scenario's leader
profile. This keeps (6.63)/(6.68), in which :math:`\dot x_r = v_l - v_h`, a
plain control-affine model of the state, so that every shield applies as is.

Scenarios. The thesis gives initial gaps and cruise speeds; the leader speed
profiles appear only in figures, so we chose piecewise-linear profiles that
follow the text of 6.4.2.3 and 6.4.3.2 (written in :data:`SCENARIOS`).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.backup import BackupLaw
from safe_envs.barrier import Barrier
from safe_envs.base import SafeControlEnv
from safe_envs.errors import ParameterError, is_real
from safe_envs.types import Array

__all__ = ["CruiseScenario", "SCENARIOS", "CruiseEnv", "headway_barrier", "v_h", "x_r", "v_l"]


v_h, x_r, v_l = sp.symbols("v_h x_r v_l", real=True)
a_l = sp.Symbol("a_l", real=True)  # the leader's acceleration, m/s^2: a signal of time in the derivative
TIME_HEADWAY = 1.8  # s, tau_th


@numba.njit(cache=True)
def _leader_speed_at(ts: Array, vs: Array, ti: float) -> float:
    """The scalar :meth:`CruiseScenario.leader_speed` at time ``ti``: linear between breakpoints."""
    if ti <= ts[0]:
        return vs[0]
    for j in range(ts.shape[0] - 1):
        if ts[j] <= ti < ts[j + 1]:
            return vs[j] + (vs[j + 1] - vs[j]) * (ti - ts[j]) / (ts[j + 1] - ts[j])
    return vs[-1]


@numba.njit(cache=True)
def _leader_speeds(ts: Array, vs: Array, t: Array) -> Array:
    """:func:`_leader_speed_at` at every time of ``t``."""
    out = np.empty(t.shape[0])
    for i in range(t.shape[0]):
        out[i] = _leader_speed_at(ts, vs, t[i])
    return out


@numba.njit(cache=True)
def _after_period(x: Array, ts: Array, vs: Array, t_next: Array) -> Array:
    """The batched :meth:`CruiseEnv._post_integrate` in one loop: the host speed held at 0 or above (the
    brakes do not reverse the car) and the leader's speed set from its profile at ``t_next``."""
    out = x.copy()
    for b in range(x.shape[0]):
        if x[b, 0] < 0.0:
            out[b, 0] = 0.0
        out[b, 2] = _leader_speed_at(ts, vs, t_next[b])
    return out


@numba.njit(cache=True)
def _speed_rewards(x: Array, ref: Array) -> Array:
    """The batched :meth:`CruiseEnv._reward`: minus the squared speed error relative to the cruise speed."""
    out = np.empty(x.shape[0])
    for b in range(x.shape[0]):
        e = (x[b, 0] - ref[b, 0]) / max(ref[b, 0], 1.0)
        out[b] = -(e * e)
    return out


@numba.njit(cache=True)
def _segment_values(ts: Array, values: Array, t: Array) -> Array:
    """``values[k]`` with k the number of breakpoints ``ts`` at or before each time (searchsorted, "right")."""
    out = np.empty(t.shape[0])
    for i in range(t.shape[0]):
        k = 0
        while k < ts.shape[0] and ts[k] <= t[i]:
            k += 1
        out[i] = values[k]
    return out


@dataclass(frozen=True)
class CruiseScenario:
    """Initial condition, cruise speed and leader speed profile of one simulation."""

    gap: float  # m, initial x_r = x_l0 - x_h0
    host_speed: float  # m/s, v_h0
    cruise_speed: float  # m/s, v_c
    leader: tuple[tuple[float, float], ...]  # (t in s, v_l in m/s) breakpoints, linear between
    horizon: float  # s, the length of the thesis's simulation

    def leader_speed(self, t: float) -> float:
        """Leader speed (m/s) at time t (s): linear between breakpoints, constant outside."""
        if t <= self.leader[0][0]:
            return self.leader[0][1]
        for (t0, v0), (t1, v1) in zip(self.leader[:-1], self.leader[1:]):
            if t0 <= t < t1:
                return v0 + (v1 - v0) * (t - t0) / (t1 - t0)
        return self.leader[-1][1]

    @functools.cached_property
    def _breakpoints(self) -> tuple[Array, Array]:
        """The leader's breakpoints as arrays: times (s) and speeds (m/s)."""
        return np.array([p[0] for p in self.leader]), np.array([p[1] for p in self.leader])

    def leader_speed_batch(self, t: Array) -> Array:
        """:meth:`leader_speed` at an array of times (same arithmetic, one compiled loop), m/s."""
        ts, vs = self._breakpoints
        t = np.asarray(t, dtype=np.float64)
        return _leader_speeds(ts, vs, t.reshape(-1)).reshape(t.shape)

    def leader_accel_batch(self, t: Array) -> Array:
        """:meth:`leader_accel` at an array of times, m/s^2."""
        ts, _ = self._breakpoints
        t = np.asarray(t, dtype=np.float64)
        return _segment_values(ts, self._slopes, t.reshape(-1)).reshape(t.shape)

    @functools.cached_property
    def _slopes(self) -> Array:
        """0, the leader's acceleration on each segment between breakpoints (m/s^2), 0."""
        ts, vs = self._breakpoints
        return np.concatenate([[0.0], (vs[1:] - vs[:-1]) / (ts[1:] - ts[:-1]), [0.0]])

    def leader_accel(self, t: float) -> float:
        """Leader acceleration (m/s^2) at time t (s), piecewise constant."""
        for (t0, v0), (t1, v1) in zip(self.leader[:-1], self.leader[1:]):
            if t0 <= t < t1:
                return (v1 - v0) / (t1 - t0)
        return 0.0


#: Scenarios: "sim1".."sim3" are the three simulations of application 1 (6.4.2.3:
#: x_l0 = 30, 20, 170 m; v_h0 = 0; v_c = 15, 15, 22 m/s); "app2" is the upper-level
#: simulation of application 2 (6.4.3.2), whose numbers the thesis shows only in a figure.
SCENARIOS: dict[str, CruiseScenario] = {
    # leader faster than the cruise speed, then it slows below it: the CBF must act
    "sim1": CruiseScenario(30.0, 0.0, 15.0, ((0.0, 20.0), (40.0, 20.0), (50.0, 10.0)), 100.0),
    # slow leader speeding up past the cruise speed: the host never passes it
    "sim2": CruiseScenario(20.0, 0.0, 15.0, ((0.0, 5.0), (10.0, 5.0), (70.0, 20.0)), 100.0),
    # far, slow leader; it speeds up past the cruise speed at 20 s and slows at 80 s
    "sim3": CruiseScenario(
        170.0, 0.0, 22.0, ((0.0, 10.0), (20.0, 10.0), (35.0, 25.0), (80.0, 25.0), (95.0, 10.0)), 120.0
    ),
    # host cruising behind a leader that brakes at 1 m/s^2 from 22 to 12 m/s
    "app2": CruiseScenario(80.0, 10.0, 25.0, ((0.0, 22.0), (30.0, 22.0), (40.0, 12.0)), 60.0),
}


def worst_leader_decel(*extra: CruiseScenario) -> float:
    """The hardest braking of the leader in the shipped scenarios (and ``extra`` ones), m/s^2 (> 0)."""
    slopes = np.concatenate([s._slopes for s in (*SCENARIOS.values(), *extra)])
    return float(max(-slopes.min(), 0.0))


def headway_barrier(tau_th: float = TIME_HEADWAY, states: Sequence[sp.Symbol] = (v_h, x_r, v_l)) -> Barrier:
    """h = x_r - tau_th v_h (6.70), m."""
    return Barrier(x_r - tau_th * v_h, states, name="headway (6.70)")


def resolve_scenario(scenario: str | CruiseScenario) -> CruiseScenario:
    if isinstance(scenario, CruiseScenario):
        return scenario
    if scenario not in SCENARIOS:
        raise ParameterError(f"scenario must be one of {sorted(SCENARIOS)} or a CruiseScenario, got {scenario!r}")
    return SCENARIOS[scenario]


class CruiseEnv(SafeControlEnv):
    """Base of the cruise plants: leader profile, headway barrier, collision, speed >= 0.

    The first three states of every cruise plant are [v_h, x_r, v_l].
    """

    reference_names: ClassVar[tuple[str, ...]] = ("v_c",)
    limit_label = "tau_th v_h / x_r, headway used / required (-)"
    barrier_unit = "m"

    def _setup_scenario(self, scenario: str | CruiseScenario, initial_state: str) -> None:
        if initial_state not in ("thesis", "random"):
            raise ParameterError(f"initial_state must be 'thesis' or 'random', got {initial_state!r}")
        self.scenario = resolve_scenario(scenario)
        self.initial_state_mode = initial_state

    def _reference(self, t: float) -> tuple[float, ...]:
        return (self.scenario.cruise_speed,)

    #: seconds the backup law may take to bring the car into its backup set
    BACKUP_HORIZON: ClassVar[float] = 10.0

    def braking_action(self) -> tuple[float, ...]:
        """The action that brakes hardest: the lowest (the pedal car overrides it)."""
        return tuple(float(v) for v in self.action_space.low)

    def backup_law(self, leader_decel: float | None = None) -> BackupLaw:
        """The backup law of :class:`shields.BackupShield`: the host brakes hardest (:meth:`braking_action`)
        while, in the rollout, the leader brakes at ``leader_decel`` (m/s^2, default the hardest braking of
        the shipped scenarios and this env's, :func:`worst_leader_decel`) until it stops.

        The backup set is the plant's :meth:`_backup_set`, invariant under the braking law for any leader whose
        speed stays >= 0."""
        a = worst_leader_decel(self.scenario) if leader_decel is None else leader_decel
        if not is_real(a) or not (np.isfinite(a) and a >= 0):
            raise ParameterError(f"leader_decel must be a finite deceleration >= 0 (m/s^2), got {a!r}")
        worst = sp.Piecewise((-float(a), v_l > 0), (0.0, True))
        rollout = functools.partial(_leader_braking, self, worst)
        brake = self.braking_action()
        return BackupLaw(
            (0.0,) * self.action_model.n, brake, None, self.BACKUP_HORIZON, self._backup_set(), rollout,
            source=f"brake at {brake}, leader braking at {a} m/s^2",
        )  # fmt: skip

    def _backup_set(self) -> tuple[sp.Expr, ...]:
        """The backup set {s_i(x) >= 0} of the braking law (plant-specific)."""
        raise NotImplementedError

    def _cruise_initial(
        self, rngs: Sequence[np.random.Generator], options: Mapping[str, Any], extra: Sequence[float]
    ) -> Array:
        """Initial states (B, 3 + len(extra)) of B episodes: ``initial_state="random"`` draws the host speed
        uniformly in [0, cruise speed] (m/s) and the gap as the headway limit plus U(5, 60) m, from ``rngs[i]``."""
        s = self.scenario
        n, k = len(rngs), 3 + len(extra)
        if "state" in options:
            x0 = np.asarray(options["state"], dtype=np.float64)
            if x0.shape != (k,) or not np.all(np.isfinite(x0)):
                raise ParameterError(f"options['state'] must be finite with shape ({k},), got {x0!r}")
            return np.tile(x0, (n, 1))
        mode = options.get("initial_state", self.initial_state_mode)
        if mode == "random":
            # rng.uniform(a, b) is a + (b - a) * rng.random(): two draws per episode, host speed first
            u = np.array([rng.random(2) for rng in rngs]).reshape(n, 2)
            vh = 0.0 + s.cruise_speed * u[:, 0]
            gap = TIME_HEADWAY * vh + (5.0 + 55.0 * u[:, 1])
            x = np.empty((n, k))
            x[:, 0], x[:, 1], x[:, 2], x[:, 3:] = vh, gap, s.leader_speed(0.0), extra
            return x
        if mode != "thesis":
            raise ParameterError(f"initial_state must be 'thesis' or 'random', got {mode!r}")
        return np.tile(np.array([s.host_speed, s.gap, s.leader_speed(0.0), *extra]), (n, 1))

    def _derivative(self, t: float, x: Sequence[float], u: Sequence[float]) -> tuple[float, ...]:
        """:meth:`derivative_exprs` on the true model's derivative at (x, u) and the leader's acceleration."""
        d = self.true_model.x_dot_fast(x, u)
        return self._plant_rules[0](*x, *d, self.scenario.leader_accel(t))

    def _post_integrate(self, x: tuple[float, ...]) -> tuple[float, ...]:
        return (max(x[0], 0.0), x[1], self.scenario.leader_speed(self.t + self.dt), *x[3:])

    def reference_batch(self, t: Array) -> Array:
        return np.full((t.shape[0], 1), self.scenario.cruise_speed)

    def derivative_batch(self, t: Array, x: Array, u: Array, x_dot: Any) -> Array:
        """:meth:`derivative_exprs` on a batch: ``x_dot(x, u)`` with each env's parameters."""
        d = x_dot(x, u)
        out = self._plant_rules[1](*x.T, *d.T, self.scenario.leader_accel_batch(t))
        return np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), (x.shape[0],)) for v in out], axis=1)

    derivative_signals = (a_l,)

    def derivative_exprs(self, x_dot: list[sp.Expr]) -> list[sp.Expr]:
        """The plant's rules on the model's derivative ``x_dot``, written once (the scalar env, the batch and
        the vector env's compiled kernel all use them): the leader's acceleration ``a_l`` (a signal of time)
        added to v_l', and the brakes holding a stopped car (v_h' = 0 when v_h <= 0 and v_h' < 0)."""
        d = list(x_dot)
        d[2] = d[2] + a_l
        d[0] = sp.Piecewise((0.0, sp.And(v_h <= 0, d[0] < 0)), (d[0], True))
        return d

    def __getstate__(self) -> dict[str, Any]:
        """As the base's, without the compiled rules (lambdified functions do not pickle; rebuilt on use)."""
        state = super().__getstate__()
        state.pop("_plant_rules", None)
        return state

    @functools.cached_property
    def _plant_rules(self) -> tuple[Any, Any]:
        """:meth:`derivative_exprs` compiled on the state, the model's derivative (its values as arguments)
        and a_l: for floats (``math``) and for columns (NumPy)."""
        states = list(self.true_model.states)
        values = sp.symbols(f"xdot_0:{len(states)}", real=True)
        args = [*states, *values, a_l]
        rules = tuple(self.derivative_exprs(list(values)))
        return sp.lambdify(args, rules, modules="math"), sp.lambdify(args, rules, modules="numpy")

    def signals_batch(self, t: Array) -> Array:
        return self.scenario.leader_accel_batch(t)[:, None]

    def post_integrate_batch(self, x: Array, t_next: Array) -> Array:
        ts, vs = self.scenario._breakpoints
        return _after_period(x, ts, vs, np.ascontiguousarray(t_next, dtype=np.float64))

    def reward_batch(self, x: Array, u: Array, ref: Array, params: Mapping[str, Array] | None = None) -> Array:
        return _speed_rewards(x, ref)

    def _reward(self, x: tuple[float, ...], u: tuple[float, ...], ref: tuple[float, ...]) -> float:
        e = (x[0] - ref[0]) / max(ref[0], 1.0)
        return -(e * e)

    def tracking_error(self) -> float:
        """v_h - v_c, m/s."""
        return float(self._x[0] - self._ref_now[0])

    def limit_ratio(self, x: npt.ArrayLike | None = None) -> float:
        """tau_th v_h / x_r: the headway used over the one required (inf once the gap is gone)."""
        xs = self._x if x is None else np.asarray(x)
        return float(self._tau_th * xs[0] / xs[1]) if xs[1] > 0 else float("inf")

    @functools.cached_property
    def _tau_th(self) -> float:
        """tau_th of the headway barrier x_r - tau_th v_h (read once from the barrier), s."""
        return float(-self.barriers[0].h_expr.coeff(v_h))

    def _terminated(self, x: tuple[float, ...]) -> bool:
        return x[1] <= 0.0  # collision

    def _draw(self, ax: Any) -> None:
        gap = float(self._x[1])
        ax.add_patch(_car(0.0, "tab:blue"))
        ax.add_patch(_car(gap, "tab:red"))
        ax.axvspan(0, TIME_HEADWAY * float(self._x[0]), color="orange", alpha=0.2)
        ax.set_xlim(-10, max(60.0, gap + 20))
        ax.set_ylim(-5, 10)
        ax.set_title(f"t = {self.t:.1f} s, v_h = {self._x[0]:.1f} m/s, gap = {gap:.1f} m")


def _leader_braking(env: CruiseEnv, worst: sp.Expr, x_dot: list[sp.Expr]) -> list[sp.Expr]:
    """The backup rollout's dynamics: the plant's derivative with the leader's acceleration ``worst``."""
    return [e.subs(a_l, worst) for e in env.derivative_exprs(x_dot)]


def _car(x: float, color: str) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x - 4.5, 0.0), 4.5, 1.5, color=color)
