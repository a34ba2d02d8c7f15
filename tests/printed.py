"""Compare numbers with the thesis's printed values."""

from __future__ import annotations

import numpy as np


def printed(rows: list[list[str]]) -> tuple[np.ndarray, np.ndarray]:
    """Values and half a unit of the last printed digit, from printed strings."""
    vals = np.array([[float(s) for s in r] for r in rows])
    half = np.array([[0.5 * 10.0 ** -(len(s.split(".")[1]) if "." in s else 0) for s in r] for r in rows])
    return vals, half


def assert_close_to_printed(ours: np.ndarray, rows: list[list[str]], rel: float) -> None:
    """Each entry within ``rel`` (relative) or within half a unit of its last printed digit."""
    vals, half = printed(rows)
    ours = np.asarray(ours, dtype=float).reshape(vals.shape)
    tol = np.maximum(rel * np.abs(vals), half)
    bad = np.abs(ours - vals) > tol
    assert not bad.any(), f"ours\n{ours}\nprinted\n{vals}\nmismatch at {np.argwhere(bad).tolist()}"


def assert_printed_digits(ours: np.ndarray, rows: list[list[str]]) -> None:
    """Each entry rounds to the printed value (within half a unit of the last digit, plus 1e-12)."""
    vals, half = printed(rows)
    ours = np.asarray(ours, dtype=float).reshape(vals.shape)
    bad = np.abs(ours - vals) > half + 1e-12
    assert not bad.any(), f"ours\n{ours}\nprinted\n{vals}\nmismatch at {np.argwhere(bad).tolist()}"
