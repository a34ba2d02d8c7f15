r"""What a plant tells the backup-set shields (:mod:`shields.backup`): its backup law.

A backup law :math:`\pi_B` is a feedback that respects the action bounds,

.. math:: \pi_B(x) = \mathrm{clip}\big(u_{eq} - K (x - x_{eq}),\ u_{low},\ u_{high}\big)

(``gain`` None: the constant :math:`u_{eq}`, the cars braking at their bound),
together with what the shield needs to roll it out: how long it may take to
reach its backup set (``horizon``), the backup set itself when the plant
knows one in closed form (``terminal``; otherwise the shield computes a level
set of the law's Lyapunov function, :func:`shields.backup.lqr_level_set`), and
the rollout's dynamics when they differ from the nominal model's (the cars:
the leader braking at its worst-case deceleration).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.linalg
import sympy as sp

from safe_envs.errors import ParameterError, checked_number, is_integer
from safe_envs.types import Array

__all__ = ["BackupLaw", "lqr_gain", "dlqr_gain"]


@dataclass(frozen=True)
class BackupLaw:
    """A plant's backup law (see the module docstring).

    Attributes
    ----------
    x_eq : tuple of n floats
        The equilibrium the law regulates to (model units).
    u_eq : tuple of m floats
        The input at the equilibrium (inside the action bounds); the law's constant value when ``gain`` is None.
    gain : tuple of m tuples of n floats, or None
        K of :math:`u = u_{eq} - K (x - x_{eq})`, clipped to the bounds.
    horizon : float
        Seconds the shield's rollout may take to bring the plant into the backup set (> 0).
    terminal : tuple of SymPy expressions of the model's states
        A backup set :math:`\\{x : s_i(x) \\ge 0\\ \\forall i\\}`, invariant under the law and inside the safe set,
        when the plant knows one; empty: the shield computes a level set.
    rollout_dynamics : callable, optional
        ``rollout_dynamics(x_dot) -> x_dot'``: the rollout's derivative from the model's (SymPy, same
        symbols); None: the model's.
    source : str
        Where the law comes from (a thesis equation, a design rule).
    weights : tuple of n floats, optional
        Q of the Lyapunov equation :math:`A_{cl}^T P A_{cl} - P = -Q` whose level set is the backup set
        (:func:`shields.backup.lqr_level_set`), as its diagonal; None: the identity.
    free : tuple of ints
        States the law leaves free: cyclic states (the Furuta's arm angle), on which neither the model, nor
        the law, nor the barriers depend. The level set is then one of the other states' Lyapunov function
        (a cylinder along the free ones). Default none.
    """

    x_eq: tuple[float, ...]
    u_eq: tuple[float, ...]
    gain: tuple[tuple[float, ...], ...] | None
    horizon: float
    terminal: tuple[sp.Expr, ...] = ()
    rollout_dynamics: Callable[[list[sp.Expr]], list[sp.Expr]] | None = None
    source: str = ""
    #: the diagonal of Q in the Lyapunov equation of the backup set, one weight per state
    #: (1 / scale^2: Bryson's rule; None: the identity)
    weights: tuple[float, ...] | None = None
    #: the indices of the cyclic states the law leaves free (no gain on them)
    free: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        # (the law is a key of the shields' caches: sequences and arrays become tuples of floats)
        x_eq, u_eq = _floats(self.x_eq, "the backup law's x_eq"), _floats(self.u_eq, "the backup law's u_eq")
        n, m = len(x_eq), len(u_eq)
        object.__setattr__(self, "x_eq", x_eq)
        object.__setattr__(self, "u_eq", u_eq)
        object.__setattr__(
            self, "horizon", checked_number(self.horizon, "the backup horizon (s)", low=0.0, open_low=True)
        )
        if self.gain is not None:
            try:
                K = np.asarray(self.gain, dtype=np.float64)
            except (TypeError, ValueError):
                K = np.full((0,), np.nan)
            if K.shape != (m, n) or not np.all(np.isfinite(K)):
                raise ParameterError(f"the backup gain must be finite numbers with shape ({m}, {n}), got {self.gain!r}")
            object.__setattr__(self, "gain", tuple(tuple(float(k) for k in row) for row in K))
        if self.weights is not None:
            w = _floats(self.weights, "the backup law's weights")
            if len(w) != n or min(w) <= 0:
                raise ParameterError(f"the backup law's weights must be {n} positive numbers, got {self.weights!r}")
            object.__setattr__(self, "weights", w)
        free = tuple(self.free) if isinstance(self.free, (tuple, list)) else (None,)
        if not all(is_integer(i) and 0 <= i < n for i in free) or len(set(free)) != len(free) or len(free) >= n:
            raise ParameterError(
                f"the backup law's free states must be distinct indices in [0, {n}), not all, got {self.free!r}"
            )
        free = tuple(int(i) for i in free)
        if free and np.any(self.K[:, list(free)] != 0.0):
            raise ParameterError(f"the backup law leaves states {list(free)} free: its gain on them must be 0")
        object.__setattr__(self, "free", tuple(sorted(free)))

    def kept_states(self, states: Sequence[sp.Symbol], exprs: Sequence[sp.Expr]) -> list[int]:
        """The indices of the states the backup set bounds: all but the free ones, which must be cyclic (no
        expression of ``exprs``, the model's and the barriers', depends on them); otherwise a
        :class:`ParameterError` naming them."""
        used = set().union(*(sp.sympify(e).free_symbols for e in exprs))
        named = [str(states[i]) for i in self.free if states[i] in used]
        if named:
            raise ParameterError(f"the backup law leaves {named} free, but the model or a barrier depends on them")
        return [i for i in range(len(states)) if i not in self.free]

    @property
    def K(self) -> Array:
        """The gain as an (m, n) array (zeros for a constant law)."""
        if self.gain is None:
            return np.zeros((len(self.u_eq), len(self.x_eq)))
        return np.asarray(self.gain, dtype=np.float64)

    def law_exprs(self, states: Sequence[sp.Symbol], low: Array, high: Array) -> list[sp.Expr]:
        """:math:`\\pi_B(x)` as SymPy expressions of ``states``, clipped to [low, high]."""
        K = self.K
        z = [s - x0 for s, x0 in zip(states, self.x_eq)]
        out = []
        for i, u0 in enumerate(self.u_eq):
            v = sp.Float(u0) - sum((sp.Float(K[i, j]) * z[j] for j in range(len(z)) if K[i, j] != 0.0), sp.S.Zero)
            lo, hi = float(low[i]), float(high[i])
            if np.isfinite(lo):
                v = sp.Max(v, sp.Float(lo))
            if np.isfinite(hi):
                v = sp.Min(v, sp.Float(hi))
            out.append(v)
        return out


def _floats(v: object, what: str) -> tuple[float, ...]:
    """A non-empty sequence of finite numbers as a tuple of floats; otherwise a :class:`ParameterError`."""
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        a = np.full(0, np.nan)
    if a.size == 0 or not np.all(np.isfinite(a)) or np.asarray(v, dtype=object).ndim > 1:
        raise ParameterError(f"{what} must be a sequence of finite numbers, got {v!r}")
    return tuple(float(e) for e in a)


def lqr_gain(A: npt.ArrayLike, B: npt.ArrayLike, Q: npt.ArrayLike, R: npt.ArrayLike) -> Array:
    """Continuous-time LQR gain K (E.5) from the algebraic Riccati equation (E.4), shape (m, n)."""
    A, B, Q, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, Q, R))
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def dlqr_gain(G: npt.ArrayLike, H: npt.ArrayLike, Q: npt.ArrayLike, R: npt.ArrayLike) -> Array:
    """Discrete-time LQR gain K (E.10) from the discrete Riccati equation (E.9), shape (m, n)."""
    G, H, Q, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (G, H, Q, R))
    P = scipy.linalg.solve_discrete_are(G, H, Q, R)
    return np.linalg.solve(R + H.T @ P @ H, H.T @ P @ G)
