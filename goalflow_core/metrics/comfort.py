"""Savitzky-Golay filtering in numpy and NAVSIM's six comfort checks. Pure functions, no I/O.

`savgol_filter` reproduces `scipy.signal.savgol_filter(x, window, polyorder, deriv, delta, mode="interp")`:
interior samples are a least-squares polynomial fit over a window around each sample (for an even window the
fit is evaluated half a sample to the right, as scipy's even-length convolution does), and the first / last
`window // 2` samples come from one polynomial fitted to the first / last `window` samples.

Comfort follows NAVSIM's `pdm_comfort_metrics.ego_is_comfortable` with the windows its code actually uses
(they differ from its docstrings because some `window_length` arguments are never passed on), for n = 41 states:
- lon / lat acceleration: savgol(a_x / a_y, window min(n, n) = 41, poly 2), bounds (-4.05, 2.40) / |.| < 4.89;
- jerk magnitude / lon jerk: a = savgol(|a| / a_x, window 8, poly 2), then d/dt by savgol(window 41, poly 2,
  deriv 1), bounds |.| < 8.37 / |.| < 4.13;
- yaw acceleration: savgol(unwrapped heading, window 5, poly 3, deriv 2), |.| < 1.93;
- yaw rate: savgol(unwrapped heading, window 5, poly 2, deriv 1), |.| < 0.95.
Every filtered signal is rounded to 8 decimals before the strict bound test, as NAVSIM does.
"""

from __future__ import annotations

import functools
from math import factorial

import numpy as np

from goalflow_core.metrics.rowwise import rowwise_matvec

COMFORT_CHECK_NAMES: tuple[str, ...] = ("lon_acceleration", "lat_acceleration", "jerk", "lon_jerk",
                                        "yaw_acceleration", "yaw_rate")
MIN_LON_ACCEL = -4.05
MAX_LON_ACCEL = 2.40
MAX_ABS_LAT_ACCEL = 4.89
MAX_ABS_JERK = 8.37
MAX_ABS_LON_JERK = 4.13
MAX_ABS_YAW_ACCEL = 1.93
MAX_ABS_YAW_RATE = 0.95
_DECIMALS = 8


def savgol_coeffs(window_length: int, polyorder: int, deriv: int = 0, delta: float = 1.0,
                  pos: float | None = None) -> np.ndarray:
    """Filter coefficients (window_length,) in convolution order, like `scipy.signal.savgol_coeffs(use="conv")`.

    The value at the window position `pos` (default: the centre, `window // 2 - 0.5` for an even window) of the
    `deriv`-th derivative of the least-squares polynomial of degree `polyorder` through the window is
    `coeffs[::-1] @ window_samples`.
    """
    if polyorder >= window_length:
        raise ValueError(f"polyorder {polyorder} must be less than window_length {window_length}")
    half, rem = divmod(window_length, 2)
    if pos is None:
        pos = half - 0.5 if rem == 0 else float(half)
    return _fit_weights(window_length, polyorder, deriv, delta, pos)[::-1].copy()


def _fit_weights(window_length: int, polyorder: int, deriv: int, delta: float, pos: float) -> np.ndarray:
    """Weights w (window_length,) with w @ samples = d^deriv/dt^deriv of the LS polynomial at offset `pos`."""
    return _fit_weights_at(window_length, polyorder, deriv, delta, np.array([0.0]), pos)[0]


def _fit_weights_at(window_length: int, polyorder: int, deriv: int, delta: float, positions: np.ndarray,
                    origin: float = 0.0) -> np.ndarray:
    """Weights (len(positions), window_length): the deriv-th derivative of the LS polynomial through the window
    (sample j at offset j - origin), evaluated at each offset in `positions`."""
    positions = np.asarray(positions, dtype=np.float64)
    if deriv > polyorder:
        return np.zeros((len(positions), window_length))
    offsets = np.arange(window_length, dtype=np.float64) - origin
    powers = np.arange(polyorder + 1)
    fit = np.linalg.pinv(offsets[:, None] ** powers[None, :])  # (P+1, W): samples -> polynomial coefficients
    # d^deriv/dt^deriv of sum_k c_k t^k at t = p is sum_{k >= deriv} c_k k!/(k-deriv)! p^(k-deriv).
    factor = np.array([factorial(k) / factorial(k - deriv) if k >= deriv else 0.0 for k in powers])
    exponent = np.clip(powers - deriv, 0, None)
    dvec = factor[None, :] * positions[:, None] ** exponent[None, :]
    return dvec @ fit / delta**deriv


