"""Exceptions of shieldgym.

Every exception subclasses a builtin so that callers may catch either the
specific class or the builtin (``except ValueError`` catches a
:class:`ParameterError`).
"""

from __future__ import annotations

import numbers
from typing import TypeGuard

import numpy as np
import numpy.typing as npt

from safe_envs.types import Array

__all__ = [
    "ShieldgymError",
    "ParameterError",
    "ActionError",
    "RelativeDegreeError",
    "action_array",
    "float_array",
]


class ShieldgymError(Exception):
    """Base class of every shieldgym exception."""


class ParameterError(ShieldgymError, ValueError):
    """A parameter, keyword or configuration value is not allowed.

    The message names the offending value and what is allowed.
    """


class ActionError(ShieldgymError, ValueError):
    """An action is malformed: wrong shape, NaN or infinite."""


class RelativeDegreeError(ShieldgymError, ValueError):
    """A barrier has no (or the wrong) relative degree with respect to a model."""


def is_real(v: object) -> TypeGuard[float]:
    """A real number given as a Python or NumPy scalar (``np.float32``, ``np.int64`` included), not a bool."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def is_integer(v: object) -> TypeGuard[int]:
    """An integer given as a Python or NumPy scalar (``np.int64`` included), not a bool."""
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def unknown_names(kind: str, given: object, allowed: object) -> ParameterError:
    """Build the error for unknown names, listing the valid ones."""
    given_s = sorted(given)  # type: ignore[call-overload]
    allowed_s = sorted(allowed)  # type: ignore[call-overload]
    return ParameterError(f"unknown {kind} {given_s}; valid names are {allowed_s}")


def float_array(
    value: npt.ArrayLike, what: str, must: str = "must be numbers", error: type[ShieldgymError] = ParameterError
) -> Array:
    """``value`` as a float array; a value that is not real numbers (a string, a bool, a complex number, None,
    a ragged list) raises ``error``: "``what`` ``must``, got ``value``"."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        return value
    try:
        raw = np.asarray(value)
        if raw.dtype.kind not in "iuf" and raw.dtype.kind != "O":  # bool, complex, strings, dates
            raise TypeError(raw.dtype)
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise error(f"{what} {must}, got {value!r} ({type(value).__name__})") from e


def action_array(action: npt.ArrayLike, what: str = "action") -> Array:
    """``action`` as a float array; one that is not numbers raises :class:`ActionError` naming it."""
    return float_array(action, what, error=ActionError)
