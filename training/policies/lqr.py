r"""Linear quadratic regulators (appendix E) as policies.

Continuous time (E.1)-(E.5): :math:`u = -K x`, :math:`K = R^{-1}B^TP`,
:math:`A^TP + PA - PBR^{-1}B^TP + Q = 0`. Discrete time (E.6)-(E.10):
:math:`K = (R + H^TPH)^{-1}H^TPG` with the discrete Riccati equation (E.9).
With a reference the law is :math:`u = -K (x - x_{ref})`, which for the
reaction wheel is (6.13)/(6.20): :math:`u = -Kx + K_{11}\alpha_{ref}`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from safe_envs.backup import dlqr_gain, lqr_gain
from safe_envs.errors import ParameterError
from safe_envs.types import Array
from training.policies.base import NominalPolicy

__all__ = ["lqr_gain", "dlqr_gain", "LQRPolicy"]


class LQRPolicy(NominalPolicy):
    """State feedback ``u = -K (x - x_ref)`` on the thesis envs' observations.

    Parameters
    ----------
    K : array (m, n) or (n,)
        The gains (for example (6.12), (6.19), (6.39)).
    n_state : int, optional
        How many leading observation entries are the state (default: K's columns).
    reference_states : sequence of int
        For each reference entry of the observation (after the state), the index
        of the state it is the reference of; default none (regulation to 0).
    """

    def __init__(self, K: npt.ArrayLike, n_state: int | None = None, reference_states: Sequence[int] = ()) -> None:
        self.K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        if not np.all(np.isfinite(self.K)):
            raise ParameterError(f"K must be finite, got {self.K.tolist()}")
        self.n = self.K.shape[1] if n_state is None else int(n_state)
        if self.n != self.K.shape[1]:
            raise ParameterError(f"K has {self.K.shape[1]} columns but the state has {self.n} entries")
        self.reference_states = tuple(int(i) for i in reference_states)
        bad = [i for i in self.reference_states if not 0 <= i < self.n]
        if bad:
            raise ParameterError(f"reference_states {bad} are not state indices in [0, {self.n})")

    @classmethod
    def from_weights(
        cls,
        A: npt.ArrayLike,
        B: npt.ArrayLike,
        Q: npt.ArrayLike,
        R: npt.ArrayLike,
        discrete: bool = False,
        **kwargs: object,
    ) -> LQRPolicy:
        """Design the gains from Q, R (continuous (E.4) or discrete (E.9) Riccati equation)."""
        K = dlqr_gain(A, B, Q, R) if discrete else lqr_gain(A, B, Q, R)
        return cls(K, **kwargs)  # type: ignore[arg-type]

    stateless_batch = True

    def act_batch(self, obs: Array) -> Array:
        x = obs[:, : self.n].copy()
        refs = obs[:, self.n : self.n + len(self.reference_states)]
        for j, i in enumerate(self.reference_states):
            x[:, i] -= refs[:, j]
        return -np.einsum("mn,bn->bm", self.K, x)

    def act(self, obs: Array) -> Array:
        x = obs[: self.n].copy()
        refs = obs[self.n : self.n + len(self.reference_states)]
        for i, r in zip(self.reference_states, refs):
            x[i] -= r
        return -(self.K @ x)
