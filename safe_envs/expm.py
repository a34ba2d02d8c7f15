r"""Matrix exponentials of many small matrices, compiled.

The sampling guard and the DCBF linearize a nonlinear model about every state
and discretize it with a zero-order hold: one exponential of a small matrix
(the maglev's is 10 x 10) per env and step. SciPy's ``expm`` computes a stack
matrix by matrix from Python; here the same method runs in
one compiled loop: the scaling and squaring algorithm with Pade approximants
of degree 3, 5, 7, 9 or 13 chosen by the 1-norm (N. J. Higham, "The scaling and
squaring method for the matrix exponential revisited", SIAM J. Matrix Anal.
Appl. 26(4), 2005, Algorithm 2.3 and Table 2.3).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from safe_envs.types import Array

__all__ = ["expm_batch"]


#: the largest 1-norm for which the Pade approximant of each degree is accurate to double precision
_THETA = (1.495585217958292e-2, 2.539398330063230e-1, 9.504178996162932e-1, 2.097847961257068e0, 5.371920351148152e0)
_B3 = np.array([120.0, 60.0, 12.0, 1.0])
_B5 = np.array([30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0])
_B7 = np.array([17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0])
_B9 = np.array(
    [17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0, 110880.0, 3960.0, 90.0, 1.0]
)
_B13 = np.array(
    [
        64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0, 129060195264000.0,
        10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0,
    ]
)  # fmt: skip


@numba.njit(cache=True)
def _mm(A: Array, B: Array) -> Array:
    """A @ B by loops (faster than a BLAS call for the few-by-few matrices here)."""
    n, k, m = A.shape[0], A.shape[1], B.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for p in range(k):
            a = A[i, p]
            for j in range(m):
                out[i, j] += a * B[p, j]
    return out


@numba.njit(cache=True)
def _solve(Q: Array, P: Array) -> Array:
    """Q^-1 P by Gaussian elimination with partial pivoting (Q is well conditioned here: Higham's bound)."""
    n, m = P.shape
    Q, X = Q.copy(), P.copy()
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(Q[r, c]) > abs(Q[p, c]):
                p = r
        if p != c:
            for j in range(n):
                Q[c, j], Q[p, j] = Q[p, j], Q[c, j]
            for j in range(m):
                X[c, j], X[p, j] = X[p, j], X[c, j]
        for r in range(c + 1, n):
            f = Q[r, c] / Q[c, c]
            if f != 0.0:
                for j in range(c, n):
                    Q[r, j] -= f * Q[c, j]
                for j in range(m):
                    X[r, j] -= f * X[c, j]
    for c in range(n - 1, -1, -1):
        for j in range(m):
            acc = X[c, j]
            for k in range(c + 1, n):
                acc -= Q[c, k] * X[k, j]
            X[c, j] = acc / Q[c, c]
    return X


@numba.njit(cache=True)
def _pade_low(A: Array, b: Array) -> tuple[Array, Array]:
    """U (odd part) and V (even part) of the Pade approximant of degree len(b) - 1 (3, 5, 7 or 9)."""
    n = A.shape[0]
    eye = np.eye(n)
    A2 = _mm(A, A)
    power = eye.copy()  # A^(2j)
    odd = b[1] * eye
    V = b[0] * eye
    for j in range(1, (len(b) - 1) // 2 + 1):
        power = _mm(power, A2)
        V = V + b[2 * j] * power
        odd = odd + b[2 * j + 1] * power
    return _mm(A, odd), V


@numba.njit(cache=True)
def _pade13(A: Array, b: Array) -> tuple[Array, Array]:
    """U and V of the degree-13 Pade approximant, with Higham's grouping of the powers."""
    eye = np.eye(A.shape[0])
    A2 = _mm(A, A)
    A4 = _mm(A2, A2)
    A6 = _mm(A2, A4)
    U = _mm(A, _mm(A6, b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = _mm(A6, b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    return U, V


@numba.njit(cache=True)
def _expm_one(A: Array) -> Array:
    norm = 0.0
    for j in range(A.shape[1]):
        norm = max(norm, np.sum(np.abs(A[:, j])))
    s = 0
    if norm <= _THETA[0]:
        U, V = _pade_low(A, _B3)
    elif norm <= _THETA[1]:
        U, V = _pade_low(A, _B5)
    elif norm <= _THETA[2]:
        U, V = _pade_low(A, _B7)
    elif norm <= _THETA[3]:
        U, V = _pade_low(A, _B9)
    else:
        s = max(0, int(np.ceil(np.log2(norm / _THETA[4]))))
        U, V = _pade13(A / 2.0**s, _B13)
    R = _solve(V - U, V + U)
    for _ in range(s):
        R = _mm(R, R)
    return R


@numba.njit(cache=True)
def _expm_many(A: Array) -> Array:
    out = np.empty(A.shape)
    for i in range(A.shape[0]):
        out[i] = _expm_one(A[i].copy())  # (a C-ordered copy: the products' fast path)
    return out


def expm_batch(A: npt.ArrayLike) -> Array:
    """The exponential of every matrix of ``A`` (..., n, n), one compiled loop (module docstring)."""
    A = np.asarray(A, dtype=np.float64)
    if not np.all(np.isfinite(A)):  # the Pade solve needs finite entries; NaN propagates as in SciPy
        out = np.full(A.shape, np.nan)
        good = np.isfinite(A).all(axis=(-2, -1))
        out[good] = expm_batch(A[good])
        return out
    n = A.shape[-1]
    return _expm_many(np.ascontiguousarray(A.reshape(-1, n, n))).reshape(A.shape)
