"""History comfort (HC), NAVSIM v2.2's replacement of v1.1's comfort. Pure numpy, no I/O.

NAVSIM (refs/tags/v2.2) pads the 41 simulated states with the logged past before the six nuPlan comfort checks
(pdm_scorer.PDMScorer._calculate_history_comfort):
1. the metric cache keeps `InterpolatedTrajectory(scenario.get_ego_past_trajectory(0, 1.5))`: the ego states of
   the history frames -3, -2, -1, 0 (NavSimScenario samples past iterations at 0.5 s; all four navtest history
   frames), each built by ego_status_to_ego_state: logged rear-axle pose, velocity and acceleration, steering 0,
   yaw rate 0, yaw acceleration 0;
2. the scorer samples it at `np.arange(start_us, end_us, 100_000)[:-1]` (start / end: the first / current frame's
   timestamp in microseconds): 0.1-s steps from the first frame strictly before the current one, the last of them
   dropped. With end - start = 1.5 s exactly that is 14 states (-1.5 .. -0.2 s); when the log's jitter makes the
   span a little longer, 15 (up to -0.1 s + jitter); a little shorter than 1.4 s gives 13. The current state
   itself never belongs to the history (it is state 0 of the simulation);
3. nuPlan's InterpolatedTrajectory interpolates linearly (scipy interp1d: slope * (t - t_lo) + y_lo with t_lo the
   knot left of t, the first interval's for t = t_0) the time, x, y, velocity, acceleration and steering, and the
   heading after np.unwrap, wrapped back to [-pi, pi); the interpolated states again carry yaw rate 0;
4. the history states and the simulated states are concatenated (H + 41) and timed as if uniformly 0.1 s apart
   (np.arange(H + 41) * 0.1), and `ego_is_comfortable` checks them with v2.2's windows (metrics.v2.signals):
   - lon / lat acceleration: the centre-shifted longitudinal / lateral acceleration, savgol(8, poly 2),
     bounds (-4.05, 2.40) / |.| < 4.89;
   - jerk: |rear-axle acceleration| (not shifted) smoothed (8), differentiated (15), |.| < 8.37;
   - lon jerk: the centre-shifted longitudinal acceleration smoothed (8), differentiated (15), |.| < 4.13;
   - yaw acceleration: savgol(5, poly 3, deriv 2) of the unwrapped heading, |.| < 1.93;
   - yaw rate: savgol(5, poly 2, deriv 1), |.| < 0.95;
   every bound strict, every signal rounded to 8 decimals. HC = 1 when all six hold, else 0; 1 without a past
   trajectory (the human-filter run passes none).

Frames: headings may be in any fixed frame (global, or the current ego frame): only their differences matter.
Accelerations are (longitudinal, lateral) in each state's own body frame at the rear axle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from goalflow_core.metrics.comfort import COMFORT_BOUNDS, COMFORT_CHECK_NAMES, bound_checks
from goalflow_core.metrics.v2.signals import (
    centre_acceleration,
    jerk,
    smoothed_acceleration,
    uniform_times,
    yaw_derivative,
)

HISTORY_STEP_US = 100_000  # the scorer's resampling step (int(0.1 * 1e6))
HISTORY_BOUNDS = COMFORT_BOUNDS  # v2.2 keeps nuPlan's six bounds


@dataclass(frozen=True)
class HistoryStates:
    """The logged past as HC pads it: H states 0.1 s apart, ending before the current frame.

    Attributes:
        times_us: (H,) int64 timestamps (microseconds, the log's clock).
        headings: (H,) float64 rear-axle headings rad, wrapped to [-pi, pi), in the frame of the input headings.
        acceleration: (H, 2) float64 rear-axle (longitudinal, lateral) m/s^2 in each state's body frame.
    Yaw rate, yaw acceleration and steering of these states are 0 (nuPlan's from_split_state sets none).
    """

    times_us: np.ndarray
    headings: np.ndarray
    acceleration: np.ndarray

    def __len__(self) -> int:
        return int(self.times_us.shape[0])


def history_sample_times_us(start_us: int, end_us: int, step_us: int = HISTORY_STEP_US) -> np.ndarray:
    """(H,) int64 sample times of the past trajectory spanning [start_us, end_us]: every `step_us` from start,
    strictly before end, without the last one (H = ceil((end - start) / step) - 1)."""
    times = np.arange(int(start_us), int(end_us), int(step_us), dtype=np.int64)
    return np.clip(times, int(start_us), int(end_us))[:-1]


def _interp_linear(knots_us: np.ndarray, values: np.ndarray, times_us: np.ndarray) -> np.ndarray:
    """scipy interp1d(kind="linear") of values (F, ...) at knots (F,) evaluated at times (H,) -> (H, ...): the
    interval is the one searchsorted(side="left") ends, clipped to [1, F-1]; y = slope * (t - t_lo) + y_lo."""
    knots = knots_us.astype(np.float64)
    times = times_us.astype(np.float64)
    hi = np.clip(np.searchsorted(knots, times, side="left"), 1, len(knots) - 1)
    lo = hi - 1
    shape = (-1,) + (1,) * (values.ndim - 1)
    slope = (values[hi] - values[lo]) / (knots[hi] - knots[lo]).reshape(shape)
    return slope * (times - knots[lo]).reshape(shape) + values[lo]


def _principal_value(angle: np.ndarray) -> np.ndarray:
    """nuPlan's principal_value: angles wrapped to [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def interpolate_history(frame_times_us: np.ndarray, frame_headings: np.ndarray, frame_accelerations: np.ndarray,
                        step_us: int = HISTORY_STEP_US) -> HistoryStates:
    """The HC history from the logged frames (NAVSIM: history frames -3 .. 0, the last being the current one).

    frame_times_us: (F,) int timestamps, increasing; frame_headings: (F,) rear-axle headings rad (any fixed frame);
    frame_accelerations: (F, 2) logged rear-axle (longitudinal, lateral) m/s^2 (EgoStatus.ego_acceleration).
    """
    knots = np.asarray(frame_times_us, dtype=np.int64)
    if knots.ndim != 1 or len(knots) < 2 or not (np.diff(knots) > 0).all():
        raise ValueError("the past trajectory needs at least two frames with increasing timestamps")
    headings = np.asarray(frame_headings, dtype=np.float64)
    accelerations = np.asarray(frame_accelerations, dtype=np.float64)
    if headings.shape != knots.shape or accelerations.shape != knots.shape + (2,):
        raise ValueError(f"expected ({len(knots)},) headings and ({len(knots)}, 2) accelerations")
    times = history_sample_times_us(int(knots[0]), int(knots[-1]), step_us)
    unwrapped = np.unwrap(headings[:, None], axis=0)  # AngularInterpolator unwraps the (F, 1) column
    sampled_headings = _principal_value(_interp_linear(knots, unwrapped, times))[:, 0]
    return HistoryStates(times, sampled_headings, _interp_linear(knots, accelerations, times))


def padded_comfort_inputs(history: HistoryStates | None, headings: np.ndarray, acceleration: np.ndarray,
                          yaw_rate: np.ndarray, yaw_acceleration: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (M, H + T) headings, (M, H + T, 2) accelerations and (M, H + T) yaw rate / acceleration that
    `ego_is_comfortable` sees: the history (yaw rates 0) in front of each candidate's simulated states.

    headings (M, T) rad, acceleration (M, T, 2) rear-axle body-frame m/s^2, yaw_rate / yaw_acceleration (M, T)
    (metrics.v2.signals.bicycle_yaw_rates) of the T = 41 simulated states. Without history, the inputs as given.
    """
    headings = np.asarray(headings, dtype=np.float64)
    acceleration = np.asarray(acceleration, dtype=np.float64)
    yaw_rate = np.asarray(yaw_rate, dtype=np.float64)
    yaw_acceleration = np.asarray(yaw_acceleration, dtype=np.float64)
    if history is None or len(history) == 0:
        return headings, acceleration, yaw_rate, yaw_acceleration
    m, h = headings.shape[0], len(history)
    zeros = np.zeros((m, h))
    return (np.concatenate([np.broadcast_to(history.headings, (m, h)), headings], axis=1),
            np.concatenate([np.broadcast_to(history.acceleration, (m, h, 2)), acceleration], axis=1),
            np.concatenate([zeros, yaw_rate], axis=1), np.concatenate([zeros, yaw_acceleration], axis=1))


def comfort_signals_v2(headings: np.ndarray, acceleration: np.ndarray, yaw_rate: np.ndarray,
                       yaw_acceleration: np.ndarray, interval_s: float = 0.1) -> dict[str, np.ndarray]:
    """The six signals (M, n) v2.2's `ego_is_comfortable` bounds, for states (M, n) timed uniformly at interval_s.

    headings (M, n) rad; acceleration (M, n, 2) rear-axle (longitudinal, lateral) m/s^2; yaw_rate (M, n) rad/s and
    yaw_acceleration (M, n) rad/s^2 (the states' ANGULAR_VELOCITY / ANGULAR_ACCELERATION, used for the centre
    shift only: the yaw checks differentiate the headings).
    """
    headings = np.asarray(headings, dtype=np.float64)
    acceleration = np.asarray(acceleration, dtype=np.float64)
    times = uniform_times(headings.shape[-1], interval_s)
    centre = centre_acceleration(acceleration, yaw_rate, yaw_acceleration)
    magnitude = np.hypot(acceleration[..., 0], acceleration[..., 1])
    return {
        "lon_acceleration": smoothed_acceleration(centre[..., 0]),
        "lat_acceleration": smoothed_acceleration(centre[..., 1]),
        "jerk": jerk(magnitude, times),
        "lon_jerk": jerk(centre[..., 0], times),
        "yaw_acceleration": yaw_derivative(headings, times, deriv=2, poly_order=3),
        "yaw_rate": yaw_derivative(headings, times, deriv=1, poly_order=2),
    }


def history_comfort_checks(history: HistoryStates | None, headings: np.ndarray, acceleration: np.ndarray,
                           yaw_rate: np.ndarray, yaw_acceleration: np.ndarray, interval_s: float = 0.1
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Per-check pass flags (M, 6) and first failing step (M, 6) of HC over the padded states (see the module
    docstring; inputs as in `padded_comfort_inputs`). Steps index the padded array: the simulated state i is
    step len(history) + i. Without history every check passes (NAVSIM skips HC)."""
    m = np.asarray(headings).shape[0]
    if history is None:
        return np.ones((m, len(COMFORT_CHECK_NAMES)), dtype=bool), np.full((m, len(COMFORT_CHECK_NAMES)), -1)
    padded = padded_comfort_inputs(history, headings, acceleration, yaw_rate, yaw_acceleration)
    return bound_checks(comfort_signals_v2(*padded, interval_s=interval_s))


def history_comfort(history: HistoryStates | None, headings: np.ndarray, acceleration: np.ndarray,
                    yaw_rate: np.ndarray, yaw_acceleration: np.ndarray, interval_s: float = 0.1) -> np.ndarray:
    """HC (M,) float64: 1.0 when all six checks hold over history + simulated states, else 0.0; 1.0 without a
    history (NAVSIM's `human_past_trajectory is None`)."""
    passed, _ = history_comfort_checks(history, headings, acceleration, yaw_rate, yaw_acceleration, interval_s)
    return passed.all(axis=-1).astype(np.float64)
