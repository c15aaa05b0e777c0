"""NAVSIM v2.2's comfort signals (pdm_comfort_metrics.py at refs/tags/v2.2), shared by HC and EC. Pure numpy.

Every signal is a function of time along the last axis of (..., n) arrays sampled uniformly; the Savitzky-Golay
filter is metrics.comfort.savgol_filter (scipy's mode="interp"). v2.2's windows differ from v1.1's because v2.2
no longer passes `window_length=n_time` to any extractor, so the defaults apply:
- acceleration: savgol(window min(8, n), poly 2), rounded to 8 decimals (`_extract_ego_acceleration`);
- jerk: the rounded acceleration differentiated by savgol(window min(15, n), poly 2, deriv 1), rounded
  (`_extract_ego_jerk`);
- yaw derivatives: the phase-unwrapped heading differentiated by savgol(window min(5, n)), rounded
  (`_extract_ego_yaw_rate`: its own `window_length` argument is never passed on, `_approximate_derivatives`'
  default 5 applies);
- the savgol `delta` is the mean step of the time stamps (`_approximate_derivatives`: dx = mean(diff(x))).

Longitudinal / lateral accelerations are "centre-shifted" (`state_array_to_center_state_array` with
`get_acceleration_shifted`); the acceleration magnitude (jerk check, EC) uses the rear-axle values unshifted.
"""

from __future__ import annotations

import numpy as np

from goalflow_core.geometry import EGO_REAR_AXLE_TO_CENTER, EGO_WHEEL_BASE
from goalflow_core.metrics.comfort import phase_unwrap, savgol_filter

DECIMALS = 8  # every extracted signal is rounded to 8 decimals
ACCELERATION_WINDOW = 8
JERK_WINDOW = 15
YAW_WINDOW = 5
POLY_ORDER = 2


def derivative_delta(times_s: np.ndarray) -> float:
    """The savgol `delta` NAVSIM uses for times (n,) s: mean(diff(times)); raises unless strictly increasing."""
    steps = np.diff(np.asarray(times_s, dtype=np.float64))
    if not (steps > 0).all():
        raise ValueError("time stamps must increase strictly")
    return float(steps.mean())


def uniform_times(n: int, interval_s: float) -> np.ndarray:
    """(n,) times 0, interval, ... as NAVSIM builds them for comfort (np.arange(n) as float64 * interval)."""
    return np.arange(0, n).astype(np.float64) * interval_s


def smoothed_acceleration(values: np.ndarray, window: int = ACCELERATION_WINDOW) -> np.ndarray:
    """Acceleration values (..., n) smoothed by savgol(window min(window, n), poly 2), rounded to 8 decimals."""
    values = np.asarray(values, dtype=np.float64)
    return np.round(savgol_filter(values, min(window, values.shape[-1]), POLY_ORDER), DECIMALS)


def approximate_derivative(values: np.ndarray, times_s: np.ndarray, window: int, poly_order: int = POLY_ORDER,
                           deriv: int = 1) -> np.ndarray:
    """The deriv-th time derivative (..., n) of values (..., n) by savgol(window min(window, n)), not rounded
    (`_approximate_derivatives`); `times_s` (n,) only gives the step (their mean difference)."""
    values = np.asarray(values, dtype=np.float64)
    window = min(window, len(times_s))
    if not poly_order < window:
        raise ValueError(f"polynomial order {poly_order} must be below the window {window}")
    return savgol_filter(values, window, poly_order, deriv=deriv, delta=derivative_delta(times_s))


def jerk(acceleration_values: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """Jerk (..., n) m/s^3 of raw acceleration values (..., n) m/s^2: smoothed (window 8), rounded, then
    differentiated (window 15, poly 2), rounded (`_extract_ego_jerk`)."""
    smooth = smoothed_acceleration(acceleration_values)
    return np.round(approximate_derivative(smooth, times_s, JERK_WINDOW), DECIMALS)


def yaw_derivative(headings: np.ndarray, times_s: np.ndarray, deriv: int = 1, poly_order: int = POLY_ORDER
                   ) -> np.ndarray:
    """d^deriv/dt^deriv (..., n) of the unwrapped headings (..., n) rad by savgol(window 5), rounded.

    HC uses (deriv 1, poly 2) for the yaw rate and (deriv 2, poly 3) for the yaw acceleration; EC's yaw
    acceleration uses (deriv 2, poly 2) (`extract_features` leaves poly_order at its default)."""
    unwrapped = phase_unwrap(headings)
    return np.round(approximate_derivative(unwrapped, times_s, YAW_WINDOW, poly_order, deriv), DECIMALS)


def centre_acceleration(acceleration: np.ndarray, yaw_rate: np.ndarray, yaw_acceleration: np.ndarray,
                        rear_axle_to_center: float = EGO_REAR_AXLE_TO_CENTER) -> np.ndarray:
    """The "centre" acceleration (..., 2) NAVSIM's comfort reads, from rear-axle body-frame accelerations (..., 2)
    (longitudinal, lateral) m/s^2, yaw rate (...) rad/s and yaw acceleration (...) rad/s^2.

    `get_acceleration_shifted` with the displacement d = (rear_axle_to_center, 0): a + d * w^2 + d * dw/dt, added
    componentwise. So only the longitudinal component moves, by d (w^2 + dw/dt), and the lateral one is unchanged.
    (A rigid body's centre would get (-d w^2, d dw/dt); NAVSIM's formula is reproduced as it is.)
    """
    acceleration = np.asarray(acceleration, dtype=np.float64)
    yaw_rate = np.asarray(yaw_rate, dtype=np.float64)
    yaw_acceleration = np.asarray(yaw_acceleration, dtype=np.float64)
    displacement = np.array([rear_axle_to_center, 0.0])
    centripetal = displacement * yaw_rate[..., None] ** 2
    angular = displacement * yaw_acceleration[..., None]
    return acceleration + centripetal + angular


def bicycle_yaw_rates(speed: np.ndarray, steering_angle: np.ndarray, interval_s: float = 0.1,
                      wheel_base: float = EGO_WHEEL_BASE, initial_yaw_rate: float = 0.0,
                      initial_yaw_acceleration: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Yaw rate (M, T) rad/s and yaw acceleration (M, T) rad/s^2 of simulated states, as NAVSIM's
    BatchKinematicBicycleModel.propagate_state stores them.

    speed, steering_angle: (M, T) longitudinal speed m/s and (clipped) tire steering angle rad of the states
    (metrics.states.EgoStates.velocity[..., 0] and .steering_angle). State 0 is the logged ego state, which NAVSIM
    builds without yaw rate (ego_status_to_ego_state: 0 and 0); every later state has w_i = v_i tan(delta_i) / L
    and dw_i = (w_i - w_{i-1}) / interval.
    """
    speed = np.asarray(speed, dtype=np.float64)
    steering_angle = np.asarray(steering_angle, dtype=np.float64)
    yaw_rate = speed * np.tan(steering_angle) / wheel_base
    yaw_rate[..., 0] = initial_yaw_rate
    yaw_acceleration = np.empty_like(yaw_rate)
    yaw_acceleration[..., 0] = initial_yaw_acceleration
    yaw_acceleration[..., 1:] = (yaw_rate[..., 1:] - yaw_rate[..., :-1]) / interval_s
    return yaw_rate, yaw_acceleration
