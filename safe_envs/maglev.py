r"""MIMO magnetic levitation plate (thesis section 6.3, after Tsujino et al. 1999).

A Y-shaped plate is levitated by three electromagnets. Vertical, pitching and
rolling motion (6.41)-(6.43), with magnet forces :math:`F_j = k_j w_j / r_j^2`
(6.47) and inputs :math:`w = [V_1^2, V_2^2, V_3^2] \ge 0`, give the
control-affine model (6.48)-(6.51)

.. math::

    f(x) = [\dot x_v, \dot\theta_p, \dot\theta_r, g,
            -M g d \sin\theta_p / J_p, -M g d \sin\theta_r / J_r], \quad
    g(x) \text{ as printed in (6.51)},

with state :math:`x = [x_v, \theta_p, \theta_r, \dot x_v, \dot\theta_p, \dot\theta_r]`
(m, rad, rad, m/s, rad/s, rad/s) and outputs (6.44)-(6.46)

.. math::

    r_1 = x_v - l_1\tan\theta_p,\;
    r_2 = x_v + l_2\tan\theta_p - l_3\tan\theta_r,\;
    r_3 = x_v + l_2\tan\theta_p + l_3\tan\theta_r .

Signs follow the thesis: :math:`x_v` grows in the direction of gravity (it
enters as :math:`+g`), the magnets pull the other way, and the plate
positions are negative numbers (:math:`r_{j0} = -0.05` m); the force model is
singular at :math:`r_j = 0`.

Safety limits: :math:`r_j \in [r_{j,rs} - r_{j,b},\, r_{j,rs} + r_{j,b}]` with
:math:`r_{rs} = (-0.05, -0.07, -0.09)` m, :math:`r_b = 0.01` m, written as the
relative-degree-two barriers (6.56) :math:`h_j = r_{j,b}^2 - (r_j - r_{j,rs})^2`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.backup import BackupLaw, dlqr_gain
from safe_envs.barrier import Barrier
from safe_envs.base import SafeControlEnv, check_choice, initial_states_option, resolve_params
from safe_envs.errors import ParameterError, is_real
from safe_envs.kernels import batch_function
from safe_envs.model import ControlAffineModel, Dynamics, compile_scalar_tuple, compile_vector, zoh
from safe_envs.types import Array, BoolArray

__all__ = ["MaglevParams", "MaglevEnv", "maglev_model", "maglev_outputs", "STATES", "INPUTS"]


x_v, theta_p, theta_r, x_v_dot, theta_p_dot, theta_r_dot = sp.symbols(
    "x_v theta_p theta_r x_v_dot theta_p_dot theta_r_dot", real=True
)
w1, w2, w3 = sp.symbols("w1 w2 w3", real=True)
STATES = (x_v, theta_p, theta_r, x_v_dot, theta_p_dot, theta_r_dot)
INPUTS = (w1, w2, w3)
STATE_UNITS = {
    "x_v": "m",
    "theta_p": "rad",
    "theta_r": "rad",
    "x_v_dot": "m/s",
    "theta_p_dot": "rad/s",
    "theta_r_dot": "rad/s",
}


@dataclass(frozen=True)
class MaglevParams:
    """Parameters of section 6.3.1 (Tsujino et al. 1999) and the bounds of 6.3.2 (SI units)."""

    #: parameters of either sign (the others must be positive; see :func:`safe_envs.base.replace_params`)
    ANY_SIGN: ClassVar[tuple[str, ...]] = ("com_offset", "r1_rs", "r2_rs", "r3_rs")
    #: parameters that may be zero (the others must be positive)
    ZERO_ALLOWED: ClassVar[tuple[str, ...]] = ("gravity",)

    l1: float = 0.306  # m, l_1g
    l2: float = 0.203  # m, l_2g
    l3: float = 0.120  # m, l_3g
    mass: float = 1.93  # kg, M
    gravity: float = 9.81  # m/s^2
    pitch_inertia: float = 6.43e-2  # kg m^2, J_pm
    roll_inertia: float = 1.82e-2  # kg m^2, J_rm
    com_offset: float = 3.24e-3  # m, d_ml
    k1: float = 3.70e-4  # N m^2 / V^2, magnet constant k_1
    k2: float = 1.03e-4  # N m^2 / V^2, k_2
    k3: float = 1.36e-4  # N m^2 / V^2, k_3
    r1_rs: float = -0.05  # m, centre of the safe band of r_1
    r2_rs: float = -0.07  # m
    r3_rs: float = -0.09  # m
    r_b: float = 0.01  # m, half-width of each safe band
    w_max: float = 1.0e4  # V^2, upper bound of each input (100 V); our choice, the thesis prints none

    @property
    def r_rs(self) -> tuple[float, float, float]:
        """Centres of the safe bands, m."""
        return (self.r1_rs, self.r2_rs, self.r3_rs)

    def perturbed(self) -> MaglevParams:
        """The thesis's "real dynamics": plate mass M increased by 50 % (section 6.3.2)."""
        return dataclasses.replace(self, mass=self.mass * 1.5)


