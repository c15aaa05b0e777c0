"""NAVSIM v2.2 extended comfort (EC): overlap alignment, features, inclusive thresholds, NaN without a predecessor,
and the predecessor mapping."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.metrics.comfort import phase_unwrap, savgol_filter
from goalflow_core.metrics.v2.extended_comfort import (
    EC_FEATURES,
    EC_THRESHOLDS,
    extended_comfort,
    extended_comfort_features,
    extended_comfort_from_rms,
    extended_comfort_rms,
    observation_interval_s,
    overlap_offset,
    previous_tokens,
)
from goalflow_core.metrics.v2.signals import uniform_times

T = 41
T0_US = 1_620_000_000_000_000


def _plan(ax: np.ndarray | float = 0.0, yaw_rate: float = 0.0, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Headings (T,) of a constant turn and accelerations (T, 2) of one plan starting t0 s into a common clock."""
    t = t0 + uniform_times(T, 0.1)
    acc = np.zeros((T, 2))
    acc[:, 0] = ax
    return yaw_rate * t, acc


@pytest.mark.parametrize(("dt", "offset"), [(0.5, 5), (0.500012, 5), (0.549, 5), (0.45, 4), (0.35, 3), (0.1, 1)])
def test_overlap_offset_rounds_the_interval_half_to_even(dt: float, offset: int) -> None:
    # 0.45 / 0.1 = 4.5 -> 4 (Python's round); 0.35 / 0.1 = 3.4999999999999996 -> 3.
    assert overlap_offset(dt) == offset


@pytest.mark.parametrize("dt", [0.55, 0.6, 0.0, -0.5, 0.04])
def test_overlap_offset_rejects_what_navsim_asserts_or_cannot_slice(dt: float) -> None:
    with pytest.raises(ValueError):
        overlap_offset(dt)


def test_the_same_motion_seen_half_a_second_later_is_consistent() -> None:
    previous = _plan(ax=np.linspace(0.0, 2.0, T), yaw_rate=0.2, t0=0.0)
    shifted_acc = np.zeros((T, 2))
    shifted_acc[:36, 0] = np.linspace(0.0, 2.0, T)[5:]  # the previous plan's states 5.. are this plan's 0..
    shifted_acc[36:, 0] = 3.0  # beyond the overlap: ignored
    current = (0.2 * (0.5 + uniform_times(T, 0.1)), shifted_acc)
    rms = extended_comfort_rms(current[0][None], current[1][None], *previous, observation_interval_s=0.5)
    assert rms.shape == (1, 4)
    np.testing.assert_allclose(rms, 0.0, atol=1e-7)
    assert extended_comfort(current[0][None], current[1][None], *previous, 0.5).tolist() == [1.0]


def test_the_previous_plans_first_states_are_outside_the_overlap() -> None:
    heading, acc = _plan(ax=1.0)
    previous_acc = acc.copy()
    previous_acc[:5, 0] = -8.0  # states 0..4 of the previous plan: before the current frame's t = 0
    rms = extended_comfort_rms(heading[None], acc[None], heading, previous_acc, 0.5)
    np.testing.assert_allclose(rms, 0.0, atol=1e-7)
    previous_acc[5, 0] = -8.0  # state 5 is the current state 0's time: now it counts
    assert extended_comfort_rms(heading[None], acc[None], heading, previous_acc, 0.5)[0, 0] > 0.7


@pytest.mark.parametrize(("offset", "ok"), [(0.69, True), (0.71, False)])
def test_a_constant_acceleration_offset_is_its_rms(offset: float, ok: bool) -> None:
    heading, acc = _plan(ax=1.0)
    _, more = _plan(ax=1.0 + offset)
    rms = extended_comfort_rms(heading[None], more[None], heading, acc, 0.5)
    assert rms[0, 0] == pytest.approx(offset, abs=1e-7)
    np.testing.assert_allclose(rms[0, 1:], 0.0, atol=1e-7)  # a constant offset has no jerk
    assert extended_comfort(heading[None], more[None], heading, acc, 0.5).tolist() == [1.0 if ok else 0.0]


def test_a_different_turn_rate_fails_yaw_rate() -> None:
    slow = _plan(yaw_rate=0.05)
    fast = _plan(yaw_rate=0.2, t0=0.5)
    rms = extended_comfort_rms(fast[0][None], fast[1][None], *slow, 0.5)
    assert rms[0, EC_FEATURES.index("yaw_rate")] == pytest.approx(0.15, abs=1e-7)
    assert rms[0, EC_FEATURES.index("yaw_acceleration")] == pytest.approx(0.0, abs=1e-6)
    assert extended_comfort(fast[0][None], fast[1][None], *slow, 0.5).tolist() == [0.0]


