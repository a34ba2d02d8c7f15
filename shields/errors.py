"""Exceptions and warnings of the shields."""

from __future__ import annotations

from safe_envs.errors import ActionError, ParameterError, RelativeDegreeError, ShieldgymError

__all__ = [
    "ActionError",
    "ParameterError",
    "RelativeDegreeError",
    "ShieldInfeasibleError",
    "ShieldInfeasibleWarning",
]


class ShieldInfeasibleError(ShieldgymError, RuntimeError):
    """The safety rows and the action bounds cannot all hold (raised only with ``on_infeasible="raise"``)."""


class ShieldInfeasibleWarning(UserWarning):
    """Issued once per episode when the shield had to return a best-effort action."""
