"""Extended comfort (EC), NAVSIM v2.2's two-frame consistency metric. Pure numpy, no I/O.

NAVSIM (refs/tags/v2.2) computes it after every token is scored (run_pdm_score_one_stage.py):
1. `infer_start_adjacent_mapping`: per log, the ORIGINAL (not synthetic) scored tokens sorted by start time; each
   token's predecessor is the token just before it in that order when |start - previous start| <= 0.55 s.
   Tokens without one (the first of a log, or after a gap) keep EC = NaN, and compute_final_scores drops EC and
   its weight for them (the score is then / 14 instead of / 16);
2. `SceneAggregator._compute_two_frame_comfort` (scene_aggregator.py): with dt = current start - previous start
   (asserted 0 < dt < 0.55, so a gap of exactly 0.55 s passes step 1 and then fails), the offset is
   k = round(dt / 0.1) (Python's round, half to even) and the overlap is current_states[:-k] against
   previous_states[k:] (41 - k states each, the same absolute times; k = 5, 36 states, for the 2 Hz log);
3. `ego_is_two_frame_extended_comfort` (pdm_comfort_metrics.py), on each overlap separately, timed
   np.arange(n) * 0.1: acceleration = |rear-axle acceleration| smoothed (window 8); jerk of it (window 15);
   yaw rate (window 5, poly 2, deriv 1); yaw acceleration (window 5, poly 2, deriv 2, not poly 3 as in HC);
   all rounded to 8 decimals (metrics.v2.signals). Then the RMS over time of current - previous of each, and
   EC = 1.0 when RMS <= 0.7 m/s^2, 0.5 m/s^3, 0.1 rad/s, 0.1 rad/s^2 (inclusive) all hold, else 0.0.

The states compared are each frame's simulated agent states (`ego_simulated_states`: the 41 LQR + bicycle states
of the model's trajectory). Headings may be in each frame's own ego frame: only their differences matter.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from goalflow_core.metrics.v2.signals import jerk, smoothed_acceleration, uniform_times, yaw_derivative

EC_FEATURES: tuple[str, ...] = ("acceleration", "jerk", "yaw_rate", "yaw_acceleration")
EC_THRESHOLDS: dict[str, float] = {
    "acceleration": 0.7,  # m/s^2
    "jerk": 0.5,  # m/s^3
    "yaw_rate": 0.1,  # rad/s
    "yaw_acceleration": 0.1,  # rad/s^2
}
MAX_PREDECESSOR_GAP_S = 0.55  # infer_start_adjacent_mapping's time_gap_threshold, the aggregator's strict bound
US_TO_S = 1e-6  # nuPlan TimePoint.time_s = time_us * 1e-6


def extended_comfort_features(headings: np.ndarray, acceleration: np.ndarray, interval_s: float = 0.1
                              ) -> dict[str, np.ndarray]:
    """EC's four features (M, n) of states (M, n) timed np.arange(n) * interval_s (`extract_features`).

    headings: (M, n) rear-axle headings rad; acceleration: (M, n, 2) rear-axle (longitudinal, lateral) m/s^2.
    """
    headings = np.asarray(headings, dtype=np.float64)
    acceleration = np.asarray(acceleration, dtype=np.float64)
    times = uniform_times(headings.shape[-1], interval_s)
    magnitude = np.hypot(acceleration[..., 0], acceleration[..., 1])
    return {
        "acceleration": smoothed_acceleration(magnitude),
        "jerk": jerk(magnitude, times),
        "yaw_rate": yaw_derivative(headings, times, deriv=1, poly_order=2),
        "yaw_acceleration": yaw_derivative(headings, times, deriv=2, poly_order=2),
    }


def overlap_offset(observation_interval_s: float, interval_s: float = 0.1,
                   max_interval_s: float = MAX_PREDECESSOR_GAP_S) -> int:
    """k = round(dt / interval): the current frame's state i is the previous frame's state i + k.

    Raises ValueError where NAVSIM's aggregator asserts (dt outside (0, max_interval_s)) or where its slices would
    not overlap (k = 0: `states[:-0]` is empty and the shapes differ).
    """
    dt = float(observation_interval_s)
    if not 0.0 < dt < max_interval_s:
        raise ValueError(f"observation interval {dt} s outside (0, {max_interval_s}) s")
    offset = round(dt / interval_s)
    if offset < 1:
        raise ValueError(f"observation interval {dt} s rounds to no offset at {interval_s} s steps")
    return offset


def _rms_rows(values: np.ndarray) -> np.ndarray:
    """sqrt(mean(values**2)) per row of (M, n). Along the last axis of a C-contiguous array numpy reduces each row
    alone with the pairwise sum of a one-row batch (NAVSIM's), so the rows' bits are those of row-by-row means."""
    return np.sqrt(np.mean(np.ascontiguousarray(values**2), axis=-1))


def _unique_rows(headings: np.ndarray, acceleration: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct previous plans among (M, n) headings and (M, n, 2) accelerations (most candidates share one),
    and each row's index into them: features are computed once per distinct plan."""
    m, n = headings.shape
    rows = np.concatenate([headings, acceleration.reshape(m, 2 * n)], axis=1)
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    return headings[first], acceleration[first], inverse.reshape(m)


def extended_comfort_rms(current_headings: np.ndarray, current_acceleration: np.ndarray,
                         previous_headings: np.ndarray, previous_acceleration: np.ndarray,
                         observation_interval_s: float, interval_s: float = 0.1) -> np.ndarray:
    """RMS differences (M, 4) in EC_FEATURES order between the current frame's states and the previous frame's.

    current_headings (M, T) / current_acceleration (M, T, 2): the M candidates of this frame; previous_headings
    (T,) or (M, T) / previous_acceleration (T, 2) or (M, T, 2): the previous frame's plan (broadcast to the
    candidates); T = 41 states at interval_s; observation_interval_s: current start - previous start (s).
    """
    offset = overlap_offset(observation_interval_s, interval_s)
    current_headings = np.atleast_2d(np.asarray(current_headings, dtype=np.float64))
    m, t = current_headings.shape
    current_acceleration = np.asarray(current_acceleration, dtype=np.float64).reshape(m, t, 2)
    previous_headings = np.broadcast_to(np.asarray(previous_headings, dtype=np.float64), (m, t))
    previous_acceleration = np.broadcast_to(np.asarray(previous_acceleration, dtype=np.float64), (m, t, 2))
    if offset >= t:
        raise ValueError(f"offset {offset} leaves no overlap of {t} states")
    now = extended_comfort_features(current_headings[:, :-offset], current_acceleration[:, :-offset], interval_s)
    headings, acceleration, which = _unique_rows(previous_headings[:, offset:], previous_acceleration[:, offset:])
    before = extended_comfort_features(headings, acceleration, interval_s)
    return np.stack([_rms_rows(now[name] - before[name][which]) for name in EC_FEATURES], axis=-1)


def extended_comfort_from_rms(rms: np.ndarray, thresholds: dict[str, float] = EC_THRESHOLDS) -> np.ndarray:
    """EC (M,) float64 from RMS differences (M, 4): 1.0 when every RMS <= its threshold (inclusive), else 0.0."""
    rms = np.asarray(rms, dtype=np.float64)
    limits = np.array([thresholds[name] for name in EC_FEATURES])
    return (rms <= limits).all(axis=-1).astype(np.float64)


def extended_comfort(current_headings: np.ndarray, current_acceleration: np.ndarray,
                     previous_headings: np.ndarray | None, previous_acceleration: np.ndarray | None,
                     observation_interval_s: float | None, interval_s: float = 0.1) -> np.ndarray:
    """EC (M,) float64 of this frame's candidates against the previous frame's plan; NaN without a predecessor
    (previous states or interval None), as the CSV has it and compute_final_scores expects."""
    m = np.atleast_2d(np.asarray(current_headings)).shape[0]
    if previous_headings is None or previous_acceleration is None or observation_interval_s is None:
        return np.full(m, np.nan)
    rms = extended_comfort_rms(current_headings, current_acceleration, previous_headings, previous_acceleration,
                               observation_interval_s, interval_s)
    return extended_comfort_from_rms(rms)


def previous_tokens(tokens: Sequence[str], log_names: Sequence[str], start_times_us: Sequence[int],
                    is_original: Sequence[bool] | None = None, max_gap_s: float = MAX_PREDECESSOR_GAP_S
                    ) -> dict[str, str]:
    """current token -> previous token of the scored tokens (`infer_start_adjacent_mapping`).

    Per log, the original tokens in start-time order; a token maps to the one before it when |dt| <= max_gap_s,
    dt computed on TimePoint.time_s values (time_us * 1e-6). Synthetic tokens (is_original False) take no part.
    Ties in start time keep input order (NAVSIM's pandas sort leaves them unspecified; the aggregator then fails
    on dt = 0).
    """
    if not len(tokens) == len(log_names) == len(start_times_us):
        raise ValueError("tokens, log_names and start_times_us must have one entry per token")
    original = [True] * len(tokens) if is_original is None else list(is_original)
    by_log: dict[str, list[tuple[float, int]]] = {}
    for i, (log, start_us) in enumerate(zip(log_names, start_times_us, strict=True)):
        if original[i]:
            by_log.setdefault(log, []).append((int(start_us) * US_TO_S, i))
    mapping: dict[str, str] = {}
    for rows in by_log.values():
        rows.sort(key=lambda row: row[0])
        for (previous_s, previous_i), (current_s, current_i) in zip(rows, rows[1:], strict=False):
            if abs(current_s - previous_s) <= max_gap_s:
                mapping[tokens[current_i]] = tokens[previous_i]
    return mapping


def observation_interval_s(current_start_us: int, previous_start_us: int) -> float:
    """current - previous start time in seconds as NAVSIM forms it (each TimePoint.time_s, then the difference)."""
    return int(current_start_us) * US_TO_S - int(previous_start_us) * US_TO_S
