"""Exceptions of shieldgym.

Every exception subclasses a builtin so that callers may catch either the
specific class or the builtin (``except ValueError`` catches a
:class:`ParameterError`).
"""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Sequence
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
    "checked_number",
    "checked_factors",
    "closest",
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


def checked_number(
    v: object,
    what: str,
    *,
    integer: bool = False,
    low: float = -math.inf,
    high: float = math.inf,
    open_low: bool = False,
) -> float:
    """The one rule for a number given by a user (an argument, a config value): a Python or NumPy real (an
    integer where ``integer``), never a bool or a string, finite, at least ``low`` (above it when
    ``open_low``) and at most ``high``. Returns it as a float (an int where ``integer``); otherwise raises
    :class:`ParameterError`: "``what`` must be <the rule>, got <v>"."""
    kind = "an integer" if integer else "a finite number"
    try:
        x = float(v) if (is_integer(v) if integer else is_real(v)) else math.nan  # type: ignore[arg-type]
    except OverflowError:  # (an int beyond the floats)
        x = math.nan
    if not (math.isfinite(x) and (x > low if open_low else x >= low) and x <= high):
        parts = []
        if low > -math.inf:
            parts.append(f"{'>' if open_low else '>='} {_bound(low)}")
        if high < math.inf:
            parts.append(f"<= {_bound(high)}")
        given = repr(v) if len(repr(v)) <= 80 else repr(v)[:77] + "..."
        raise ParameterError(f"{what} must be {kind}{' ' + ' and '.join(parts) if parts else ''}, got {given}")
    return int(v) if integer else x  # type: ignore[call-overload]


def checked_factors(v: object, what: str) -> tuple[float, float]:
    """Factors of a nominal parameter as ``[low, high]``: two finite numbers with ``0 < low <= high``;
    otherwise a :class:`ParameterError` naming ``what``."""
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 2:
        raise ParameterError(f"{what} must be factors [low, high] with 0 < low <= high, got {v!r}")
    lo = checked_number(v[0], f"{what}: low", low=0.0, open_low=True)  # type: ignore[index]
    hi = checked_number(v[1], f"{what}: high", low=lo)  # type: ignore[index]
    return lo, hi


def _bound(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


def unknown_names(kind: str, given: object, allowed: object) -> ParameterError:
    """Build the error for unknown names: the closest valid name of each (``difflib``), then all of them."""
    given_s = sorted(given)  # type: ignore[call-overload]
    allowed_s = sorted(allowed)  # type: ignore[call-overload]
    hint = closest(given_s, allowed_s)
    return ParameterError(f"unknown {kind} {given_s}{hint}; valid names are {allowed_s}")


def closest(given: Sequence[object], allowed: Sequence[object]) -> str:
    """``" (did you mean 'x'?)"``: the closest valid name of each given one (:func:`difflib.get_close_matches`,
    the names compared as strings), or ``""`` when none is close."""
    names = [str(a) for a in allowed]
    found = [m[0] for g in given if (m := difflib.get_close_matches(str(g), names, n=1, cutoff=0.6))]
    if not found:
        return ""
    return " (did you mean " + ", ".join(repr(f) for f in found) + "?)"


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
