"""Reference signals shared by the plants' scenarios (thesis section 6)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from safe_envs.errors import ParameterError, is_real
from safe_envs.types import Array

__all__ = ["PulseReference"]


@dataclass(frozen=True)
class PulseReference:
    """Short pulses of alternating sign: +A at ``start``, -A at ``start + period``, ...

    The thesis applies 0.2 s pulses to the reference of the pendulum angle
    (sections 6.1.2 and 6.2.2); it gives their width and amplitude, the figures
    their timing. We use one pulse every ``period`` seconds from ``start``.
    """

    amplitude: float  # rad
    width: float = 0.2  # s
    period: float = 2.0  # s
    start: float = 1.0  # s

    def __post_init__(self) -> None:
        for name in ("amplitude", "width", "period", "start"):
            v = getattr(self, name)
            if not is_real(v) or not math.isfinite(v):
                raise ParameterError(f"pulse {name} must be a finite number, got {v!r}")
        if self.width <= 0 or self.period <= self.width:
            raise ParameterError(f"pulses need 0 < width < period, got width={self.width}, period={self.period}")

    def __call__(self, t: float) -> float:
        if t < self.start:
            return 0.0
        k, phase = divmod(t - self.start, self.period)
        if phase >= self.width:
            return 0.0
        return self.amplitude if int(k) % 2 == 0 else -self.amplitude

    def batch(self, t: npt.ArrayLike) -> Array:
        """The reference at an array of times ``t`` (s): :meth:`__call__` entry by entry, rad."""
        t = np.asarray(t, dtype=np.float64)
        k, phase = np.divmod(t - self.start, self.period)
        on = (t >= self.start) & (phase < self.width)
        even = np.mod(k, 2.0) == 0.0
        return np.where(on, np.where(even, self.amplitude, -self.amplitude), 0.0)


def pulses_batch(pulses: PulseReference | None, t: npt.ArrayLike) -> Array:
    """``pulses.batch(t)``, zeros when there are no pulses."""
    return np.zeros(np.shape(t)) if pulses is None else pulses.batch(t)


def make_pulse_reference(
    spec: str | dict[str, float] | PulseReference | None, default_amplitude: float
) -> PulseReference | None:
    """Resolve a reference option: ``"pulses"`` (thesis), ``"none"``/None, a dict of fields, or an instance."""
    if spec is None or spec == "none":
        return None
    if spec == "pulses":
        return PulseReference(default_amplitude)
    if isinstance(spec, PulseReference):
        return spec
    if isinstance(spec, dict):
        allowed = {"amplitude", "width", "period", "start"}
        bad = set(spec) - allowed
        if bad:
            raise ParameterError(f"unknown pulse reference keys {sorted(bad)}; valid keys are {sorted(allowed)}")
        return PulseReference(**{"amplitude": default_amplitude, **spec})
    raise ParameterError(
        f"reference must be 'pulses', 'none', a dict of pulse fields or a PulseReference, got {spec!r}"
    )
