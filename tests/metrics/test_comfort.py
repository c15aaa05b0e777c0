"""Savitzky-Golay coefficients and filtering in numpy, and NAVSIM's comfort checks."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.metrics.comfort import (
    COMFORT_CHECK_NAMES,
    comfort_checks,
    phase_unwrap,
    savgol_coeffs,
    savgol_filter,
)


def test_savgol_smoothing_coefficients_match_the_closed_form() -> None:
    # Quadratic/cubic smoothing over 5 points: (-3, 12, 17, 12, -3) / 35 (Savitzky & Golay 1964, table I).
    np.testing.assert_allclose(savgol_coeffs(5, 2), np.array([-3, 12, 17, 12, -3]) / 35, atol=1e-14)
    np.testing.assert_allclose(savgol_coeffs(5, 3), np.array([-3, 12, 17, 12, -3]) / 35, atol=1e-14)
    # 7 points: (-2, 3, 6, 7, 6, 3, -2) / 21.
    np.testing.assert_allclose(savgol_coeffs(7, 2), np.array([-2, 3, 6, 7, 6, 3, -2]) / 21, atol=1e-14)


def test_savgol_derivative_coefficients_match_the_closed_form() -> None:
    # First derivative, poly 2, 5 points: sum_k k x_k / 10 / delta; convolution order reverses it.
    np.testing.assert_allclose(savgol_coeffs(5, 2, deriv=1, delta=0.1), np.array([2, 1, 0, -1, -2]) / 10 / 0.1,
                               atol=1e-12)
    # Second derivative, poly 3, 5 points: (2, -1, -2, -1, 2) / 7 / delta^2 (symmetric).
    np.testing.assert_allclose(savgol_coeffs(5, 3, deriv=2, delta=0.1), np.array([2, -1, -2, -1, 2]) / 7 / 0.01,
                               atol=1e-9)


def test_savgol_filter_reproduces_polynomials_and_their_derivatives() -> None:
    t = np.arange(41) * 0.1
    signal = 1.0 + 2.0 * t - 0.7 * t**2
    np.testing.assert_allclose(savgol_filter(signal, 41, 2), signal, atol=1e-10)
    np.testing.assert_allclose(savgol_filter(signal, 41, 2, deriv=1, delta=0.1), 2.0 - 1.4 * t, atol=1e-9)
    cubic = t**3
    np.testing.assert_allclose(savgol_filter(cubic, 5, 3, deriv=2, delta=0.1), 6 * t, atol=1e-8)


def test_even_window_shifts_the_interior_half_a_sample_like_scipy() -> None:
    # scipy's convolution with an even kernel evaluates the interior fit half a sample late; the edges
    # (first and last window//2 samples) come from the end fits and are exact. NAVSIM's jerk smoothing uses 8.
    out = savgol_filter(np.arange(12.0), 8, 2)
    np.testing.assert_allclose(out, [0, 1, 2, 3, 4.5, 5.5, 6.5, 7.5, 8, 9, 10, 11], atol=1e-12)


def test_phase_unwrap_removes_two_pi_jumps() -> None:
    wrapped = np.array([[3.0, -3.1, -2.9, 3.1]])
    np.testing.assert_allclose(phase_unwrap(wrapped), [[3.0, 2 * np.pi - 3.1, 2 * np.pi - 2.9, 3.1]])


def _constant_motion(n: int = 41) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((1, n, 2)), np.zeros((1, n))


def test_constant_motion_is_comfortable() -> None:
    acc, heading = _constant_motion()
    passed, first = comfort_checks(acc, heading, 0.1)
    assert passed.tolist() == [[True] * 6]
    assert first.tolist() == [[-1] * 6]


@pytest.mark.parametrize(
    ("name", "acc_x", "yaw_rate", "failing"),
    [
        ("hard braking", -5.0, 0.0, {"lon_acceleration"}),
        ("gentle braking", -3.0, 0.0, set()),
        ("fast turn", 0.0, 1.0, {"yaw_rate"}),
        ("gentle turn", 0.0, 0.5, set()),
    ],
)
def test_single_bound_violations(name: str, acc_x: float, yaw_rate: float, failing: set[str]) -> None:
    t = np.arange(41) * 0.1
    acc = np.zeros((1, 41, 2))
    acc[0, :, 0] = acc_x
    heading = (yaw_rate * t)[None]
    passed, _ = comfort_checks(acc, heading, 0.1)
    assert {n for n, ok in zip(COMFORT_CHECK_NAMES, passed[0], strict=True) if not ok} == failing, name