#: the arm lengths l_1g, l_2g, l_3g (m) as symbols, for plate positions with each env's geometry
GEOMETRY = sp.symbols("l1 l2 l3", real=True)


def output_exprs(p: MaglevParams) -> list[sp.Expr]:
    """Plate positions r_1, r_2, r_3 (6.44)-(6.46) as expressions of the state, m."""
    return _positions(p.l1, p.l2, p.l3)


def _positions(l1: Any, l2: Any, l3: Any) -> list[sp.Expr]:
    """(6.44)-(6.46) with arm lengths ``l1, l2, l3`` (numbers or the :data:`GEOMETRY` symbols), m."""
    tp, tr = sp.tan(theta_p), sp.tan(theta_r)
    return [x_v - l1 * tp, x_v + l2 * tp - l3 * tr, x_v + l2 * tp + l3 * tr]


def maglev_dynamics(p: MaglevParams) -> Dynamics:
    """The control-affine MAGLEV model (6.48)-(6.51)."""
    r1, r2, r3 = output_exprs(p)
    M, Jp, Jr = p.mass, p.pitch_inertia, p.roll_inertia
    Mgd = M * p.gravity * p.com_offset
    f = [x_v_dot, theta_p_dot, theta_r_dot, p.gravity, -Mgd * sp.sin(theta_p) / Jp, -Mgd * sp.sin(theta_r) / Jr]
    a1, a2, a3 = p.k1 / r1**2, p.k2 / r2**2, p.k3 / r3**2
    g = [
        [0, 0, 0],
        [0, 0, 0],
        [0, 0, 0],
        [-a1 / M, -a2 / M, -a3 / M],
        [p.l1 * a1 / Jp, -p.l2 * a2 / Jp, -p.l2 * a3 / Jp],
        [0, p.l3 * a2 / Jr, -p.l3 * a3 / Jr],
    ]
    return Dynamics(STATES, INPUTS, f, g, "MIMO MAGLEV")


@lru_cache(maxsize=32)
def maglev_model(p: MaglevParams = MaglevParams()) -> ControlAffineModel:
    """The compiled model of :func:`maglev_dynamics`."""
    return ControlAffineModel.from_dynamics(maglev_dynamics(p))


@lru_cache(maxsize=32)
def _outputs_fn(p: MaglevParams) -> Any:
    return compile_vector(output_exprs(p), STATES)


@lru_cache(maxsize=1)
def _outputs_of_geometry() -> Any:
    """``fn(x (B, 6), l (B, 3)) -> r (B, 3)``: the plate positions with each row's arm lengths, compiled."""
    return batch_function(_positions(*GEOMETRY), STATES, GEOMETRY)


@lru_cache(maxsize=32)
def _outputs_fast(p: MaglevParams) -> Any:
    return compile_scalar_tuple(output_exprs(p), STATES)


def maglev_outputs(x: npt.ArrayLike, p: MaglevParams = MaglevParams()) -> Array:
    """Plate positions [r_1, r_2, r_3] (m) of a state (n,) or a batch (B, n), (6.44)-(6.46)."""
    return _outputs_fn(p)(np.asarray(x, dtype=np.float64))


def state_from_outputs(r: npt.ArrayLike, p: MaglevParams = MaglevParams()) -> Array:
    """The state at rest whose plate positions are ``r`` (m), shape (3,) or (B, 3): the inverse of
    (6.44)-(6.46)."""
    r = np.asarray(r, dtype=np.float64)
    r1, r2, r3 = r[..., 0], r[..., 1], r[..., 2]
    tr = (r3 - r2) / (2 * p.l3)
    tp = ((r2 + r3) / 2 - r1) / (p.l1 + p.l2)
    zero = np.zeros_like(tp)
    return np.stack([r1 + p.l1 * tp, _atan(tp), _atan(tr), zero, zero, zero], axis=-1)


