"""What the two pendulums share: one angle kept within +/- a bound, tracking a pulse reference."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from safe_envs.backup import BackupLaw
from safe_envs.base import SafeControlEnv
from safe_envs.types import Array

__all__ = ["AngleLimitedEnv"]


class AngleLimitedEnv(SafeControlEnv):
    """Base of the pendulums: the limited angle is state ``ANGLE_INDEX``, its reference ``REFERENCE_INDEX``."""

    ANGLE_INDEX: ClassVar[int] = 0
    REFERENCE_INDEX: ClassVar[int] = 0
    FALLEN_ANGLE: ClassVar[float] = math.pi / 4  # rad: beyond this the pendulum is lost
    #: the thesis's LQR gains on the full state (u = -K x), the backup law of the backup-set shields
    BACKUP_GAIN: ClassVar[tuple[float, ...]]
    #: where BACKUP_GAIN is printed in the thesis
    BACKUP_SOURCE: ClassVar[str] = ""
    #: seconds the saturated LQR may take to bring the pendulum into its backup set
    BACKUP_HORIZON: ClassVar[float] = 1.0
    #: Bryson scales of the state (model units) for the backup set's Lyapunov weights 1 / scale^2: how far
    #: each state may stray inside the backup set (our choice, measured: larger sets, shorter rollouts)
    BACKUP_SCALES: ClassVar[tuple[float, ...]]
    #: the cyclic states the backup law leaves free (BackupLaw.free): their terms of BACKUP_GAIN are dropped
    BACKUP_FREE: ClassVar[tuple[int, ...]] = ()

    def backup_law(self) -> BackupLaw:
        """The backup law of :class:`shields.BackupShield`: the thesis's LQR, saturated at the bounds,
        ``u = clip(-K x)``, without its terms on the cyclic states of :data:`BACKUP_FREE` (which it leaves
        free); on the reaction wheel it also brings the wheel speed back."""
        n, m = self.model.n, self.model.m
        weights = tuple(1.0 / s**2 for s in self.BACKUP_SCALES)
        gain = tuple(0.0 if i in self.BACKUP_FREE else k for i, k in enumerate(self.BACKUP_GAIN))
        return BackupLaw(
            (0.0,) * n,
            (0.0,) * m,
            (gain,),
            self.BACKUP_HORIZON,
            source=self.BACKUP_SOURCE,
            weights=weights,
            free=self.BACKUP_FREE,
        )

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

    def terminated_batch(self, x: Array, params: Mapping[str, Array] | None = None) -> npt.NDArray[np.bool_]:
        return np.abs(x[:, self.ANGLE_INDEX]) > self.FALLEN_ANGLE