def test_thresholds_are_inclusive() -> None:
    limits = np.array([[EC_THRESHOLDS[name] for name in EC_FEATURES]])
    assert extended_comfort_from_rms(limits).tolist() == [1.0]
    for k in range(4):
        above = limits.copy()
        above[0, k] = np.nextafter(above[0, k], np.inf)
        assert extended_comfort_from_rms(above).tolist() == [0.0]


def test_no_predecessor_gives_nan_per_candidate() -> None:
    heading, acc = _plan()
    out = extended_comfort(np.stack([heading] * 3), np.stack([acc] * 3), None, None, None)
    assert out.shape == (3,) and np.isnan(out).all()


def test_candidates_are_scored_against_one_previous_plan() -> None:
    heading, acc = _plan(ax=1.0)
    candidates = np.stack([acc, acc + [0.5, 0.0], acc + [0.9, 0.0]])
    out = extended_comfort(np.stack([heading] * 3), candidates, heading, acc, 0.5)
    assert out.tolist() == [1.0, 1.0, 0.0]


def test_features_use_the_v2_windows_and_poly_two_for_yaw_acceleration() -> None:
    rng = np.random.default_rng(3)
    n = 36
    headings = np.cumsum(rng.normal(0.0, 0.05, n))[None]
    acc = rng.normal(0.0, 1.0, (1, n, 2))
    features = extended_comfort_features(headings, acc)
    magnitude = np.hypot(acc[..., 0], acc[..., 1])
    smooth = np.round(savgol_filter(magnitude, 8, 2), 8)
    np.testing.assert_array_equal(features["acceleration"], smooth)
    np.testing.assert_array_equal(features["jerk"], np.round(savgol_filter(smooth, 15, 2, deriv=1, delta=0.1), 8))
    unwrapped = phase_unwrap(headings)
    np.testing.assert_array_equal(features["yaw_rate"], np.round(savgol_filter(unwrapped, 5, 2, 1, 0.1), 8))
    np.testing.assert_array_equal(features["yaw_acceleration"], np.round(savgol_filter(unwrapped, 5, 2, 2, 0.1), 8))


def test_headings_in_each_frames_own_ego_frame_give_the_same_ec() -> None:
    previous = _plan(yaw_rate=0.1)
    current = _plan(yaw_rate=0.12, t0=0.5)
    global_rms = extended_comfort_rms(current[0][None] + 2.0, current[1][None], previous[0] + 2.0, previous[1], 0.5)
    ego_rms = extended_comfort_rms(current[0][None] - current[0][0], current[1][None], previous[0], previous[1], 0.5)
    np.testing.assert_allclose(global_rms, ego_rms, atol=1e-7)


# --- predecessors ------------------------------------------------------------------------------------------------

def test_predecessors_are_the_previous_original_token_of_the_log_within_055_s() -> None:
    tokens = ["c", "a", "b", "d", "x", "s", "e"]
    logs = ["L1", "L1", "L1", "L1", "L2", "L1", "L1"]
    starts = [T0_US + 1_000_000, T0_US, T0_US + 500_000, T0_US + 1_600_000, T0_US + 500_000, T0_US + 2_000_000,
              T0_US + 2_100_000]
    original = [True, True, True, True, True, False, True]
    mapping = previous_tokens(tokens, logs, starts, original)
    # a -> b -> c are 0.5 s apart; d is 0.6 s after c; the synthetic s is skipped; e is 0.5 s after d.
    assert mapping == {"b": "a", "c": "b", "e": "d"}


def test_intervals_are_differences_of_float_seconds_as_navsim_forms_them() -> None:
    # start_time is TimePoint.time_s (time_us * 1e-6, ~1.6e9 s: steps of 2.4e-7 s), so a 550 000 us gap comes out
    # just below 0.55 s: mapped (|dt| <= 0.55) and accepted by the aggregator (dt < 0.55), offset 5.
    mapping = previous_tokens(["a", "b"], ["L", "L"], [T0_US, T0_US + 550_000])
    assert mapping == {"b": "a"}
    dt = observation_interval_s(T0_US + 550_000, T0_US)
    assert abs(dt - 0.55) < 1e-6
    assert dt < 0.55 and overlap_offset(dt) == 5
    assert previous_tokens(["a", "b"], ["L", "L"], [T0_US, T0_US + 551_000]) == {}


def test_predecessor_inputs_must_align() -> None:
    with pytest.raises(ValueError):
        previous_tokens(["a"], ["L", "L"], [0])
