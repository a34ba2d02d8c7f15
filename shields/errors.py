"""Exceptions and warnings of the shields."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable

from safe_envs.errors import ActionError, ParameterError, RelativeDegreeError, ShieldgymError

__all__ = [
    "ActionError",
    "ParameterError",
    "RelativeDegreeError",
    "ShieldInfeasibleError",
    "ShieldInfeasibleWarning",
    "ON_INFEASIBLE",
    "act_on_infeasible",
    "checked_on_infeasible",
]

logger = logging.getLogger("shields")
#: what a shield does at a step it cannot certify
ON_INFEASIBLE = ("warn", "raise", "ignore")


class ShieldInfeasibleError(ShieldgymError, RuntimeError):
    """The safety rows and the action bounds cannot all hold (raised only with ``on_infeasible="raise"``)."""


class ShieldInfeasibleWarning(UserWarning):
    """Issued once per episode when the shield had to return a best-effort action."""


def checked_on_infeasible(value: object) -> str:
    """``value`` if it is one of :data:`ON_INFEASIBLE`, else a :class:`ParameterError` naming them."""
    if value not in ON_INFEASIBLE:
        raise ParameterError(f"on_infeasible must be one of {list(ON_INFEASIBLE)}, got {value!r}")
    return str(value)


def act_on_infeasible(on_infeasible: str, warned: bool, message: Callable[[], str], stacklevel: int = 4) -> bool:
    """What a shield does at a step it could not certify, by its ``on_infeasible``: raise
    :class:`ShieldInfeasibleError` (``"raise"``), warn with :class:`ShieldInfeasibleWarning` unless it has
    ``warned`` already (``"warn"``), or nothing (``"ignore"``); the message is built only when it is used
    (and for the ``shields`` logger at DEBUG). Returns whether the shield has now warned."""
    if logger.isEnabledFor(logging.DEBUG):
        logger.debug(message())
    if on_infeasible == "ignore" or (on_infeasible == "warn" and warned):
        return warned
    if on_infeasible == "raise":
        raise ShieldInfeasibleError(message())
    warnings.warn(message(), ShieldInfeasibleWarning, stacklevel=stacklevel)
    return True
