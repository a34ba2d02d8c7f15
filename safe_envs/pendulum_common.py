"""What the two pendulums share: one angle kept within +/- a bound, tracking a pulse reference."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from safe_envs.base import SafeControlEnv

__all__ = ["AngleLimitedEnv"]


class AngleLimitedEnv(SafeControlEnv):
    """Base of the pendulums: the limited angle is state ``ANGLE_INDEX``, its reference ``REFERENCE_INDEX``."""

    ANGLE_INDEX: ClassVar[int] = 0
    REFERENCE_INDEX: ClassVar[int] = 0
    FALLEN_ANGLE: ClassVar[float] = math.pi / 4  # rad: beyond this the pendulum is lost

    @property
    def angle_max(self) -> float:
        """The safety bound of the limited angle, rad."""
        raise NotImplementedError

    def tracking_error(self) -> float:
        """Limited angle minus its reference, rad."""
        return float(self._x[self.ANGLE_INDEX] - self._ref_now[self.REFERENCE_INDEX])

    def limit_ratio(self, x: npt.ArrayLike | None = None) -> float:
        """|angle| / angle_max."""
        xs = self._x if x is None else np.asarray(x)
        return float(abs(xs[self.ANGLE_INDEX]) / self.angle_max)

    def _terminated(self, x: tuple[float, ...]) -> bool:
        return abs(x[self.ANGLE_INDEX]) > self.FALLEN_ANGLE

    def _terminated_batch(
        self, x: npt.NDArray[np.float64], params: Mapping[str, npt.NDArray[np.float64]] | None = None
    ) -> npt.NDArray[np.bool_]:
        return np.abs(x[:, self.ANGLE_INDEX]) > self.FALLEN_ANGLE  # type: ignore[no-any-return]
