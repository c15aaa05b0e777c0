"""NAVSIM v2.2 history comfort (HC) and its signals: hand-made states with known outcomes, and a literal
polynomial-fit reference for the v2.2 windows (8 / 15 / 5)."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.geometry import EGO_REAR_AXLE_TO_CENTER, EGO_WHEEL_BASE
from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES, comfort_checks
from goalflow_core.metrics.v2.history_comfort import (
    HistoryStates,
    comfort_signals_v2,
    history_comfort,
    history_comfort_checks,
    history_sample_times_us,
    interpolate_history,
    padded_comfort_inputs,
)
from goalflow_core.metrics.v2.signals import (
    bicycle_yaw_rates,
    centre_acceleration,
    derivative_delta,
    uniform_times,
)

T = 41
T0_US = 1_620_000_000_000_000  # a log timestamp (microseconds)


def literal_savgol(x: np.ndarray, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """scipy's savgol_filter(mode="interp") written out with np.polyfit, one window at a time: the first / last
    window // 2 samples from one fit over the first / last `window` samples; each interior sample i from the fit
    over samples i - half .. i + half (odd window) or i - half + 1 .. i + half (even window: evaluated half a sample
    right of i, as scipy's even-length convolution does)."""
    n = len(x)
    half = window // 2
    out = np.empty(n)
    offsets = np.arange(window, dtype=np.float64)

    def value(samples: np.ndarray, at: float) -> float:
        poly_fit = np.polyder(np.polyfit(offsets, samples, poly), deriv) if deriv else np.polyfit(offsets, samples,
                                                                                                    poly)
        return float(np.polyval(poly_fit, at)) / delta**deriv

    for i in range(half):
        out[i] = value(x[:window], i)
        out[n - half + i] = value(x[n - window:], window - half + i)
    even = window % 2 == 0
    for i in range(half, n - half):
        start = i - half + 1 if even else i - half
        out[i] = value(x[start: start + window], half - 0.5 if even else half)
    return out


def _states(m: int = 1, ax: float = 0.0, ay: float = 0.0, yaw_rate: float = 0.0, n: int = T
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Headings (m, n) turning at `yaw_rate`, constant accelerations (m, n, 2), zero yaw-rate fields."""
    t = uniform_times(n, 0.1)
    headings = np.tile(yaw_rate * t, (m, 1))
    acc = np.zeros((m, n, 2))
    acc[..., 0], acc[..., 1] = ax, ay
    return headings, acc, np.zeros((m, n)), np.zeros((m, n))


def _history(n: int = 14, ax: float = 0.0, heading: float = 0.0) -> HistoryStates:
    return HistoryStates(T0_US + np.arange(n, dtype=np.int64) * 100_000, np.full(n, heading),
                         np.tile([ax, 0.0], (n, 1)))


# --- the history's sample times and interpolation ---------------------------------------------------------------

@pytest.mark.parametrize(("span_us", "count"), [
    (1_500_000, 14),  # exactly 1.5 s: -1.5 .. -0.2 s
    (1_500_001, 15),  # jitter lengthens the span: up to -0.1 s - 1 us
    (1_499_999, 14),
    (1_549_000, 15),
    (1_400_001, 14),
    (1_400_000, 13),
])
def test_history_has_14_or_15_states_depending_on_the_span(span_us: int, count: int) -> None:
    times = history_sample_times_us(T0_US, T0_US + span_us)
    assert len(times) == count
    assert times[0] == T0_US and (np.diff(times) == 100_000).all()
    assert times[-1] < T0_US + span_us - 100_000  # the last sample before the current frame is dropped


def test_history_interpolates_linearly_between_frames() -> None:
    frames_us = T0_US + np.array([0, 500_000, 1_000_000, 1_500_000])
    acc = np.array([[0.0, 0.0], [1.0, 0.5], [3.0, -0.5], [3.0, 0.0]])
    history = interpolate_history(frames_us, np.zeros(4), acc)
    assert len(history) == 14
    np.testing.assert_allclose(history.acceleration[:, 0],
                               [0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.4, 1.8, 2.2, 2.6, 3.0, 3.0, 3.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(history.acceleration[5], [1.0, 0.5], atol=1e-12)  # on a knot
    np.testing.assert_allclose(history.acceleration[7], [1.8, 0.1], atol=1e-12)


def test_history_heading_is_unwrapped_then_wrapped_to_minus_pi_pi() -> None:
    frames_us = T0_US + np.array([0, 500_000, 1_000_000, 1_500_000])
    headings = np.array([3.0, np.pi - 0.01, -np.pi + 0.09, -3.0])  # crossing +-pi
    history = interpolate_history(frames_us, headings, np.zeros((4, 2)))
    assert ((history.headings >= -np.pi) & (history.headings < np.pi)).all()
    steps = np.angle(np.exp(1j * np.diff(history.headings)))
    assert np.abs(steps).max() < 0.05  # the interpolation went the short way across +-pi


def test_history_interpolation_rejects_unordered_frames() -> None:
    with pytest.raises(ValueError):
        interpolate_history(np.array([T0_US, T0_US]), np.zeros(2), np.zeros((2, 2)))


def test_padding_puts_the_history_first_with_zero_yaw_rates() -> None:
    headings, acc, yaw_rate, yaw_acc = _states(m=2, ax=1.0)
    yaw_rate[:] = 0.3
    history = _history(15, ax=-1.0)
    h, a, w, dw = padded_comfort_inputs(history, headings, acc, yaw_rate, yaw_acc)
    assert h.shape == (2, 56) and a.shape == (2, 56, 2) and w.shape == (2, 56)
    assert (a[:, :15, 0] == -1.0).all() and (a[:, 15:, 0] == 1.0).all()
    assert (w[:, :15] == 0.0).all() and (w[:, 15:] == 0.3).all()
    assert padded_comfort_inputs(None, headings, acc, yaw_rate, yaw_acc)[0].shape == (2, T)


# --- centre shift and bicycle yaw rates -------------------------------------------------------------------------

def test_centre_shift_adds_to_the_longitudinal_component_only() -> None:
    acc = np.array([[1.0, 2.0]])
    shifted = centre_acceleration(acc, np.array([0.5]), np.array([0.2]))
    np.testing.assert_allclose(shifted, [[1.0 + EGO_REAR_AXLE_TO_CENTER * (0.25 + 0.2), 2.0]], atol=1e-15)


def test_bicycle_yaw_rates_follow_the_propagated_states() -> None:
    speed = np.array([[5.0, 5.0, 6.0]])
    steering = np.array([[0.0, 0.1, 0.1]])
    w, dw = bicycle_yaw_rates(speed, steering)
    expected = np.array([0.0, 5.0 * np.tan(0.1) / EGO_WHEEL_BASE, 6.0 * np.tan(0.1) / EGO_WHEEL_BASE])
    np.testing.assert_allclose(w[0], expected, atol=1e-15)
    np.testing.assert_allclose(dw[0], [0.0, expected[1] / 0.1, (expected[2] - expected[1]) / 0.1], atol=1e-12)


def test_derivative_delta_is_the_mean_step_and_needs_increasing_times() -> None:
    assert derivative_delta(uniform_times(56, 0.1)) == pytest.approx(0.1, abs=1e-15)
    with pytest.raises(ValueError):
        derivative_delta(np.array([0.0, 0.1, 0.1]))


# --- the six signals against a literal reference -----------------------------------------------------------------

def test_signals_use_v2_windows_against_a_literal_polyfit_reference() -> None:
    rng = np.random.default_rng(7)
    n = 55
    t = uniform_times(n, 0.1)
    headings = np.cumsum(rng.normal(0.0, 0.02, n))[None]
    acc = np.stack([np.sin(t) + rng.normal(0, 0.2, n), 0.5 * np.cos(2 * t) + rng.normal(0, 0.2, n)], -1)[None]
    w = rng.normal(0.0, 0.2, (1, n))
    dw = rng.normal(0.0, 0.5, (1, n))
    signals = comfort_signals_v2(headings, acc, w, dw)

    lon = acc[0, :, 0] + EGO_REAR_AXLE_TO_CENTER * (w[0] ** 2 + dw[0])
    lat = acc[0, :, 1]
    magnitude = np.hypot(acc[0, :, 0], acc[0, :, 1])
    smooth_lon = np.round(literal_savgol(lon, 8, 2), 8)
    expected = {
        "lon_acceleration": smooth_lon,
        "lat_acceleration": np.round(literal_savgol(lat, 8, 2), 8),
        "jerk": np.round(literal_savgol(np.round(literal_savgol(magnitude, 8, 2), 8), 15, 2, 1, 0.1), 8),
        "lon_jerk": np.round(literal_savgol(smooth_lon, 15, 2, 1, 0.1), 8),
        "yaw_acceleration": np.round(literal_savgol(headings[0], 5, 3, 2, 0.1), 8),
        "yaw_rate": np.round(literal_savgol(headings[0], 5, 2, 1, 0.1), 8),
    }
    for name in COMFORT_CHECK_NAMES:
        np.testing.assert_allclose(signals[name][0], expected[name], atol=2e-8, err_msg=name)


# --- HC outcomes --------------------------------------------------------------------------------------------------

def test_steady_driving_with_a_steady_past_is_comfortable() -> None:
    headings, acc, w, dw = _states(m=3, ax=0.5, yaw_rate=0.1)
    history = _history(14, ax=0.5)
    passed, first = history_comfort_checks(history, headings, acc, w, dw)
    assert passed.all() and (first == -1).all()
    assert history_comfort(history, headings, acc, w, dw).tolist() == [1.0, 1.0, 1.0]


def test_without_a_past_trajectory_hc_is_one() -> None:
    headings, acc, w, dw = _states(m=2, ax=-9.0)  # far out of bounds: never checked
    assert history_comfort(None, headings, acc, w, dw).tolist() == [1.0, 1.0]


@pytest.mark.parametrize(("ax", "ok"), [(2.40, False), (2.3999, True), (-4.05, False), (-4.0499, True)])
def test_longitudinal_acceleration_bound_is_strict(ax: float, ok: bool) -> None:
    headings, acc, w, dw = _states(ax=ax)
    passed, _ = history_comfort_checks(_history(14, ax=ax), headings, acc, w, dw)
    assert bool(passed[0, COMFORT_CHECK_NAMES.index("lon_acceleration")]) is ok


def test_a_braking_past_makes_a_steady_plan_uncomfortable() -> None:
    # -2.6 m/s^2 for 1.4 s, then +1.9: each (and its smoothing overshoot) inside the bounds, the jump a
    # longitudinal jerk of ~4.5 m/s^3 > 4.13.
    headings, acc, w, dw = _states(ax=1.9)
    assert history_comfort(None, headings, acc, w, dw).tolist() == [1.0]
    assert comfort_checks(acc, headings, 0.1)[0].all()  # v1.1's comfort on the 41 states alone passes too
    passed, first = history_comfort_checks(_history(14, ax=-2.6), headings, acc, w, dw)
    failing = {name for name, ok in zip(COMFORT_CHECK_NAMES, passed[0], strict=True) if not ok}
    assert failing == {"lon_jerk"}
    step = first[0, COMFORT_CHECK_NAMES.index("lon_jerk")]
    assert 7 <= step <= 21  # around the junction between history (steps 0..13) and simulation (14..)


def test_the_centre_shift_can_push_the_longitudinal_acceleration_over_its_bound() -> None:
    headings, acc, w, dw = _states(ax=2.2)
    history = _history(14, ax=2.2)
    assert history_comfort(history, headings, acc, w, dw).tolist() == [1.0]
    w[:, 1:] = 0.5  # the bicycle states' yaw rate field: 2.2 + 1.461 * 0.25 = 2.565 > 2.40
    passed, _ = history_comfort_checks(history, headings, acc, w, dw)
    assert not passed[0, COMFORT_CHECK_NAMES.index("lon_acceleration")]
    assert passed[0, COMFORT_CHECK_NAMES.index("lat_acceleration")]


def test_a_short_braking_spike_fails_v2_but_not_v1_smoothing() -> None:
    # v1.1 smooths accelerations over all 41 states, v2.2 over 8: a 0.5 s spike of -6 m/s^2 survives only in v2.2.
    headings, acc, w, dw = _states()
    acc[0, 20:25, 0] = -6.0
    v1_passed, _ = comfort_checks(acc, headings, 0.1)
    assert v1_passed[0, COMFORT_CHECK_NAMES.index("lon_acceleration")]
    passed, _ = history_comfort_checks(_history(14), headings, acc, w, dw)
    assert not passed[0, COMFORT_CHECK_NAMES.index("lon_acceleration")]


def test_yaw_rate_bound_over_the_padded_headings() -> None:
    for rate, ok in ((0.9, True), (1.0, False)):
        headings, acc, w, dw = _states(yaw_rate=rate)
        history = _history(14)
        history = HistoryStates(history.times_us, rate * (np.arange(14) - 14) * 0.1, history.acceleration)
        passed, _ = history_comfort_checks(history, headings, acc, w, dw)
        assert bool(passed[0, COMFORT_CHECK_NAMES.index("yaw_rate")]) is ok


def test_a_fifteenth_history_state_lengthens_the_padded_array() -> None:
    headings, acc, w, dw = _states()
    frames = np.array([0, 500_000, 1_000_000, 1_500_000])
    short = interpolate_history(T0_US + frames, np.zeros(4), np.zeros((4, 2)))
    long = interpolate_history(T0_US + frames + np.array([0, 0, 0, 7]), np.zeros(4), np.zeros((4, 2)))
    assert len(short) == 14 and len(long) == 15
    assert padded_comfort_inputs(long, headings, acc, w, dw)[0].shape == (1, 56)


def test_hc_on_simulated_states_of_a_gentle_plan() -> None:
    from goalflow_core.metrics.states import simulate_lqr_bicycle

    t = np.arange(1, 9) * 0.5
    cruise = np.stack([8.0 * t, np.zeros(8), np.zeros(8)], axis=-1)
    turn = np.stack([8.0 * t, 0.05 * t**2, 0.025 * t], axis=-1)
    states = simulate_lqr_bicycle(np.stack([cruise, turn]), np.array([8.0, 0.0]), np.zeros(2))
    w, dw = bicycle_yaw_rates(states.velocity[..., 0], states.steering_angle)
    assert (w[:, 0] == 0.0).all() and np.abs(w[1]).max() > 0.0
    history = interpolate_history(T0_US + np.array([0, 500_000, 1_000_000, 1_500_000]), np.zeros(4),
                                  np.zeros((4, 2)))
    hc = history_comfort(history, states.poses[..., 2], states.acceleration, w, dw)
    assert hc.tolist() == [1.0, 1.0]
