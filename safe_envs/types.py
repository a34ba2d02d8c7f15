"""The array types every module of the package shares (NumPy's typing)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["Array", "BoolArray", "IntArray", "AnyArray"]

#: a float64 array: states (n,) or (N, n), inputs, barrier values, times
Array = npt.NDArray[np.float64]
#: a bool array: masks of envs or rows
BoolArray = npt.NDArray[np.bool_]
#: an int64 array: step counters, indices
IntArray = npt.NDArray[np.int64]
#: an array of any dtype: status strings (object), small codes (int8)
AnyArray = npt.NDArray[Any]
