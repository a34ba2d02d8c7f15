"""A backup law and its backup set for a discrete-time model, with the certified fraction per horizon.

:func:`design_backup` builds what :class:`shields.BackupShield` needs for an
env known only by its step :math:`x_{k+1} = F(x_k, u_k)`
(:class:`safe_envs.discrete.DiscreteModel`):

1. the Jacobians :math:`G, H` of the step at the equilibrium (central
   differences) and the discrete LQR gain :math:`K` on them (E.9)-(E.10),
   the law :math:`\\pi_B(x) = \\mathrm{clip}(u_{eq} - K (x - x_{eq}))`
   (:class:`safe_envs.backup.BackupLaw`);
2. its backup set, a level set of the closed loop's Lyapunov function on
   which the step itself decreases it (:func:`shields.backup.lqr_level_set`);
3. for each candidate horizon, the **certified fraction**: the share of
   states drawn uniformly in a box, among those inside the safe set, from
   which the law's rollout reaches the backup set within the horizon without
   leaving the safe set. These are the states the shield can hold; the
   chosen horizon is the shortest whose fraction is within ``0.001`` of the
   best (a longer rollout costs more per step).

``print(design)`` shows the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from safe_envs.backup import BackupLaw, dlqr_gain
from safe_envs.discrete import DiscreteModel, StateBarriers
from safe_envs.errors import ParameterError, checked_number, float_array
from safe_envs.types import Array
from shields.backup import BackupSet, lqr_level_set
from shields.rollout import discrete_rollout

__all__ = ["BackupDesign", "design_backup", "HORIZONS"]

#: the candidate horizons (s) of :func:`design_backup`
HORIZONS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)

#: a horizon is chosen when its certified fraction is within this of the best
WITHIN = 1e-3


@dataclass(frozen=True)
class BackupDesign:
    """What :func:`design_backup` found: ``law`` (its horizon the chosen one), ``backup_set``, and the rows
    ``(horizon s, periods, certified fraction)`` over ``samples`` safe states drawn in ``box``."""

    law: BackupLaw
    backup_set: BackupSet
    rows: tuple[tuple[float, int, float], ...]
    samples: int
    box: tuple[tuple[float, ...], tuple[float, ...]]

    def table(self) -> str:
        """The rows as a Markdown table, the chosen horizon marked."""
        lines = ["| horizon (s) | periods | certified fraction |", "|---|---|---|"]
        for horizon, steps, fraction in self.rows:
            mark = " (chosen)" if horizon == self.law.horizon else ""
            lines.append(f"| {horizon:g}{mark} | {steps} | {fraction:.3f} |")
        return "\n".join(lines) + f"\n\n{self.samples} safe states drawn uniformly in {list(map(list, self.box))}"

    def __str__(self) -> str:
        return self.table()


def design_backup(
    model: DiscreteModel,
    barriers: Sequence[Callable[[Array], float]] | StateBarriers,
    low: npt.ArrayLike,
    high: npt.ArrayLike,
    dt: float,
    x_eq: npt.ArrayLike,
    box: tuple[npt.ArrayLike, npt.ArrayLike],
    u_eq: npt.ArrayLike | None = None,
    Q: npt.ArrayLike | None = None,
    R: npt.ArrayLike | None = None,
    horizons: Sequence[float] = HORIZONS,
    samples: int = 4000,
    seed: int = 0,
) -> BackupDesign:
    """The backup law and set of ``model`` at ``(x_eq, u_eq)`` and the certified fraction per horizon.

    Parameters
    ----------
    model : DiscreteModel
        The env's step, one control period of ``dt`` (s).
    barriers : functions ``h(x) -> float`` (safe where all are >= 0), or a StateBarriers.
    low, high : the action bounds (m,).
    x_eq : the equilibrium the law regulates to (n,), inside the safe set; ``u_eq`` its input (default 0).
    box : ``(lower, upper)`` corners (n,) of the box the states are drawn in.
    Q, R : LQR weights (default identities); the diagonal of Q also weighs the Lyapunov function.
    horizons : candidate horizons (s, default :data:`HORIZONS`).
    samples : states drawn in the box (those outside the safe set are dropped).
    """
    if not isinstance(model, DiscreteModel):
        raise ParameterError(f"design_backup takes a safe_envs.discrete.DiscreteModel, got {type(model).__name__}")
    n, m = model.n, model.m
    hb = barriers if isinstance(barriers, StateBarriers) else StateBarriers(barriers, n)
    lo_u, hi_u = (_vector(v, m, what) for v, what in ((low, "low"), (high, "high")))
    if not np.all(lo_u < hi_u):
        raise ParameterError(f"low must lie below high, got {lo_u.tolist()} and {hi_u.tolist()}")
    dt = checked_number(dt, "dt (s)", low=0.0, open_low=True)
    x0 = _vector(x_eq, n, "x_eq")
    u0 = np.zeros(m) if u_eq is None else _vector(u_eq, m, "u_eq")
    Qm = np.eye(n) if Q is None else np.atleast_2d(float_array(Q, "Q"))
    Rm = np.eye(m) if R is None else np.atleast_2d(float_array(R, "R"))
    if Qm.shape != (n, n) or Rm.shape != (m, m):
        raise ParameterError(f"Q must be ({n}, {n}) and R ({m}, {m}), got {Qm.shape} and {Rm.shape}")
    hs = tuple(sorted({checked_number(h, "a horizon (s)", low=0.0, open_low=True) for h in horizons}))
    if not hs:
        raise ParameterError("horizons must hold at least one horizon (s)")
    box_lo, box_hi = (_vector(b, n, "box") for b in box)
    if not np.all(box_lo < box_hi):
        raise ParameterError(f"box must be (lower, upper) with lower < upper, got {box!r}")
    G, H = model.linearize(x0, u0)
    K = dlqr_gain(G, H, Qm, Rm)
    law = BackupLaw(tuple(x0), tuple(u0), tuple(map(tuple, K)), horizon=hs[-1], weights=tuple(np.diag(Qm)),
                    source="discrete LQR on the step's numerical linearization (shields.design_backup)")  # fmt: skip
    bset = lqr_level_set(model, law, hb, lo_u, hi_u, dt)
    assert bset.P is not None and bset.c is not None
    rollout = discrete_rollout(model, hb, law, bset.P, bset.c, lo_u, hi_u)
    rng = np.random.default_rng(seed)
    X = rng.uniform(box_lo, box_hi, size=(int(samples), n))
    X = np.ascontiguousarray(X[np.all(hb.batch(X) >= 0.0, axis=1)])
    if X.shape[0] == 0:
        raise ParameterError(f"no state drawn in box {box!r} lies inside the safe set")
    U = np.clip(law.u_eq - (X - x0) @ law.K.T, lo_u, hi_u)
    rows = []
    for h in hs:
        steps = max(1, int(math.ceil(h / dt - 1e-9)))
        ok, _ = rollout.check(X, U, None, None, dt, 1, steps, 0.0, 0.0)
        rows.append((h, steps, float(np.mean(ok))))
    best = max(f for _, _, f in rows)
    chosen = next(h for h, _, f in rows if f >= best - WITHIN)
    return BackupDesign(replace(law, horizon=chosen), bset, tuple(rows), int(X.shape[0]),
                        (tuple(map(float, box_lo)), tuple(map(float, box_hi))))  # fmt: skip


def _vector(v: npt.ArrayLike, size: int, what: str) -> Array:
    a = float_array(v, what).reshape(-1)
    if a.shape != (size,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"{what} must be {size} finite numbers, got {v!r}")
    return a
