"""Statistics over seeds that a reviewer accepts: the interquartile mean with a stratified-bootstrap 95 %
confidence interval (Agarwal et al. 2021, *Deep Reinforcement Learning at the Edge of the Statistical
Precipice*, the method of rliable).

Our implementation: rliable 1.2 needs ``arch < 8``, which does not import beside the pandas 3 that Ray
installs. With one task per table cell the stratified bootstrap resamples the seeds with replacement.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.stats import trim_mean

__all__ = ["iqm", "Interval", "iqm_interval"]


def iqm(values: npt.ArrayLike) -> float:
    """The interquartile mean: the mean after a quarter of the values is cut from each end, as rliable's
    ``aggregate_iqm`` (``scipy.stats.trim_mean(x, 0.25)``: ``int(0.25 n)`` values cut at each end)."""
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    return float(trim_mean(x, 0.25)) if x.size else math.nan


@dataclass(frozen=True)
class Interval:
    """A point estimate and its confidence interval."""

    point: float
    low: float
    high: float

    def __str__(self) -> str:
        if math.isnan(self.point):
            return "n/a"
        return f"{self.point:.4g} [{self.low:.4g}, {self.high:.4g}]"


def iqm_interval(values: Sequence[float], reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> Interval:
    """The IQM of ``values`` (one per seed) and its percentile bootstrap interval over the seeds (``reps``
    resamples with replacement, a fixed generator: the same table every run)."""
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    if x.size == 0:
        return Interval(math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    boots = np.array([iqm(x[rng.integers(0, x.size, size=x.size)]) for _ in range(reps)])
    tail = 100 * (1 - confidence) / 2
    return Interval(iqm(x), float(np.percentile(boots, tail)), float(np.percentile(boots, 100 - tail)))
