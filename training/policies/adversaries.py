"""The agents that ``shieldgym verify`` sets against a shield: counter-based randomness and the greedy adversary.

:func:`episode_uniform` draws numbers that depend only on (episode seed, stream,
counter), so that the vector run and a scalar replay of one episode draw the same
numbers without sharing any generator state. :class:`GreedyAdversary` is the
hardest cheap agent: each step, the vertex of the action box that pushes the
nominal model's next sample deepest toward the safe set's boundary.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import numpy.typing as npt

from safe_envs.barrier import margin
from safe_envs.types import Array
from safe_envs.vector import barrier_values_batch

__all__ = ["episode_uniform", "GreedyAdversary"]

_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


def _mix(z: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """SplitMix64's finalizer, vectorized (wrapping uint64 arithmetic)."""
    z = (z + np.uint64(0x9E3779B97F4A7C15)) & _MASK
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _MASK
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _MASK
    return z ^ (z >> np.uint64(31))


def episode_uniform(seeds: npt.ArrayLike, stream: int, counter: npt.ArrayLike) -> Array:
    """Uniform numbers in [0, 1) that depend only on (episode seed, stream, counter).

    A counter-based generator: the vector run and a scalar replay of one
    episode draw the same numbers without sharing any generator state.
    """
    s = np.asarray(seeds, dtype=np.uint64)
    c = np.asarray(counter, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = _mix(_mix(s ^ np.uint64(stream) * np.uint64(0xD1B54A32D192ED03)) ^ c)
    return (z >> np.uint64(11)).astype(np.float64) * 2.0**-53


class GreedyAdversary:
    """Each step, the vertex of the action box whose nominal-model prediction (the action held for
    ``lookahead`` seconds, default one control period) has the smallest barrier value."""

    def __init__(self, env: Any, lookahead: float | None = None) -> None:
        low = np.asarray(env.action_space.low, dtype=np.float64)
        high = np.asarray(env.action_space.high, dtype=np.float64)
        self.vertices = np.array(list(itertools.product(*zip(low, high))), dtype=np.float64)
        self.model = env.action_model
        #: the view of the plant the adversary reads (the state of ``model``)
        self.view = env.action_state
        self.h = barrier_values_batch(tuple(env.barriers), tuple(self.model.states))
        periods = 1 if lookahead is None else max(1, int(round(lookahead / env.dt)))
        self.substeps = int(env.substeps)
        self.steps = periods * self.substeps
        self.step_size = env.dt / self.substeps

    def __call__(self, x: Array) -> Array:
        """The adversary's actions (B, m) at the states ``x`` (B, n) of its view."""
        V = self.vertices.shape[0]
        X = np.ascontiguousarray(np.repeat(x[:, : self.model.n], V, axis=0))
        U = np.ascontiguousarray(np.tile(self.vertices, (x.shape[0], 1)))
        with np.errstate(all="ignore"):
            h = margin(self.h(self.model.rk4_batch(X, U, self.step_size, self.steps))).reshape(x.shape[0], V)
        return self.vertices[np.argmin(h, axis=1)]
