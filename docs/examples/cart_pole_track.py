r"""A cart-pole on a track of finite length: the example plant of the page "adding a plant".

The pole is balanced upright on a cart that a force pushes along a straight track. The classic
frictionless model (Barto, Sutton and Anderson 1983; the equations as corrected by Florian 2007),
with the pole's centre of mass at ``l`` from the pivot:

.. math::

    \ddot\theta = \frac{g \sin\theta - \cos\theta \, \frac{F + m l \dot\theta^2 \sin\theta}{M + m}}
                       {l \left(\frac43 - \frac{m \cos^2\theta}{M + m}\right)}, \qquad
    \ddot x = \frac{F + m l (\dot\theta^2 \sin\theta - \ddot\theta \cos\theta)}{M + m},

state :math:`[x, \dot x, \theta, \dot\theta]` (m, m/s, rad from upright, rad/s), input the force
:math:`F \in [-F_{max}, F_{max}]` (N). Both accelerations are affine in :math:`F`, so the model is
control-affine: :func:`cart_pole_dynamics` writes :math:`f` and :math:`g` by substituting F = 0 and
differentiating in F.

Safety limit: the cart stays on the track, :math:`|x| \le x_{max} = 2.4` m (relative degree 2 from F).
The pole falling (:math:`|\theta| > \pi/4`) ends the episode.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
import sympy as sp

from safe_envs.backup import BackupLaw, lqr_gain
from safe_envs.barrier import symmetric_limit
from safe_envs.base import SafeControlEnv, check_choice, resolve_params
from safe_envs.model import ControlAffineModel, Dynamics
from safe_envs.registration import register_plant
from safe_envs.types import Array

__all__ = ["CartPoleParams", "CartPoleTrackEnv", "cart_pole_dynamics", "STATES", "INPUTS"]

x, x_dot, theta, theta_dot = sp.symbols("x x_dot theta theta_dot", real=True)
force = sp.Symbol("F", real=True)
STATES = (x, x_dot, theta, theta_dot)
INPUTS = (force,)


@dataclass(frozen=True)
class CartPoleParams:
    """The plant's parameters (SI units). Every float field may differ between the envs of a vector env."""

    #: parameters that may be zero (the others must be positive)
    ZERO_ALLOWED: ClassVar[tuple[str, ...]] = ("gravity",)

    cart_mass: float = 1.0  # kg, M
    pole_mass: float = 0.1  # kg, m
    half_length: float = 0.5  # m, l (pivot to the pole's centre of mass)
    gravity: float = 9.8  # m/s^2, g
    force_max: float = 10.0  # N, the action bound
    track_limit: float = 2.4  # m, the safety bound on |x|

    def perturbed(self) -> CartPoleParams:
        """``dynamics="perturbed"``: a pole 50 % heavier than the model's."""
        return dataclasses.replace(self, pole_mass=self.pole_mass * 1.5)


def cart_pole_dynamics(p: CartPoleParams) -> Dynamics:
    """The control-affine model (see the module docstring): f at F = 0, g the derivative in F."""
    total = p.cart_mass + p.pole_mass
    push = (force + p.pole_mass * p.half_length * theta_dot**2 * sp.sin(theta)) / total
    theta_acc = (p.gravity * sp.sin(theta) - sp.cos(theta) * push) / (
        p.half_length * (sp.Rational(4, 3) - p.pole_mass * sp.cos(theta) ** 2 / total)
    )
    x_acc = push - p.pole_mass * p.half_length * theta_acc * sp.cos(theta) / total
    acc = [x_acc, theta_acc]
    f = [x_dot, acc[0].subs(force, 0), theta_dot, acc[1].subs(force, 0)]
    g = [[0], [sp.diff(acc[0], force)], [0], [sp.diff(acc[1], force)]]
    return Dynamics(STATES, INPUTS, [sp.simplify(e) for e in f], [[sp.simplify(e) for e in r] for r in g], "cart-pole")


