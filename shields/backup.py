r"""Backup-set shields: a certified set that is control-invariant under the action bounds.

The thesis's barriers are not control-invariant under the action bounds: an
agent that pushes (bang-bang, a learner exploring) drives the plant where no
bounded action keeps :math:`h \ge 0`. :class:`BackupShield` certifies an action
only if the plant, after it, can still be brought back by a backup law that
respects the bounds (the gatekeeper / model-predictive shield of Bastani & Li
and of Agrawal, Chen & Panagou, T-RO 2024):

1. the agent's action :math:`u_a`, clipped to the bounds, is rolled out with
   the nominal model for one control period, then the backup law
   :math:`\pi_B` (:class:`safe_envs.backup.BackupLaw`) until the state enters
   the backup set :math:`S_B` (a set invariant under :math:`\pi_B`, inside
   the safe set), at most ``horizon`` seconds (:mod:`shields.rollout`);
2. if every sample keeps every barrier :math:`h_i \ge` ``margin`` and the
   rollout ends in :math:`S_B`, :math:`u_a` is sent;
3. otherwise the shield blends toward the backup action,
   :math:`u = (1 - \lambda) u_a + \lambda \pi_B(x)` (a convex mix of two
   admissible inputs stays in the bounds), with the smallest :math:`\lambda`
   a bisection finds that passes the same check; :math:`\lambda = 1` is the
   backup action. With several inputs (``per_input``, the default) each
   input's own factor :math:`\lambda_i \le \lambda` is then bisected in turn,
   the others held, keeping every candidate that passes: a common factor
   pulls every input toward :math:`\pi_B` when one barrier needs one of them
   (the maglev plate held 2 mm off the edge its reference rides).

Why it never runs out of safe actions. If the action sent at step :math:`k`
passed the check, then at step :math:`k+1` the candidate :math:`\pi_B(x_{k+1})`
rolls out the tail of the trajectory just checked, which ends in :math:`S_B`
one period earlier: under the nominal model the check of :math:`\lambda = 1`
passes again, by induction, for ever. Round-off: accepted candidates must pass
with ``tolerance`` to spare (every barrier :math:`\ge` margin + tolerance, the
backup set entered with tolerance), while :math:`\lambda = 1` needs only
:math:`\ge` margin, so the round-off between the rollout and the plant
(~1e-15) never fails the induction. The **certified set** is the set of
states where the check of :math:`\lambda = 1` passes (:meth:`BackupShield.certified`);
from it the shield's action keeps the next state in it (nominal model).
``feasible`` is False only outside it (an initial state the backup law cannot
recover, or a plant that left the nominal model).

Backup sets. A plant whose backup law is a linear feedback gets, by
:func:`lqr_level_set`, the level set :math:`\{(x-x_{eq})^T P (x-x_{eq}) \le c\}`
of the discrete closed loop's Lyapunov function, with :math:`c` below the
values where the bounds bite and inside the safe set, shrunk until the
nonlinear model decreases :math:`V` on samples of its boundary. The cars
give theirs in closed form (stopped, or the leader stopped).

Robust form. ``robust={"arm_mass": [1.3, 1.6514]}`` (factors of the nominal
parameters) checks the rollout at every vertex of the parameter box and
accepts only what passes at all of them. What it guarantees, for a plant whose
model is one vertex model :math:`v^*` of the box (fixed in time): from a
certified state the plant never leaves the safe set and ``feasible`` stays
True. Proof: an action sent after passing at every vertex has a checked backup
plan at :math:`v^*`; at the next state (produced by :math:`v^*`) the backup
action rolls out that plan's tail at :math:`v^*`, which passes again, by the
nominal form's induction, whatever the other vertices' plans do. So when the
backup action fails at some vertex, the shield checks its plan at each vertex
alone: if it passes at one, the state is certified for that vertex model
(status "its plan passes at some vertices", ``feasible`` True, the backup
action sent, ``certified_margin`` the smallest over the vertices that pass);
only where it passes at none is the state outside the certified set. On the
shipped boxes, with the plant at a vertex, the backup action failed at the
other vertex in 1344 of 18 000 steps (the reaction wheel over pendulum mass
[1.0, 1.6], the plant nominal) and 293 of 18 000 (the Furuta arm over [1.3,
1.6514] at x1.3), and passed at the plant's own in every one of them
(docs/shields.md). Between the vertices nothing is proved: the check holds
there as far as the trajectories are monotone in the parameters (checked by
``shieldgym verify``).

``info["shield"]`` has the keys of the other shields
(:data:`shields.wrapper.SHIELD_INFO_KEYS`) and ``blend`` (:math:`\lambda`, the
largest :math:`\lambda_i` with ``per_input``; 0: the agent's action, 1: the backup action), ``backup_active``
(:math:`\lambda > 0`) and ``certified_margin`` (the smallest barrier value
along the accepted rollout, minus ``margin``).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import scipy.linalg
import sympy as sp

from safe_envs.backup import BackupLaw
from safe_envs.barrier import Barrier
from safe_envs.discrete import DiscreteModel, StateBarriers
from safe_envs.errors import (
    ParameterError,
    checked_factors,
    checked_number,
    float_array,
    is_integer,
    unknown_names,
)
from safe_envs.kernels import batch_function
from safe_envs.model import ControlAffineModel, ParametricDynamics, state_rows, zoh
from safe_envs.types import Array, BoolArray
from safe_envs.vector import barrier_values_batch, check_actions
from shields.certifier import (
    Report,
    activity,
    acts_at,
    brief_of,
    check_action,
    correction_norms,
    intervened,
    round_off,
)
from shields.errors import checked_on_infeasible
from shields.proved_set import (
    STORE,
    BackupProblem,
    CellGrid,
    ProvedCells,
    level_set_factor,
    load_rows,
    prove_cells,
    save_rows,
)
from shields.rollout import (
    CODE_BACKUP,
    CODE_BLENDED,
    CODE_CERTIFIED,
    CODE_INACTIVE,
    CODE_OUTSIDE,
    CODE_SOME_VERTICES,
    Rollout,
    discrete_rollout,
    ode_rollout,
)
from shields.wrapper import ShieldSteps, box_action_space, resolve_model

__all__ = ["BackupShield", "BackupSet", "lqr_level_set", "BACKUP_INFO_KEYS", "MAX_BLEND_ITERATIONS"]

logger = logging.getLogger("shields")

#: ``solver_status`` of an env whose agent action passed the rollout
CERTIFIED = "agent's action certified"
_TEXTS = {
    CODE_CERTIFIED: CERTIFIED,
    CODE_INACTIVE: "inactive",
    CODE_BACKUP: "backup action",
    CODE_OUTSIDE: "not certified: outside the certified set; backup action",
    CODE_BLENDED: "blended toward the backup action",
    CODE_SOME_VERTICES: "backup action: its plan passes at some vertices of the robust box, not all",
}
#: ``solver_status`` by code (:data:`shields.rollout.CODE_CERTIFIED`...; the batch keeps codes and builds the
#: texts once, by ``take``: assigning texts into an array of objects costs more than a rollout's check on a
#: batch of a thousand envs)
STATUS = np.array([_TEXTS[code] for code in range(len(_TEXTS))], dtype=object)

#: the most bisection steps on the blend factor: after 52 halvings of [0, 1] the interval is the float spacing
#: of 1 and stops changing (the compiled bisection also stops there)
MAX_BLEND_ITERATIONS = 52

#: the longest rollout, in control periods (a horizon beyond it is a mistake: hours of plant time per check)
MAX_HORIZON_PERIODS = 10**7

#: the keys ``info["shield"]`` of a backup shield adds to the other shields' keys
BACKUP_INFO_KEYS = ("blend", "backup_active", "certified_margin")


@dataclasses.dataclass(frozen=True)
class BackupSet:
    """The backup set :math:`\\{x : s_i(x) \\ge 0\\}` and how it was obtained.

    ``terminal``: the SymPy expressions :math:`s_i` of the model's states; ``P``, ``c``: the level set
    :math:`(x - x_{eq})^T P (x - x_{eq}) \\le c` when computed by :func:`lqr_level_set` (else None).
    """

    terminal: tuple[sp.Expr, ...]
    P: Array | None = None
    c: float | None = None
    source: str = ""


def lqr_level_set(
    model: ControlAffineModel | DiscreteModel,
    law: BackupLaw,
    barriers: Sequence[Barrier] | StateBarriers,
    low: Array,
    high: Array,
    dt: float,
    substeps: int = 1,
    samples: int = 50_000,
    seed: int = 0,
    barrier_fraction: float = 0.5,
) -> BackupSet:
    """The backup set of a linear backup law: a level set of the discrete closed loop's Lyapunov function.

    1. ZOH of the linearization at the law's equilibrium over ``dt`` (s), :math:`G, H` (6.16)-(6.17) (of a
       :class:`safe_envs.discrete.DiscreteModel`: the step's Jacobians);
       :math:`A_{cl} = G - H K` must be Schur stable; :math:`P` solves
       :math:`A_{cl}^T P A_{cl} - P = -Q`. With states the law leaves free (``law.free``, cyclic), all of
       this on the other states, and :math:`P` has zero rows and columns at the free ones.
    2. :math:`c` the largest value (to 1 %) at which every barrier is at least ``barrier_fraction`` (0.5) of
       its equilibrium value
       on ``samples`` points of the boundary (``weights``: the law's Q, default the identity).
    3. :math:`c` shrunk by 0.8 until the nonlinear model (RK4, ``substeps`` over ``dt``; or the step) under the clipped
       law decreases :math:`V` on the ``samples`` points of the boundary and of five smaller levels
       (:data:`LEVELS`): the set is invariant under the law on the samples (the bounds may bite inside it).

    Raises :class:`ParameterError` when the law does not stabilize the linearization or no level set passes.
    """
    x_eq, u_eq, K = np.asarray(law.x_eq, dtype=float), np.asarray(law.u_eq, dtype=float), law.K
    if law.gain is None:
        raise ParameterError("lqr_level_set needs a linear backup law (a gain); this one is constant")
    keep, G, H = _period_matrices(model, law, barriers, dt)
    Acl = G - H @ K[:, keep]
    rho = float(np.max(np.abs(np.linalg.eigvals(Acl))))
    if not rho < 1.0:
        raise ParameterError(
            f"the backup law does not stabilize the linearization at its equilibrium (spectral radius {rho:.6g} "
            f">= 1 at dt = {dt} s): give a stabilizing gain"
        )
    Q = np.eye(model.n) if law.weights is None else np.diag(np.asarray(law.weights, dtype=float))
    P = np.zeros((model.n, model.n))
    P[np.ix_(keep, keep)] = scipy.linalg.solve_discrete_lyapunov(Acl.T, Q[np.ix_(keep, keep)])
    P = 0.5 * (P + P.T)
    if np.any(np.asarray(u_eq) < low) or np.any(np.asarray(u_eq) > high):
        raise ParameterError(f"the backup law's u_eq {u_eq.tolist()} lies outside the action bounds")
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((samples, model.n))
    z[:, list(law.free)] = 0.0  # (nothing depends on the free states)
    z /= np.sqrt(np.einsum("bi,ij,bj->b", z, P, z))[:, None]  # on {z' P z = 1}
    h_fn = _barrier_batch(barriers, model)
    h_eq = h_fn(x_eq[None])[0]
    if np.any(h_eq <= 0):
        raise ParameterError(f"the backup law's equilibrium {x_eq.tolist()} is not inside the safe set (h = {h_eq})")
    law_fn = batch_function(law.law_exprs(model.states, low, high), model.states)
    c = _largest_level(lambda c: bool(np.all(h_fn(x_eq + math.sqrt(c) * z) >= barrier_fraction * h_eq)), P)
    for _ in range(80):
        rims = [x_eq + math.sqrt(f * c) * z for f in LEVELS]
        if all(_decreases(model, law_fn, P, x_eq, rim, dt, substeps) for rim in rims):
            zs = [s - v for s, v in zip(model.states, x_eq)]
            V = sum(sp.Float(P[i, j]) * zs[i] * zs[j] for i in range(model.n) for j in range(model.n))
            return BackupSet((1 - V / sp.Float(c),), P, c, "level set of the backup law's Lyapunov function")
        c *= 0.8
    raise ParameterError("no level set of the backup law is invariant on the nonlinear model: the backup set is empty")


#: the levels (fractions of c) on whose samples V must decrease
LEVELS = (1.0, 0.9, 0.75, 0.5, 0.25, 0.1)


def _largest_level(inside: Callable[[float], bool], P: Array) -> float:
    """The largest c (to 1 %, by bisection on log c) for which ``inside(c)`` holds; ``inside`` must hold for
    small c."""
    lo = 1e-30
    hi = 1e30
    if not inside(lo):
        raise ParameterError("the backup set is empty: no level set lies inside the safe set")
    while hi / lo > 1.01:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if inside(mid) else (lo, mid)
    return lo


def _period_matrices(
    model: ControlAffineModel | DiscreteModel, law: BackupLaw, barriers: Sequence[Barrier] | StateBarriers, dt: float
) -> tuple[list[int], Array, Array]:
    """``(keep, G, H)``: the states the backup set bounds (all but the law's free ones) and the linearization of
    one control period at the law's equilibrium on them: the ZOH (6.16)-(6.17) of an ODE's, or a step's
    Jacobians (:meth:`safe_envs.discrete.DiscreteModel.linearize`)."""
    x_eq, u_eq = np.asarray(law.x_eq, dtype=float), np.asarray(law.u_eq, dtype=float)
    if isinstance(model, DiscreteModel):
        if law.free:
            raise ParameterError("a backup law on a discrete model leaves no state free (free=())")
        G, H = model.linearize(x_eq, u_eq)
        return list(range(model.n)), G, H
    keep = law.kept_states(model.states, [*model.x_dot_expr, *(b.h_expr for b in barriers)])  # type: ignore[union-attr]
    A, B = model.linearize(x_eq, u_eq)
    G, H = zoh(A[np.ix_(keep, keep)], B[keep], dt)
    return keep, G, H


def _barrier_batch(
    barriers: Sequence[Barrier] | StateBarriers, model: ControlAffineModel | DiscreteModel
) -> Callable[[Array], Array]:
    """The barrier values (B, k) at states (B, n): of SymPy barriers, or of functions of the state."""
    if isinstance(barriers, StateBarriers):
        return barriers.batch
    return barrier_values_batch(tuple(barriers), tuple(model.states))


def _decreases(
    model: ControlAffineModel | DiscreteModel,
    law_fn: Callable[..., Array],
    P: Array,
    x_eq: Array,
    x: Array,
    dt: float,
    substeps: int,
) -> bool:
    """Whether V = (x - x_eq)' P (x - x_eq) decreases over one period of the clipped law at every state ``x``."""
    x_next = model.advance(np.ascontiguousarray(x), law_fn(np.ascontiguousarray(x)), dt, substeps)
    v0 = np.einsum("bi,ij,bj->b", x - x_eq, P, x - x_eq)
    v1 = np.einsum("bi,ij,bj->b", x_next - x_eq, P, x_next - x_eq)
    return bool(np.all(v1 < v0))


class BackupShield(ShieldSteps, gym.Wrapper[Any, Array, Any, Array], gym.utils.RecordConstructorArgs):
    """Certify any agent's action with a backup law (see the module docstring).

    Parameters
    ----------
    env : a safe_envs plant (or any Gymnasium env with a Box action space, given ``backup``, ``model`` and
        ``barriers``).
    dt : float, optional
        The control period (s); default the env's ``dt``.
    backup : BackupLaw, optional
        Default ``env.unwrapped.backup_law(**backup_options)``.
    backup_options : dict, optional
        Keyword arguments of the plant's ``backup_law`` (e.g. ``leader_decel`` of the cars, m/s^2).
    horizon : float, optional
        Seconds the rollout may take to reach the backup set (default the law's).
    blend_iterations : int
        Bisection steps on the blend factor (default 4: lambda to 1/16), at most
        :data:`MAX_BLEND_ITERATIONS` (52: lambda to the float spacing of 1, where the bisection's interval stops
        changing); 0 switches between the agent's action and the backup action.
    per_input : bool
        With several inputs, after the common factor, bisect each input's own factor in turn (the others
        held; default True): the blend moves only the inputs the rollout needs (see step 3 above).
    margin : float
        Certify ``h >= margin`` along the rollout (units of h, default 0; at least 0: a negative margin would
        certify states outside the safe set).
    tolerance : float
        What accepted candidates keep to spare beyond ``margin`` (units of h and of the backup set's s,
        default 1e-9; see "Round-off" above).
    robust : mapping, optional
        ``{parameter: [low, high]}`` factors of the nominal parameters: check every vertex of the box.
    active_after : float
        Seconds after reset before the shield acts; before, the agent's action passes.
    model : ControlAffineModel or DiscreteModel, optional
        The nominal model when the env has none (then ``robust`` is not available): an ODE, or the env's own
        step :math:`x_{k+1} = F(x_k, u_k)` (:class:`safe_envs.discrete.DiscreteModel`).
    barriers : sequence of Barrier, optional
        Default the env's safety barriers. With a discrete model: functions ``h(x) -> float`` of the state
        (or a :class:`safe_envs.discrete.StateBarriers`).
    state_fn : callable, optional
        ``state_fn(env) -> state`` (default ``env.unwrapped.measured_state``).
    on_infeasible : ``"warn"`` (default), ``"raise"`` or ``"ignore"``: what a state outside the certified set does.
    """

    condition_name = "BACKUP"
    dt: float  # (the env's control period, s: a backup shield needs one)

    def __init__(
        self,
        env: gym.Env,
        *,
        dt: float | None = None,
        backup: BackupLaw | None = None,
        backup_options: Mapping[str, Any] | None = None,
        horizon: float | None = None,
        blend_iterations: int = 4,
        per_input: bool = True,
        margin: float = 0.0,
        tolerance: float = 1e-9,
        robust: Mapping[str, Sequence[float]] | None = None,
        active_after: float = 0.0,
        model: ControlAffineModel | DiscreteModel | None = None,
        barriers: Sequence[Barrier] | Sequence[Callable[[Array], float]] | StateBarriers | None = None,
        state_fn: Callable[[gym.Env], npt.ArrayLike] | None = None,
        on_infeasible: str = "warn",
        proved_cells: bool | ProvedCells = True,
        **unknown: Any,
    ) -> None:
        if unknown:
            raise unknown_names("BackupShield argument(s)", unknown, _ARGUMENTS)
        gym.utils.RecordConstructorArgs.__init__(
            self, dt=dt, backup=backup, backup_options=backup_options, horizon=horizon,
            blend_iterations=blend_iterations, per_input=per_input, margin=margin, tolerance=tolerance, robust=robust,
            active_after=active_after, model=model, barriers=barriers, state_fn=state_fn, on_infeasible=on_infeasible,
            proved_cells=proved_cells,
        )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        space = box_action_space(env)
        self.low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        self.round_off = round_off(self.low, self.high)  # (a smaller correction is not an intervention)
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
            raise ParameterError("a backup shield needs finite action bounds (a convex mix of two admissible inputs)")
        if dt is None and getattr(base, "dt", None) is None:
            raise ParameterError(f"{type(base).__name__} has no dt: pass dt= (the control period, s)")
        self.dt = _positive(getattr(base, "dt", None) if dt is None else dt, "dt (the control period, s)")
        self.substeps = int(getattr(base, "substeps", 1) or 1)
        self.margin = _finite(margin, "margin", nonnegative=True)
        self.tolerance = _finite(tolerance, "tolerance", nonnegative=True)
        if not is_integer(blend_iterations) or not 0 <= blend_iterations <= MAX_BLEND_ITERATIONS:
            raise ParameterError(
                f"blend_iterations must be an integer in [0, {MAX_BLEND_ITERATIONS}], got {blend_iterations!r}"
            )
        self.blend_iterations = int(blend_iterations)
        if not isinstance(per_input, (bool, np.bool_)):
            raise ParameterError(f"per_input must be true or false, got {per_input!r}")
        self.per_input = bool(per_input)
        self.active_after = _finite(active_after, "active_after", nonnegative=True)
        self.on_infeasible = checked_on_infeasible(on_infeasible)
        self.model = _resolve_backup_model(model, base)
        self.backup = _resolve_backup(base, backup, backup_options, self.model, self.low, self.high)
        self.horizon_s = _positive(self.backup.horizon if horizon is None else horizon, "horizon (s)")
        if self.horizon_s / self.dt > MAX_HORIZON_PERIODS:
            raise ParameterError(
                f"horizon (s) must be at most {MAX_HORIZON_PERIODS} control periods "
                f"({MAX_HORIZON_PERIODS * self.dt:g} s at dt = {self.dt:g} s), got {self.horizon_s!r}"
            )
        self.horizon_steps = max(1, int(math.ceil(self.horizon_s / self.dt - 1e-9)))
        self.barriers = _resolve_backup_barriers(barriers, base, self.model)
        self.backup_set = self._backup_set()
        #: the view of the plant the shield certifies for (the state of ``model``)
        self.state_view = "measured_state" if self._model_given else getattr(base, "action_state", "measured_state")
        self.state_fn = state_fn if state_fn is not None else functools.partial(_view, self.state_view)
        self.pending_fn = _pending_inputs if hasattr(base, "pending_inputs") else None
        if self.pending_fn is not None and self.backup.gain is not None:
            raise ParameterError("with an input delay the backup law must be constant (gain None)")
        #: the commands in flight the plant holds (its input delay, in periods; 0: none)
        self.delay_steps = 0 if self.pending_fn is None else _delay_steps(base, self.model.m)
        self._theta = self._vertices(base, robust)
        law = self.backup.law_exprs(self.model.states, self.low, self.high)
        self._law = batch_function(law, self.model.states)
        self._rollout = self._make_rollout(base, law)
        self._h = _barrier_batch(self.barriers, self.model)
        self._s = batch_function(self.backup_set.terminal, self.model.states)
        #: the proved cells that end the rollouts (:mod:`shields.proved_set`), or None
        self.cells = self._cells(proved_cells)
        if self.cells is not None:
            self._rollout.cells = self.cells.kernel_args()
        self._init_steps()

    # ----------------------------------------------------------- set-up
    def _backup_set(self) -> BackupSet:
        if self.backup.terminal:
            return BackupSet(tuple(self.backup.terminal), source=self.backup.source or "given by the plant")
        return _cached_level_set(self.model, self.backup, self.barriers, self.low, self.high, self.dt, self.substeps)

    def _vertices(self, base: gym.Env, robust: Mapping[str, Sequence[float]] | None) -> Array:
        """The parameter rows (V, p) the rollout checks: the nominal parameters, or every vertex of the box."""
        if robust is not None and not isinstance(robust, Mapping):
            raise ParameterError(f"robust must be a mapping {{parameter: [low, high]}} of factors, got {robust!r}")
        self.robust = {k: checked_factors(v, f"robust {k!r}") for k, v in dict(robust or {}).items()}
        self._dynamics: ParametricDynamics | None = None
        nominal = getattr(base, "nominal_params", None)
        if not hasattr(type(base), "true_dynamics") or nominal is None or self._model_given:
            if self.robust:
                raise ParameterError("robust= needs a safe_envs plant (true_dynamics and nominal_params)")
            return np.zeros((1, 0))
        self._dynamics = _parametric(type(base), nominal)  # type: ignore[arg-type]  # (a class is hashable)
        names = self._dynamics.names
        bad = set(self.robust) - set(names)
        if bad:
            raise unknown_names(f"robust parameter(s) of {type(nominal).__name__}", bad, names)
        theta0 = np.array(self._dynamics.values(nominal))
        rows = []
        for corner in itertools.product(*(self.robust[k] for k in self.robust)):
            th = theta0.copy()
            for k, f in zip(self.robust, corner):
                th[names.index(k)] *= f
            rows.append(th)
        return np.ascontiguousarray(np.array(rows) if rows else theta0[None])

    def _make_rollout(self, base: gym.Env, law: list[sp.Expr]) -> Rollout:
        """The compiled rollout (:mod:`shields.rollout`): of the ODE (RK4), or of a discrete model's step (whose
        backup set is the level set)."""
        if isinstance(self.model, DiscreteModel):
            P, c = self.backup_set.P, self.backup_set.c
            if self.backup.gain is None or P is None or c is None:
                raise ParameterError(
                    "a backup shield on a discrete model needs a linear backup law (a gain) and its level set as "
                    "backup set (BackupLaw without terminal=): shields.design_backup builds both"
                )
            assert isinstance(self.barriers, StateBarriers)
            self._xdot, self._params = [], ()
            return discrete_rollout(self.model, self.barriers, self.backup, P, c, self.low, self.high)
        xdot, params = self._rollout_dynamics(base)
        self._xdot, self._params = xdot, params
        return ode_rollout(
            xdot, self.model.states, self.model.inputs, params, law, [b.h_expr for b in self.barriers],  # type: ignore[union-attr]
            self.backup_set.terminal,
        )  # fmt: skip

    def _rollout_dynamics(self, base: gym.Env) -> tuple[list[sp.Expr], tuple[sp.Symbol, ...]]:
        if self._dynamics is None:
            xdot, params = list(cast(ControlAffineModel, self.model).x_dot_expr), ()
        else:
            xdot, params = list(self._dynamics.x_dot_expr), self._dynamics.symbols
        if self.backup.rollout_dynamics is not None:
            xdot = list(self.backup.rollout_dynamics(xdot))
        return xdot, params

    def _cell_grid(self) -> CellGrid | None:
        """The plant's grid of proved cells (``BACKUP_CELLS``: (low, high, count) of each coordinate of
        :math:`R (x - x_{eq})`), where a proof applies: a level set as backup set, one RK4 step per period, no
        input delay."""
        spec = getattr(self.env.unwrapped, "BACKUP_CELLS", None)
        if spec is None or self.backup_set.P is None or self.substeps != 1 or self.delay_steps or self._model_given:
            return None
        return CellGrid(*(tuple(t) for t in zip(*spec)))

    def _problem(self) -> BackupProblem:
        """What a proof of cells of this shield is about (:class:`shields.proved_set.BackupProblem`)."""
        P, c = self.backup_set.P, self.backup_set.c
        if P is None or c is None:
            raise ParameterError("proved cells need a level set as backup set (its P and c)")
        if isinstance(self.barriers, StateBarriers):
            raise ParameterError("proved cells need an ODE model (a ControlAffineModel), not a discrete one")
        return BackupProblem(
            tuple(self._xdot), tuple(self.model.states), tuple(self.model.inputs), tuple(self._params), self.backup,
            tuple(b.h_expr for b in self.barriers), P, c, self.low, self.high, self.dt, self.substeps, self.margin,
            self.tolerance,
        )  # fmt: skip

    def _cell_keys(self, grid: CellGrid) -> list[str]:
        problem = self._problem()
        return [problem.key(row, grid) for row in self._theta]

    def _cells(self, proved_cells: bool | ProvedCells) -> ProvedCells | None:
        """The shipped proof of this shield's rows (``True``), a given one (checked against this shield), or none."""
        if proved_cells is False:
            return None
        if isinstance(proved_cells, ProvedCells):
            keys = self._cell_keys(proved_cells.grid)
            if list(proved_cells.keys) != keys:
                raise ParameterError(
                    "proved_cells: that proof is of another model, law, backup set, margin or grid than this shield's "
                    "(rows do not match); prove this shield's with shield.prove()"
                )
            return proved_cells
        if proved_cells is not True:
            raise ParameterError(f"proved_cells must be true, false or a ProvedCells, got {proved_cells!r}")
        grid = self._cell_grid()
        if grid is None or self.backup_set.P is None:
            return None
        R = level_set_factor(self.backup_set.P)
        return load_rows(self._cell_keys(grid), grid, R, np.asarray(self.backup.x_eq))

    def prove(self, grid: CellGrid | None = None, only: npt.ArrayLike | None = None) -> ProvedCells:
        """Prove the cells of ``grid`` (default the plant's ``BACKUP_CELLS``) for this shield's rows
        (:func:`shields.proved_set.prove_cells`)."""
        grid = grid if grid is not None else self._cell_grid()
        if grid is None:
            raise ParameterError(
                "this shield has no grid of proved cells: pass grid= (a level-set backup set, substeps 1, no delay)"
            )
        return prove_cells(
            self._problem(), self._theta, self.horizon_steps, grid, only=None if only is None else np.asarray(only)
        )

    @property
    def _model_given(self) -> bool:
        base = self.env.unwrapped
        return self.model is not getattr(base, "action_model", getattr(base, "model", None))

    # --------------------------------------------------------- numerics
    def backup_action(self, x: npt.ArrayLike) -> Array:
        """:math:`\\pi_B(x)` at states (B, n) or one state (n,)."""
        x = np.asarray(x, dtype=np.float64)
        return self._law(np.ascontiguousarray(np.atleast_2d(x))).reshape(x.shape[:-1] + (self.model.m,))

    def barrier_values(self, x: Array) -> Array:
        """The certified barriers at states (B, n), shape (B, n_barriers)."""
        return self._h(np.ascontiguousarray(x, dtype=np.float64))

    def backup_set_values(self, x: Array) -> Array:
        """The backup set's :math:`s_i` at states (B, n), shape (B, k): the set is where all are >= 0."""
        return self._s(np.ascontiguousarray(x, dtype=np.float64))

    def pending_batch(self, venv: Any) -> Array:
        """The commands already sent and not yet applied in each env of a native vector env, (N, d, m)."""
        sent = venv.memory("sent")
        return np.ascontiguousarray(sent.reshape(sent.shape[0], -1, self.model.m))

    def check(
        self, x: npt.ArrayLike, u: npt.ArrayLike, pending: npt.ArrayLike | None = None, strict: bool = True
    ) -> tuple[BoolArray, Array]:
        """Whether the candidates ``u`` (B, m) at states ``x`` (B, n) pass the rollout at every parameter
        vertex, and the smallest barrier value met (B,; over the vertices checked: a candidate that fails one
        is not rolled out at the next); ``strict``: with ``tolerance`` to spare. ``pending`` (B, d, m): the
        commands in flight, required where the plant has them. Arrays of other shapes, or candidates that are
        not finite, raise :class:`ParameterError`."""
        xs = self._states(x)
        B = xs.shape[0]
        us = np.ascontiguousarray(float_array(u, "candidates u"))
        if us.shape != (B, self.model.m):
            raise ParameterError(f"candidates u must have shape ({B}, {self.model.m}) for {B} states, got {us.shape}")
        if not np.all(np.isfinite(us)):
            raise ParameterError(f"candidates u must be finite numbers, got {us[~np.isfinite(us).all(axis=1)][0]}")
        tol = self.tolerance if strict else 0.0
        ok, worst = self._rollout.check(
            xs, us, self._theta, self._pending_or_none(self._pending(pending, B), B), *self._rollout_args(tol)
        )
        return ok, worst - self.margin

    def _states(self, x: npt.ArrayLike, batch: bool = True) -> Array:
        """``x`` as a contiguous (B, n) array (:func:`safe_envs.model.state_rows`: another shape raises
        :class:`ParameterError`; the compiled rollout reads exactly n entries per row)."""
        return state_rows(x, self.model.states, "model", self.model.name, batch)

    def _pending(self, pending: npt.ArrayLike | None, B: int, rows: bool = False) -> Array | None:
        """The pending inputs as a contiguous (B, d, m) array, ``d`` the plant's :attr:`delay_steps`; ``rows``:
        any shape holding B x d x m values is read as B rows of d commands first. ``None`` where the plant has
        no delay stays ``None``; where it has one, ``None``, another shape, or commands that are not finite or
        lie outside the action bounds (no command sent can) raise :class:`ParameterError`."""
        d, m = self.delay_steps, self.model.m
        if pending is None:
            if d:
                raise ParameterError(
                    f"this plant has an input delay ({d} commands in flight): pass pending= with shape ({B}, {d}, {m})"
                )
            return None
        p = float_array(pending, "pending inputs")
        if rows and p.size == B * d * m:
            p = np.reshape(p, (B, d, m))
        if p.shape != (B, d, m):
            raise ParameterError(f"pending inputs must have shape ({B}, {d}, {m}), got {p.shape}")
        if d and not (np.all(np.isfinite(p)) and np.all(p >= self.low) and np.all(p <= self.high)):
            raise ParameterError(
                f"pending inputs are commands already sent: finite and within the action bounds "
                f"[{self.low.tolist()}, {self.high.tolist()}], got {p.reshape(B, -1).tolist()}"
            )
        return np.ascontiguousarray(p)

    def certified(self, x: npt.ArrayLike, pending: npt.ArrayLike | None = None) -> BoolArray:
        """Whether states (B, n) (or one state) lie in the certified set: the backup action's rollout passes."""
        xa = float_array(x, "states")
        xs = self._states(xa, batch=xa.ndim > 1)
        ok, _ = self.check(xs, self.backup_action(xs), self._pending(pending, xs.shape[0], rows=True), strict=False)
        return ok if xa.ndim > 1 else ok[:1]

    def certify(
        self, action: npt.ArrayLike, x: npt.ArrayLike, t: float, pending: npt.ArrayLike | None = None
    ) -> tuple[Array, dict[str, Any]]:
        """The certified action for ``action`` at state ``x``, time ``t`` (s), and its report: the batch of one
        env of :meth:`certify_batch`, its report with Python scalars (``env_report(report, 0)``), built from
        the decision's outputs directly."""
        a = check_action(action, self.model.m)[None]
        xs = self._states(x, batch=False)
        pre = self._pending(pending, 1, rows=True)
        a_in = np.clip(a, self.low, self.high)
        active = acts_at(float(t), self.active_after)
        if active:
            u, lam, ok, worst, code = self._decide(xs, a_in, pre)
            lam_0, feasible, worst_0, status = lam.item(), ok.item(), worst.item(), STATUS[code[0]]
        else:
            u, lam_0, feasible, worst_0, status = a_in, 0.0, True, math.inf, STATUS[CODE_INACTIVE]
        corr = u - a
        slack = 0.0 if feasible else float(np.maximum(-worst_0, 0.0))
        h, h_next = self._barriers_now_and_next(xs, u)
        return u[0], Report(
            self._report(
                a[0].copy(), u[0].copy(), corr[0], correction_norms(corr).item(),
                intervened(corr, self.round_off).item(), active, h[0], feasible, h_next[0], slack, status, lam_0,
                worst_0,
            )
        )  # fmt: skip

    def certify_batch(
        self,
        actions: npt.ArrayLike,
        x: npt.ArrayLike,
        t: npt.ArrayLike,
        pending: Array | None = None,
        brief: bool = False,
    ) -> tuple[Array, dict[str, Any]]:
        """Certified actions (B, m) for a batch: actions (B, m), states (B, n), times (B,), pending (B, d, m);
        ``brief``: the report's :data:`shields.certifier.BRIEF_KEYS` only."""
        x = self._states(x)
        B = x.shape[0]
        pending = self._pending(pending, B)
        a = check_actions(actions, B, self.model.m)
        active, every = activity(t, B, self.active_after)
        a_in = np.clip(a, self.low, self.high)
        if every:  # (no gathers)
            u, lam, feasible, worst, code = self._decide(x, a_in, pending)
        else:
            u, lam, feasible = a_in.copy(), np.zeros(B), np.ones(B, dtype=bool)
            worst, code = np.full(B, np.inf), np.full(B, CODE_INACTIVE, dtype=np.int8)
            on = np.flatnonzero(active)
            u[on], lam[on], feasible[on], worst[on], code[on] = self._decide(
                x[on], a_in[on], None if pending is None else pending[on]
            )
        status = STATUS.take(code)
        corr = u - a
        norm, hit = correction_norms(corr), intervened(corr, self.round_off)
        slack = np.where(feasible, 0.0, np.maximum(-worst, 0.0))
        if brief:  # (no prediction: what a training loop counts)
            return u, brief_of(u, hit, feasible, norm, slack, status)
        h, h_next = self._barriers_now_and_next(x, u)
        return u, self._report(a, u, corr, norm, hit, active, h, feasible, h_next, slack, status, lam, worst)

    def _report(
        self,
        a: Any,
        u: Any,
        corr: Any,
        norm: Any,
        hit: Any,
        active: Any,
        h: Array,
        feasible: Any,
        h_next: Array,
        slack: Any,
        status: Any,
        lam: Any,
        worst: Any,
    ) -> dict[str, Any]:
        """The report of :meth:`certify_batch` (arrays over the batch) or :meth:`certify` (one env's values)."""
        return {
            "action_in": a,
            "action_out": u,
            "correction": corr,
            "correction_norm": norm,
            "intervened": hit,
            "active": active,
            "h": h,
            "feasible": feasible,
            "predicted_h": h_next,
            "slack": slack,
            "solver_status": status,
            "condition": self.condition_name,
            "blend": lam,
            "backup_active": lam > 0.0,
            "certified_margin": worst,
        }

    def _barriers_now_and_next(self, x: Array, u: Array) -> tuple[Array, Array]:
        """The barriers (B, n_barriers) at the states ``x`` (B, n) and at the nominal model's next sample under
        the actions ``u`` (B, m)."""
        return self._h(x), self._h(self._predict(x, u))

    def _decide(
        self, x: Array, a: Array, pending: Array | None
    ) -> tuple[Array, Array, BoolArray, Array, npt.NDArray[np.int8]]:
        """``(u, lam, feasible, worst, code)`` of the bounded agent actions ``a`` at the states ``x``
        (:meth:`shields.rollout.Rollout.decide`; ``code``: the :data:`STATUS` codes). A state that is not
        a number (a failed sensor) is not certified: the backup law's equilibrium input ``u_eq`` (bounded, and
        not a function of the state), ``feasible`` False and ``worst`` -inf (no margin is known)."""
        out = self._rollout.decide(
            x, a, self._theta, self._pending_or_none(pending, x.shape[0]), self.dt / self.substeps, self.substeps,
            self.horizon_steps, self.margin, self.tolerance, self.blend_iterations, self.per_input, self.low,
            self.high,
        )  # fmt: skip
        u, lam, feasible, worst, code = out
        if not feasible.all():  # (a state that is not a number fails every comparison of the rollout)
            bad = ~np.isfinite(x).all(axis=1)
            u[bad] = np.clip(np.asarray(self.backup.u_eq), self.low, self.high)
            lam[bad], feasible[bad], worst[bad], code[bad] = 1.0, False, -np.inf, CODE_OUTSIDE
        return out

    def _rollout_args(self, tol: float) -> tuple[float, int, int, float, float]:
        """(RK4 step, substeps, horizon periods, barrier threshold, backup-set threshold) of a rollout."""
        return self.dt / self.substeps, self.substeps, self.horizon_steps, self.margin + tol, tol

    def _pending_or_none(self, pending: Array | None, B: int) -> Array:
        return np.zeros((B, 0, self.model.m)) if pending is None else np.ascontiguousarray(pending)

    def _predict(self, x: Array, u: Array) -> Array:
        """The nominal model's next sample (RK4, ``substeps`` over ``dt``)."""
        with np.errstate(all="ignore"):
            return self.model.advance(x, u, self.dt, self.substeps)

    # -------------------------------------------------------------- API
    def certify_now(self, action: npt.ArrayLike) -> tuple[Array, dict[str, Any]]:
        """The certified action for ``action`` at the env's current state, time and pending commands."""
        pending = None if self.pending_fn is None else self.pending_fn(self.env)
        return self.certify(action, self.state_fn(self.env), self.time, pending)

    def infeasible_message(self, report: dict[str, Any]) -> str:
        if not np.all(np.isfinite(report["h"])):
            return (
                f"BackupShield: the state at t = {self.time:.6g} s is not a number (its barrier values are "
                f"{np.asarray(report['h']).tolist()}); sending the backup law's equilibrium input u_eq"
            )
        return (
            f"BackupShield: the state at t = {self.time:.6g} s is outside the certified set (the backup law's "
            f"rollout fails; smallest barrier value {report['certified_margin']:.3g}); sending the backup action"
        )


_ARGUMENTS = (
    "dt", "backup", "backup_options", "horizon", "blend_iterations", "per_input", "margin", "tolerance", "robust",
    "active_after", "model", "barriers", "state_fn", "on_infeasible", "proved_cells",
)  # fmt: skip


def _resolve_backup_model(
    model: ControlAffineModel | DiscreteModel | None, base: gym.Env
) -> ControlAffineModel | DiscreteModel:
    """The model the rollout integrates: ``model`` (an ODE or a discrete model), or the plant's own."""
    if isinstance(model, DiscreteModel):
        return model
    if model is not None and not isinstance(model, ControlAffineModel):
        raise ParameterError(
            f"model must be a safe_envs.ControlAffineModel or a safe_envs.discrete.DiscreteModel, got "
            f"{type(model).__name__}"
        )
    return resolve_model(model if model is not None else getattr(base, "action_model", None), base)


def _resolve_backup_barriers(
    barriers: Any, base: gym.Env, model: ControlAffineModel | DiscreteModel
) -> tuple[Barrier, ...] | StateBarriers:
    """The barriers the rollout keeps >= margin: SymPy :class:`Barrier` objects for an ODE (default the plant's),
    functions ``h(x) -> float`` of the state (as :class:`StateBarriers`) for a discrete model."""
    if isinstance(model, DiscreteModel):
        if barriers is None:
            raise ParameterError("a discrete model needs barriers=: functions h(x) -> float, safe where all are >= 0")
        if isinstance(barriers, StateBarriers):
            found = barriers
        elif any(isinstance(b, Barrier) for b in barriers):
            raise ParameterError(
                "the barriers of a discrete model are functions h(x) -> float of the state, not safe_envs.Barrier "
                "objects (e.g. lambda x: 0.3 - x[0])"
            )
        else:
            found = StateBarriers(barriers, model.n)
        if found.n != model.n:
            raise ParameterError(f"the barriers are functions of {found.n} states; the model has {model.n}")
        return found
    out = tuple(barriers if barriers is not None else getattr(base, "barriers", ()))
    if not out:
        raise ParameterError(f"{type(base).__name__} has no `barriers`: pass barriers= (safe_envs.Barrier objects)")
    if not all(isinstance(b, Barrier) for b in out):
        raise ParameterError(
            "the barriers of an ODE model are safe_envs.Barrier objects; functions h(x) of the state need the "
            "model as a safe_envs.discrete.DiscreteModel"
        )
    return out


def _resolve_backup(
    base: gym.Env,
    backup: BackupLaw | None,
    options: Mapping[str, Any] | None,
    model: ControlAffineModel | DiscreteModel,
    low: Array,
    high: Array,
) -> BackupLaw:
    """The backup law: ``backup``, or the plant's ``backup_law(**options)``; checked against the model and
    the action bounds."""
    if backup is None:
        if not hasattr(base, "backup_law"):
            raise ParameterError(f"{type(base).__name__} has no backup_law(): pass backup= (a BackupLaw)")
        backup = base.backup_law(**dict(options or {}))
    elif options:
        raise ParameterError("backup_options configures the plant's backup_law(); give it or backup=, not both")
    if not isinstance(backup, BackupLaw):
        raise ParameterError(f"backup must be a safe_envs.backup.BackupLaw, got {type(backup).__name__}")
    if len(backup.x_eq) != model.n or len(backup.u_eq) != model.m:
        raise ParameterError(
            f"the backup law has {len(backup.x_eq)} states and {len(backup.u_eq)} inputs; the model "
            f"{model.name!r} has {model.n} and {model.m}"
        )
    u_eq = np.asarray(backup.u_eq)
    if np.any(u_eq < low) or np.any(u_eq > high):
        raise ParameterError(
            f"the backup law leaves the action bounds: u_eq = {u_eq.tolist()} outside [{low.tolist()}, {high.tolist()}]"
        )
    return backup


@functools.lru_cache(maxsize=32)
def _parametric(cls: type, params: Any) -> ParametricDynamics:
    return ParametricDynamics(cls.true_dynamics, params)  # type: ignore[attr-defined]


_level_sets: dict[Any, BackupSet] = {}


def _cached_level_set(
    model: ControlAffineModel | DiscreteModel,
    law: BackupLaw,
    barriers: tuple[Barrier, ...] | StateBarriers,
    low: Array,
    high: Array,
    dt: float,
    substeps: int,
) -> BackupSet:
    """:func:`lqr_level_set`, computed once per process for each (model, law, barriers, bounds, dt)."""
    key = (id(model), law.x_eq, law.u_eq, law.gain, barriers, tuple(low), tuple(high), dt, substeps)
    if key not in _level_sets:
        _level_sets[key] = lqr_level_set(model, law, barriers, low, high, dt, substeps)
    return _level_sets[key]


def _positive(v: Any, what: str) -> float:
    return checked_number(v, what, low=0.0, open_low=True)


def _finite(v: Any, what: str, nonnegative: bool) -> float:
    return checked_number(v, what, low=0.0 if nonnegative else -math.inf)


def _view(name: str, env: gym.Env) -> Array:
    """The plant's view ``name`` (``"measured_state"`` or ``"state"``) of ``env``."""
    return np.asarray(getattr(env.unwrapped, name), dtype=np.float64)


def _delay_steps(base: gym.Env, m: int) -> int:
    """The commands in flight of a plant with ``pending_inputs``: its ``nominal_delay_steps`` (what the model
    knows, the length of its queue after reset), else the queue's length now."""
    d = getattr(base, "nominal_delay_steps", None)
    return int(d) if d is not None else int(np.asarray(base.pending_inputs).size // m)  # type: ignore[attr-defined]


def _pending_inputs(env: gym.Env) -> Array:
    return np.asarray(env.unwrapped.pending_inputs, dtype=np.float64)  # type: ignore[attr-defined]


#: the plants whose backup shields ship proved cells (``BACKUP_CELLS``, at their ``BACKUP_CELL_ROWS``)
PROVED_PLANTS = ("safe_envs/ReactionWheelPendulum-v0",)


def regenerate_proofs() -> None:
    """Prove again and store (:data:`shields.proved_set.STORE`) the cells of every plant of
    :data:`PROVED_PLANTS`, at each of its ``BACKUP_CELL_ROWS`` (factors of the nominal parameters): what
    ``make proofs`` runs."""
    if STORE.exists():
        STORE.unlink()
    for env_id in PROVED_PLANTS:
        rows: tuple[dict[str, float], ...] = getattr(gym.make(env_id).unwrapped, "BACKUP_CELL_ROWS", ({},))
        for factors in rows:
            robust = {k: [f, f] for k, f in factors.items()} or None
            cells = BackupShield(gym.make(env_id), robust=robust, proved_cells=False).prove()
            save_rows(cells)
            print(f"{env_id} {factors or 'nominal'}: {int(np.sum(cells.steps >= 0))} of {cells.grid.size} cells proved")