@functools.lru_cache(maxsize=32)
def savgol_matrix(n: int, window_length: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """(n, n) matrix S with savgol_filter(x) = S @ x for signals of length n (scipy's mode="interp"); cached and
    read-only, as every scoring call asks for the same few."""
    window_length = int(window_length)
    if window_length > n:
        raise ValueError(f"window_length {window_length} exceeds the signal length {n}")
    if polyorder >= window_length:
        raise ValueError(f"polyorder {polyorder} must be less than window_length {window_length}")
    half = window_length // 2
    matrix = np.zeros((n, n), dtype=np.float64)
    # Edges: one polynomial through the first (last) `window_length` samples, evaluated at each edge sample.
    edge = _fit_weights_at(window_length, polyorder, deriv, delta,
                           np.concatenate([np.arange(half), np.arange(window_length - half, window_length)]))
    matrix[:half, :window_length] = edge[:half]
    matrix[n - half:, n - window_length:] = edge[half:]
    # Interior: scipy convolves with the window centred at `half` (even windows: samples i-half+1 .. i+half,
    # evaluated half a sample right of i).
    even = window_length % 2 == 0
    interior = _fit_weights_at(window_length, polyorder, deriv, delta,
                               np.array([half - 0.5 if even else float(half)]))[0]
    first = half - 1 if even else half
    for i in range(half, n - half):
        matrix[i, i - first: i - first + window_length] = interior
    matrix.setflags(write=False)
    return matrix


def savgol_filter(x: np.ndarray, window_length: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky-Golay filter of `x` (..., n) along the last axis; scipy's default mode="interp".

    Row by row (metrics.rowwise), not a BLAS product: each row's result is then the same whatever batch it is
    filtered in (a trajectory's comfort must not depend on what else is scored), and OpenBLAS's threads, which cost
    ~8 ms per product above ~256 x 41 x 41 on a busy 2-core machine, are not woken.
    """
    x = np.asarray(x, dtype=np.float64)
    return rowwise_matvec(savgol_matrix(x.shape[-1], window_length, polyorder, deriv, delta), x)


def phase_unwrap(headings: np.ndarray) -> np.ndarray:
    """Headings (..., n) made continuous along the last axis (NAVSIM's `_phase_unwrap`)."""
    headings = np.asarray(headings, dtype=np.float64)
    adjustments = np.zeros_like(headings)
    adjustments[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / (2 * np.pi)), axis=-1)
    return headings - 2 * np.pi * adjustments


def comfort_signals(acceleration: np.ndarray, headings: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The six filtered signals (M, n) NAVSIM bounds, from body-frame accelerations (M, n, 2) and headings (M, n)."""
    n = headings.shape[-1]
    acc_window = min(8, n)
    jerk_window = n  # NAVSIM passes window_length=n_time to the jerk derivative (its default 15 never applies)
    acc_x = acceleration[..., 0]
    acc_mag = np.hypot(acceleration[..., 0], acceleration[..., 1])
    smooth_x = np.round(savgol_filter(acc_x, acc_window, 2), _DECIMALS)
    smooth_mag = np.round(savgol_filter(acc_mag, acc_window, 2), _DECIMALS)
    unwrapped = phase_unwrap(headings)
    yaw_window = min(5, n)
    return {
        "lon_acceleration": np.round(savgol_filter(acc_x, n, 2), _DECIMALS),
        "lat_acceleration": np.round(savgol_filter(acceleration[..., 1], n, 2), _DECIMALS),
        "jerk": np.round(savgol_filter(smooth_mag, jerk_window, 2, deriv=1, delta=dt), _DECIMALS),
        "lon_jerk": np.round(savgol_filter(smooth_x, jerk_window, 2, deriv=1, delta=dt), _DECIMALS),
        "yaw_acceleration": np.round(savgol_filter(unwrapped, yaw_window, 3, deriv=2, delta=dt), _DECIMALS),
        "yaw_rate": np.round(savgol_filter(unwrapped, yaw_window, 2, deriv=1, delta=dt), _DECIMALS),
    }


COMFORT_BOUNDS: dict[str, tuple[float, float]] = {  # nuPlan's six bounds, (low, high) exclusive
    "lon_acceleration": (MIN_LON_ACCEL, MAX_LON_ACCEL),
    "lat_acceleration": (-MAX_ABS_LAT_ACCEL, MAX_ABS_LAT_ACCEL),
    "jerk": (-MAX_ABS_JERK, MAX_ABS_JERK),
    "lon_jerk": (-MAX_ABS_LON_JERK, MAX_ABS_LON_JERK),
    "yaw_acceleration": (-MAX_ABS_YAW_ACCEL, MAX_ABS_YAW_ACCEL),
    "yaw_rate": (-MAX_ABS_YAW_RATE, MAX_ABS_YAW_RATE),
}


def bound_checks(signals: dict[str, np.ndarray], bounds: dict[str, tuple[float, float]] = COMFORT_BOUNDS
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Pass flags (M, 6) in COMFORT_CHECK_NAMES order (low < signal < high at every step) and the first failing
    step (M, 6) along the signals' time axis, -1 where the check passes."""
    first = next(iter(signals.values()))
    passed = np.zeros((first.shape[0], len(COMFORT_CHECK_NAMES)), dtype=bool)
    first_step = np.full(passed.shape, -1, dtype=np.int64)
    for k, name in enumerate(COMFORT_CHECK_NAMES):
        low, high = bounds[name]
        inside = (signals[name] > low) & (signals[name] < high)
        passed[:, k] = inside.all(axis=-1)
        first_step[:, k] = np.where(passed[:, k], -1, np.argmin(inside, axis=-1))
    return passed, first_step


def comfort_checks(acceleration: np.ndarray, headings: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-check pass flags (M, 6) in COMFORT_CHECK_NAMES order, and the first violating step (M, 6), -1 if none."""
    return bound_checks(comfort_signals(acceleration, headings, dt))