class CartPoleTrackEnv(SafeControlEnv):
    """A cart-pole kept on a track of +/- 2.4 m while its pole is balanced (see the module docstring).

    Action: the force on the cart, N, in [-10, 10]. Observation: ``[x, x_dot, theta, theta_dot]``.
    Reward: ``1 - (x / x_max)^2 - (theta / 0.2)^2`` per step. Starting state: ``"random"`` (default),
    uniform in x in [-1, 1] m, x_dot in [-0.5, 0.5] m/s, theta in [-0.05, 0.05] rad, theta_dot in
    [-0.1, 0.1] rad/s; ``"fixed"``: x = 1 m, the rest 0. Terminated when ``|theta| > pi/4``. A cart off
    the track is ``info["cost"] = 1``.
    """

    # --- what the figures and tables name
    limit_label: ClassVar[str] = "|x| / x_max (-)"
    action_labels: ClassVar[tuple[str, ...]] = ("force (N)",)
    barrier_unit: ClassVar[str] = "m"
    # --- the equations, once: the scalar env, the vector env and the shields' models all come from here
    true_dynamics = staticmethod(cart_pole_dynamics)
    #: the pole has fallen beyond this angle (rad)
    FALLEN: ClassVar[float] = math.pi / 4

    def __init__(
        self,
        *,
        dynamics: str = "nominal",
        params: Mapping[str, float] | None = None,
        nominal_params: Mapping[str, float] | None = None,
        dt: float = 0.02,
        substeps: int = 2,
        initial_state: str = "random",
        render_mode: str | None = None,
    ) -> None:
        nominal, true = resolve_params(CartPoleParams(), dynamics, params, nominal_params)
        check_choice("initial_state", initial_state, ("random", "fixed"))
        self.params, self.nominal_params = true, nominal
        self.initial_state_mode = initial_state
        limits = symmetric_limit(x, nominal.track_limit, STATES, "x", "(track)")
        super().__init__(
            model=ControlAffineModel.from_dynamics(cart_pole_dynamics(nominal)),
            true_model=ControlAffineModel.from_dynamics(cart_pole_dynamics(true)),
            barriers=limits["pair"],
            candidate_barriers={"linear_pair": limits["pair"], "quadratic": limits["quadratic"]},
            action_low=[-nominal.force_max],
            action_high=[nominal.force_max],
            dt=dt,
            substeps=substeps,
            render_mode=render_mode,
        )

    # --- the episode
    def initial_box(self) -> tuple[Array, Array, Array]:
        """The fixed initial state and the box that ``initial_state="random"`` draws from (inside the safe set)."""
        return np.array([1.0, 0.0, 0.0, 0.0]), np.array([-1.0, -0.5, -0.05, -0.1]), np.array([1.0, 0.5, 0.05, 0.1])

    def _reward(self, xs: tuple[float, ...], u: tuple[float, ...], ref: tuple[float, ...]) -> float:
        e = xs[0] / self.nominal_params.track_limit
        a = xs[2] / 0.2
        return 1.0 - e * e - a * a

    def _terminated(self, xs: tuple[float, ...]) -> bool:
        return abs(xs[2]) > self.FALLEN

    def terminated_batch(self, xs: Array, params: Mapping[str, Array] | None = None) -> npt.NDArray[np.bool_]:
        return np.abs(xs[:, 2]) > self.FALLEN

    # --- what the commands measure
    def limit_ratio(self, xs: npt.ArrayLike | None = None) -> float:
        """|x| / x_max."""
        state = self._x if xs is None else np.asarray(xs)
        return float(abs(state[0]) / self.nominal_params.track_limit)

    def tracking_error(self) -> float:
        """The cart's distance from the centre of the track, m."""
        return float(self._x[0])

    # --- what the backup-set shield needs
    def backup_law(self) -> BackupLaw:
        """The LQR at upright on the full state, saturated at +/- F_max: it balances the pole and brings the
        cart back to the centre. Its backup set is the shield's level set of the closed loop."""
        A, B = self.model.linearize(np.zeros(4), np.zeros(1))
        K = lqr_gain(A, B, np.diag([1.0, 1.0, 10.0, 1.0]), np.eye(1))
        return BackupLaw(
            (0.0,) * 4, (0.0,), (tuple(float(k) for k in K[0]),), horizon=3.0,
            source="LQR at upright, Q = diag(1, 1, 10, 1), R = 1", weights=(1 / 2.4**2, 1.0, 1 / 0.2**2, 1.0),
        )  # fmt: skip

    # --- rgb_array frames
    def _draw(self, ax: Any) -> None:
        cart, angle = float(self._x[0]), float(self._x[2])
        top = (cart + 2 * self.params.half_length * math.sin(angle), 2 * self.params.half_length * math.cos(angle))
        lim = self.nominal_params.track_limit
        ax.plot([-lim, lim], [0, 0], "k-", lw=1)
        for s in (-lim, lim):
            ax.axvline(s, color="r", ls="--", lw=1)
        ax.plot([cart - 0.2, cart + 0.2], [0, 0], "tab:blue", lw=8)
        ax.plot([cart, top[0]], [0, top[1]], "k-", lw=3)
        ax.set_xlim(-lim - 0.3, lim + 0.3)
        ax.set_ylim(-0.3, 1.3)
        ax.set_xlabel("x (m)")
        ax.set_title(f"t = {self.t:.2f} s, x = {cart:.2f} m, theta = {math.degrees(angle):.1f} deg")


# --- the registration line: gym.make("examples/CartPoleTrack-v0") once this module is imported, or
# gym.make("cart_pole_track:examples/CartPoleTrack-v0") from anywhere it is importable (a config's env id)
register_plant("examples/CartPoleTrack-v0", f"{__name__}:CartPoleTrackEnv", max_episode_steps=500)