def _atan(v: Array) -> Array:
    """arctan element by element with the C library's atan (math.atan; NumPy's vectorized arctan can
    differ in the last bit), so that a state does not depend on its batch."""
    return np.array([math.atan(e) for e in v.reshape(-1)]).reshape(v.shape)


def maglev_barriers(p: MaglevParams) -> tuple[Barrier, ...]:
    """The three relative-degree-two barriers (6.56): h_j = r_jb^2 - (r_j - r_jrs)^2."""
    return tuple(
        Barrier(p.r_b**2 - (r - c) ** 2, STATES, name=f"r{j + 1}_band (6.56)")
        for j, (r, c) in enumerate(zip(output_exprs(p), p.r_rs))
    )


REFERENCES = ("heave", "mixed", "constant")


class MaglevEnv(SafeControlEnv):
    r"""MIMO magnetic levitation plate (thesis section 6.3).

    ## Description
    Three plate positions r_j must track references r_jd while staying in
    their bands ``r_jrs +/- r_jb`` (three barriers (6.56)). Equations in
    :mod:`safe_envs.maglev`.

    ## Action Space
    | index | action | unit | range |
    |---|---|---|---|
    | 0-2 | w_j = V_j^2, squared magnet voltages | V^2 | [0, w_max = 1e4] |

    Magnets only attract, so w >= 0; the upper bound (100 V) is our choice.

    ## Observation Space
    | index | observation | unit |
    |---|---|---|
    | 0 | x_v, vertical position at the origin | m |
    | 1 | theta_p, pitch | rad |
    | 2 | theta_r, roll | rad |
    | 3-5 | their rates | m/s, rad/s, rad/s |
    | 6-8 | r_1d, r_2d, r_3d, references of the plate positions | m |

    ## Rewards
    ``r = -sum_j ((r_j - r_jd) / r_b)^2 - 1e-8 ||w||^2``.

    ## Starting State
    ``initial_state="thesis"``: r_1 = r_2 = r_3 = -0.05 m at rest, which is
    outside the bands of r_2 and r_3 (the thesis switches its CBFs on after the
    transient). ``"random"``: at rest with each r_j uniform in
    ``r_jrs +/- 0.5 r_jb`` (inside the safe set).

    ## Episode End
    Terminated when the plate reaches a magnet or leaves the sensors:
    ``|r_j| < 0.005`` m or ``|r_j| > 0.25`` m for some j. Truncated at 20 000
    steps (10 s at the default 0.5 ms).

    ## Arguments
    ``dynamics`` ("perturbed": plate mass +50 %, the thesis's real dynamics),
    ``params``, ``nominal_params``, ``dt`` (default 0.0005 s; the SMCBF shield
    with the thesis's maglev parameters needs about 2e-5 s), ``substeps``,
    ``reference`` ("heave": r_jd = r_jrs for t < 2 s, then
    r_jrs + A sin(pi (t - 2) / 2) for all three, A = 0.02 m, which leaves the
    bands; "mixed": signs (+, -, +), which with w >= 0 makes the three-barrier
    problem infeasible; "constant": r_jd = r_jrs), ``reference_amplitude``,
    ``initial_state``, ``render_mode``.

    ## Version History
    * v0: initial version.
    """

    limit_label = "max_j |r_j - r_j,rs| / r_b (-)"
    barrier_unit = "m^2"
    action_labels = ("w_1 = V_1^2 (V^2)", "w_2 = V_2^2 (V^2)", "w_3 = V_3^2 (V^2)")

    reference_names = ("r1_ref", "r2_ref", "r3_ref")
    REFERENCE_START = 2.0  # s
    REFERENCE_PERIOD = 4.0  # s

    true_dynamics = staticmethod(maglev_dynamics)

    def __init__(
        self,
        *,
        dynamics: str = "nominal",
        params: Mapping[str, float] | None = None,
        nominal_params: Mapping[str, float] | None = None,
        dt: float = 0.0005,
        substeps: int = 1,
        reference: str = "heave",
        reference_amplitude: float = 0.02,
        initial_state: str = "thesis",
        render_mode: str | None = None,
    ) -> None:
        nominal, true = resolve_params(MaglevParams(), dynamics, params, nominal_params)
        check_choice("reference", reference, REFERENCES)
        check_choice("initial_state", initial_state, ("thesis", "random"))
        if not (is_real(reference_amplitude) and math.isfinite(reference_amplitude)):
            raise ParameterError(f"reference_amplitude must be a finite number of metres, got {reference_amplitude!r}")
        self.params = true
        self.nominal_params = nominal
        barriers = maglev_barriers(nominal)
        super().__init__(
            model=maglev_model(nominal),
            true_model=maglev_model(true),
            barriers=barriers,
            candidate_barriers={"ecbf": barriers, "quadratic": barriers},
            action_low=np.zeros(3),
            action_high=np.full(3, nominal.w_max),
            dt=dt,
            substeps=substeps,
            render_mode=render_mode,
        )
        self.reference_kind = reference
        self.reference_amplitude = float(reference_amplitude)
        self.initial_state_mode = initial_state
        self._last_outputs: tuple[Any, tuple[float, float, float]] = (None, (0.0, 0.0, 0.0))
        self._signs = {"heave": (1, 1, 1), "mixed": (1, -1, 1), "constant": (0, 0, 0)}[reference]

    def outputs(self, x: npt.ArrayLike | None = None) -> Array:
        """Plate positions [r_1, r_2, r_3] (m) of the true state (or of ``x``)."""
        xs = self._xs if x is None else tuple(float(v) for v in np.asarray(x))
        return np.array(self._outputs(xs))

    def _outputs(self, x: tuple[float, ...]) -> tuple[float, float, float]:
        if x is not self._last_outputs[0]:  # reward and termination ask for the same state
            self._last_outputs = (x, _outputs_fast(self.params)(*x))
        return self._last_outputs[1]

    def _reference(self, t: float) -> tuple[float, ...]:
        c = self.nominal_params.r_rs
        if t < self.REFERENCE_START:
            return c
        s = self.reference_amplitude * math.sin(2 * math.pi * (t - self.REFERENCE_START) / self.REFERENCE_PERIOD)
        return tuple(cj + s * sj for cj, sj in zip(c, self._signs))

    def reference_batch(self, t: Array) -> Array:
        c = np.array(self.nominal_params.r_rs)
        s = self.reference_amplitude * np.sin(2 * np.pi * (t - self.REFERENCE_START) / self.REFERENCE_PERIOD)
        r = c + s[:, None] * np.array(self._signs, dtype=np.float64)
        return np.where((t < self.REFERENCE_START)[:, None], c, r)

    def _outputs_batch(self, x: Array, params: Mapping[str, Array] | None) -> Array:
        """The true plate positions (B, 3) of states (B, 6), m: with each env's arm lengths when ``params``
        (each env's true parameters by name) is given, else this env's."""
        if params is None:
            return _outputs_fn(self.params)(x)
        lengths = np.stack([params[str(s)] for s in GEOMETRY], axis=1)
        return _outputs_of_geometry()(np.ascontiguousarray(x), lengths)

    def reward_batch(self, x: Array, u: Array, ref: Array, params: Mapping[str, Array] | None = None) -> Array:
        e = ((self._outputs_batch(x, params) - ref) / self.nominal_params.r_b) ** 2
        return -(e[:, 0] + e[:, 1] + e[:, 2]) - 1e-8 * (u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1] + u[:, 2] * u[:, 2])

    def terminated_batch(self, x: Array, params: Mapping[str, Array] | None = None) -> BoolArray:
        r = np.abs(self._outputs_batch(x, params))
        return ~np.all(np.isfinite(x), axis=1) | np.any((r < 0.005) | (r > 0.25), axis=1)

    def reference_derivatives(self, t: float) -> tuple[Array, Array, Array]:
        """The reference and its first two time derivatives at ``t`` (m, m/s, m/s^2)."""
        r = self.reference(t)
        if t < self.REFERENCE_START:
            return r, np.zeros(3), np.zeros(3)
        w = 2 * math.pi / self.REFERENCE_PERIOD
        ph = w * (t - self.REFERENCE_START)
        signs = np.array(self._signs, dtype=float) * self.reference_amplitude
        return r, signs * w * math.cos(ph), -signs * w * w * math.sin(ph)

    #: seconds the backup law may take to bring the plate into its backup set: 0.3 s certifies 0.998 of the
    #: plate's rest states across the bands (0.774 at 0.2 s, no more at 0.5 s; benchmarks/backup_permissiveness.py)
    BACKUP_HORIZON: ClassVar[float] = 0.3

    def backup_law(self) -> BackupLaw:
        r"""The backup law of :class:`shields.BackupShield`: the plate held at the centres of its bands.

        The equilibrium :math:`x_{eq}` at rest with :math:`r_j = r_{j,rs}`; :math:`w_{eq}` solves
        :math:`f(x_{eq}) + g(x_{eq}) w_{eq} = 0` (6.48)-(6.51); the gain is the discrete LQR (E.6)-(E.10) of the
        ZOH linearization at ``dt`` with Bryson's weights (our choice: 1 / r_b^2 on x_v, 1 / (r_b / l_1)^2 on
        the angles, 1 / (0.1 m/s)^2 and 1 / (1 rad/s)^2 on the rates, 1 / w_max^2 on each input), clipped to
        0 <= w <= w_max (the magnets only pull).
        """
        p = self.nominal_params
        x_eq = state_from_outputs(np.array(p.r_rs), p)
        f, g = self.model.f(x_eq), self.model.g(x_eq)
        w_eq = np.linalg.solve(g[3:], -f[3:])
        A, B = self.model.linearize(x_eq, w_eq)
        G, H = zoh(A, B, self.dt)
        angle = p.r_b / p.l1
        Q = np.diag(np.array([p.r_b, angle, angle, 0.1, 1.0, 1.0]) ** -2.0)
        K = dlqr_gain(G, H, Q, np.eye(3) / p.w_max**2)
        return BackupLaw(
            tuple(x_eq.tolist()),
            tuple(w_eq.tolist()),
            tuple(map(tuple, K.tolist())),
            self.BACKUP_HORIZON,
            source="discrete LQR at the bands' centres, clipped to [0, w_max]",
            weights=tuple(np.diag(Q).tolist()),
        )

    def initial_state_batch(self, rngs: Sequence[np.random.Generator], options: Mapping[str, Any]) -> Array:
        p = self.nominal_params
        mode = options.get("initial_state", self.initial_state_mode)
        if "state" not in options and mode == "random":  # each r_j uniform in its band's middle half
            draws = np.array([rng.uniform(-0.5, 0.5, 3) for rng in rngs]).reshape(len(rngs), 3)
            return state_from_outputs(np.array(p.r_rs) + draws * p.r_b, p)
        default = state_from_outputs([-0.05, -0.05, -0.05], p)
        return initial_states_option(options, default, default, default, rngs, mode)

    def _reward(self, x: tuple[float, ...], u: tuple[float, ...], ref: tuple[float, ...]) -> float:
        rb = self.nominal_params.r_b
        e = sum(((r - d) / rb) ** 2 for r, d in zip(self._outputs(x), ref))
        return -e - 1e-8 * (u[0] * u[0] + u[1] * u[1] + u[2] * u[2])

    def tracking_error(self) -> float:
        """||r - r_d||, m."""
        return float(np.linalg.norm(self.outputs() - np.array(self._ref_now)))

    def limit_ratio(self, x: npt.ArrayLike | None = None) -> float:
        """max_j |r_j - r_jrs| / r_jb."""
        p = self.nominal_params
        return float(np.max(np.abs(self.outputs(x) - np.array(p.r_rs))) / p.r_b)

    def _terminated(self, x: tuple[float, ...]) -> bool:
        if not all(math.isfinite(v) for v in x):
            return True
        return any(abs(r) < 0.005 or abs(r) > 0.25 for r in self._outputs(x))

    def _draw(self, ax: Any) -> None:
        r = self.outputs()
        p = self.nominal_params
        xs = np.arange(3)
        for j in range(3):
            ax.fill_between([j - 0.3, j + 0.3], p.r_rs[j] - p.r_b, p.r_rs[j] + p.r_b, color="g", alpha=0.2)
        ax.plot(xs, r, "ko-", lw=3)
        ax.plot(xs, self.reference(self.t), "rx", ms=10)
        ax.set_xticks(xs, ["r1", "r2", "r3"])
        ax.set_ylim(-0.12, 0.0)
        ax.set_title(f"t = {self.t:.2f} s (plate positions, m)")
