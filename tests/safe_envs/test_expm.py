"""The compiled matrix exponential of a stack is SciPy's, matrix by matrix; ZOH of a stack = ZOH one by one."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs.expm import expm_batch
from safe_envs.model import zoh


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 10), st.integers(1, 6), st.sampled_from([1e-6, 1e-2, 0.2, 1.0, 3.0, 20.0]), st.integers(0, 2**32 - 1)
)
def test_expm_batch_is_scipys_expm_matrix_by_matrix(n: int, B: int, scale: float, seed: int) -> None:
    # every Pade degree (3 to 13) and the scaling and squaring are reached by the norms drawn here
    A = np.random.default_rng(seed).normal(size=(B, n, n)) * scale
    E = expm_batch(A)
    for i in range(B):
        want = scipy.linalg.expm(A[i])
        np.testing.assert_allclose(E[i], want, rtol=0, atol=1e-11 * np.abs(want).max())


def test_expm_batch_keeps_leading_axes_and_propagates_nan() -> None:
    A = np.random.default_rng(1).normal(size=(2, 3, 4, 4)) * 0.5
    A[1, 2, 0, 0] = np.nan
    E = expm_batch(A)
    assert E.shape == A.shape
    assert np.isnan(E[1, 2]).all() and np.isfinite(np.delete(E.reshape(6, 4, 4), 5, axis=0)).all()
    np.testing.assert_allclose(E[0, 1], scipy.linalg.expm(A[0, 1]), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(expm_batch(np.zeros((3, 2, 2))), np.broadcast_to(np.eye(2), (3, 2, 2)))


def test_zoh_of_a_stack_is_the_zoh_of_each_pair() -> None:
    rng = np.random.default_rng(2)
    A, Bm = rng.normal(size=(5, 6, 6)), rng.normal(size=(5, 6, 4))
    G, H = zoh(A, Bm, 0.01)
    for i in range(5):
        Gi, Hi = zoh(A[i], Bm[i], 0.01)
        np.testing.assert_allclose(G[i], Gi, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(H[i], Hi, rtol=1e-13, atol=1e-15)
