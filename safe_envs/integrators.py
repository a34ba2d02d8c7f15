"""Fixed-step integration: on tuples of floats (the hot path of one env) and on batches (the vector envs)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from safe_envs.types import Array

__all__ = ["rk4", "rk4_batch"]

Deriv = Callable[[float, Sequence[float], Sequence[float]], Sequence[float]]


def rk4(f: Deriv, t0: float, x: tuple[float, ...], u: tuple[float, ...], h: float, n: int) -> tuple[float, ...]:
    """``n`` classical Runge-Kutta steps of size ``h`` (s) from ``(t0, x)``, input ``u`` held (zero-order hold).

    ``f(t, x, u)`` returns the state derivative.
    """
    for i in range(n):
        t = t0 + i * h
        k1 = f(t, x, u)
        k2 = f(t + h / 2, tuple([a + h / 2 * b for a, b in zip(x, k1)]), u)
        k3 = f(t + h / 2, tuple([a + h / 2 * b for a, b in zip(x, k2)]), u)
        k4 = f(t + h, tuple([a + h * b for a, b in zip(x, k3)]), u)
        x = tuple([a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)])
    return x


def rk4_batch(f: Callable[[Array, Array, Array], Array], t0: Array, x: Array, u: Array, h: float, n: int) -> Array:
    """:func:`rk4` for a batch: ``x`` (B, n), ``u`` (B, m), times ``t0`` (B,) in s; the same arithmetic per row."""
    for i in range(n):
        t = t0 + i * h
        k1 = f(t, x, u)
        k2 = f(t + h / 2, x + h / 2 * k1, u)
        k3 = f(t + h / 2, x + h / 2 * k2, u)
        k4 = f(t + h, x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
