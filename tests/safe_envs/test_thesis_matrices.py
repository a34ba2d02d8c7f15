"""The plant models against the thesis's printed matrices and gains (acceptance 1 and 2)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from safe_envs.furuta import furuta_model
from safe_envs.model import zoh
from safe_envs.reaction_wheel import reaction_wheel_model
from tests.printed import assert_close_to_printed, assert_printed_digits

A_610 = [["0", "1", "0"], ["66.7479", "0", "1.0774"], ["-66.7479", "0", "-5.8606"]]
B_610 = [["0"], ["-70.4050"], ["382.9616"]]
G_617 = [["1.013", "0.02009", "0.0002078"], ["1.327", "1.013", "0.02043"], ["-1.265", "-0.01287", "0.8893"]]
H_617 = [["-0.01358"], ["-1.335"], ["7.233"]]
A_637 = [
    ["0", "0", "1", "0"],
    ["0", "0", "0", "1"],
    ["0", "-19.8123", "-0.1446", "0.0003"],
    ["0", "101.2361", "0.22", "-0.0015"],
]
B_637 = [["0"], ["0"], ["18.8571"], ["-28.6956"]]


def _lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def _dlqr(G: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    P = scipy.linalg.solve_discrete_are(G, H, Q, R)
    return np.linalg.solve(R + H.T @ P @ H, H.T @ P @ G)


@pytest.fixture(scope="module")
def rwp_linear() -> tuple[np.ndarray, np.ndarray]:
    return reaction_wheel_model().linearize(np.zeros(3), np.zeros(1))


def test_reaction_wheel_linearization_matches_6_10(rwp_linear: tuple[np.ndarray, np.ndarray]) -> None:
    A, B = rwp_linear
    assert_close_to_printed(A, A_610, rel=1e-3)
    assert_close_to_printed(B, B_610, rel=1e-3)


def test_reaction_wheel_zoh_matches_6_17(rwp_linear: tuple[np.ndarray, np.ndarray]) -> None:
    G, H = zoh(*rwp_linear, 0.02)
    assert_close_to_printed(G, G_617, rel=1e-3)
    assert_close_to_printed(H, H_617, rel=1e-3)


def test_zoh_of_printed_6_10_gives_printed_6_17_digit_for_digit() -> None:
    # (6.17) was computed from (6.10) as printed; our discretization reproduces every digit.
    A = np.array([[float(s) for s in r] for r in A_610])
    B = np.array([[float(s) for s in r] for r in B_610])
    G, H = zoh(A, B, 0.02)
    assert_printed_digits(G, G_617)
    assert_printed_digits(H, H_617)


def test_model_discretize_is_zoh_of_linearization(rwp_linear: tuple[np.ndarray, np.ndarray]) -> None:
    G, H = reaction_wheel_model().discretize(0.02)
    G2, H2 = zoh(*rwp_linear, 0.02)
    np.testing.assert_allclose(G, G2, rtol=1e-12)
    np.testing.assert_allclose(H, H2, rtol=1e-12)
    # ZOH is exact for a linear system: compare with a fine integration of x' = A x + B u
    A, B = rwp_linear
    x = np.array([0.01, -0.02, 3.0])
    u = 0.3
    xs = x.copy()
    h = 0.02 / 2000
    for _ in range(2000):
        k1 = A @ xs + B[:, 0] * u
        k2 = A @ (xs + h / 2 * k1) + B[:, 0] * u
        k3 = A @ (xs + h / 2 * k2) + B[:, 0] * u
        k4 = A @ (xs + h * k3) + B[:, 0] * u
        xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(G @ x + H[:, 0] * u, xs, rtol=1e-9, atol=1e-12)


def test_furuta_linearization_matches_6_37() -> None:
    A, B = furuta_model().linearize(np.zeros(4), np.zeros(1))
    assert_close_to_printed(A, A_637, rel=1e-3)
    assert_close_to_printed(B, B_637, rel=1e-3)


def test_dlqr_from_6_18_gives_6_19(rwp_linear: tuple[np.ndarray, np.ndarray]) -> None:
    G, H = zoh(*rwp_linear, 0.02)
    K = _dlqr(G, H, np.diag([0.0057, 0.0040, 0.0001]), np.array([[0.28]]))
    np.testing.assert_allclose(K[0], [-3.3908, -0.4475, -0.0351], rtol=1e-3)


def test_lqr_from_6_11_gives_first_two_entries_of_6_12(rwp_linear: tuple[np.ndarray, np.ndarray]) -> None:
    K = _lqr(*rwp_linear, np.diag([4.5837, 3.2058, 0.0071]), np.array([[30.0]]))
    np.testing.assert_allclose(K[0, :2], [-3.906, -0.599], rtol=1e-3)
    # the printed third entry (-0.0569) does not follow from (6.11): a known misprint
    assert abs(K[0, 2] - (-0.0370)) < 5e-4


def test_lqr_from_6_38_gives_6_39() -> None:
    A, B = furuta_model().linearize(np.zeros(4), np.zeros(1))
    K = _lqr(A, B, np.diag([32.8281, 131.3123, 1.3131, 8.2070]), np.array([[1000.0]]))
    np.testing.assert_allclose(K[0], [-0.1812, -8.8716, -0.2146, -0.9226], rtol=1e-3)


def test_acc_application1_zoh_gives_6_60() -> None:
    from safe_envs.cruise_delay import throttle_model

    G, H = throttle_model().discretize(0.5)
    assert_printed_digits(G[0, 0], [["0.903"]])
    assert_printed_digits(H[0, 0], [["0.085"]])
