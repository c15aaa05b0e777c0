"""NAVSIM v2.2 lane keeping (LK) and driving direction compliance (DDC): run counting, the intersection
exception, the strict 0.5 m bound, "within" semantics of the intersection test, and numpy's window sums."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from goalflow_core.metrics.v2.lane import (
    _short_row_sums,
    centerline_deviation,
    driving_direction_v2,
    in_intersections,
    lane_keeping,
    lane_keeping_from_deviation,
    lane_keeping_steps_required,
    off_centerline,
)

T = 41


def _deviation(*runs: tuple[int, float]) -> np.ndarray:
    """(1, T) deviations: consecutive (count, value) runs, the rest 0."""
    values = np.concatenate([np.full(count, value) for count, value in runs])
    out = np.zeros((1, T))
    out[0, : len(values)] = values
    return out


def test_twenty_steps_are_required() -> None:
    assert lane_keeping_steps_required() == 20
    assert lane_keeping_steps_required(2.0, 0.1) == 20  # 2.0 / 0.1 is exactly 20.0: no 21 from rounding


def test_nineteen_deviating_steps_pass_twenty_fail() -> None:
    free = np.zeros((1, T), dtype=bool)
    assert lane_keeping_from_deviation(_deviation((19, 0.6)), free)[0].tolist() == [1.0]
    scores, step = lane_keeping_from_deviation(_deviation((20, 0.6)), free)
    assert scores.tolist() == [0.0] and step.tolist() == [19]  # t = 0 counts
    scores, step = lane_keeping_from_deviation(_deviation((21, 0.0), (20, 0.6)), free)
    assert scores.tolist() == [0.0] and step.tolist() == [40]  # the last step completes the run


def test_exactly_half_a_metre_is_not_a_deviation() -> None:
    free = np.zeros((1, T), dtype=bool)
    assert lane_keeping_from_deviation(_deviation((41, 0.5)), free)[0].tolist() == [1.0]
    assert lane_keeping_from_deviation(_deviation((10, 0.6), (1, 0.5), (19, 0.6)), free)[0].tolist() == [1.0]
    assert lane_keeping_from_deviation(_deviation((41, np.nextafter(0.5, 1.0))), free)[0].tolist() == [0.0]


def test_intersection_steps_neither_count_nor_reset() -> None:
    deviation = _deviation((10, 0.6), (5, 0.0), (10, 0.6))  # the 5 within-limit steps would reset the run
    inside = np.zeros((1, T), dtype=bool)
    inside[0, 10:15] = True
    scores, step = lane_keeping_from_deviation(deviation, inside)
    assert scores.tolist() == [0.0] and step.tolist() == [24]
    assert lane_keeping_from_deviation(deviation, np.zeros((1, T), dtype=bool))[0].tolist() == [1.0]
    # deviating steps inside intersections do not count either
    every_other = np.zeros((1, T), dtype=bool)
    every_other[0, ::2] = True  # 21 skipped, 20 counted
    scores, step = lane_keeping_from_deviation(np.full((1, T), 0.9), every_other)
    assert scores.tolist() == [0.0] and step.tolist() == [39]
    every_other[0, 39] = True  # 19 counted
    assert lane_keeping_from_deviation(np.full((1, T), 0.9), every_other)[0].tolist() == [1.0]


def test_rows_are_independent() -> None:
    deviation = np.concatenate([_deviation((20, 0.6)), _deviation((19, 0.6)), _deviation((41, 2.0))])
    scores, step = lane_keeping_from_deviation(deviation, np.zeros((3, T), dtype=bool))
    assert scores.tolist() == [0.0, 1.0, 0.0] and step.tolist() == [19, -1, 19]


def test_intersection_test_excludes_boundaries_and_tests_each_polygon_alone() -> None:
    left, right = shapely.box(0, 0, 10, 10), shapely.box(10, 0, 20, 10)
    points = np.array([[5.0, 5.0], [10.0, 5.0], [0.0, 5.0], [25.0, 5.0], [15.0, 9.999]])
    assert in_intersections(points, [left, right]).tolist() == [True, False, False, False, True]
    assert in_intersections(points, []).tolist() == [False] * 5
    assert in_intersections(points.reshape(1, 5, 2), [left]).shape == (1, 5)


def test_deviation_is_the_distance_to_the_nearest_segment() -> None:
    line = shapely.LineString([(0, 0), (10, 0), (10, 10)])
    centres = np.array([[[5.0, 0.3], [12.0, 5.0], [-3.0, 4.0]]])
    np.testing.assert_allclose(centerline_deviation(centres, line), [[0.3, 2.0, 5.0]], atol=1e-12)


def test_lane_keeping_on_geometry() -> None:
    line = shapely.LineString([(-10, 0), (100, 0)])
    x = np.arange(T) * 1.0
    offset = np.where(x >= 10, 0.8, 0.0)  # 31 steps 0.8 m to the left from x = 10
    centres = np.stack([x, offset], axis=-1)[None]
    assert lane_keeping(centres, line, [])[0].tolist() == [0.0]
    crossing = shapely.box(19.5, -5, 31.5, 5)  # x = 20 .. 31 inside: 10 + 9 counted steps remain
    assert lane_keeping(centres, line, [crossing])[0].tolist() == [1.0]


# --- DDC ----------------------------------------------------------------------------------------------------------

def _straight(step_m: float) -> np.ndarray:
    return np.stack([np.arange(T) * step_m, np.zeros(T)], axis=-1)[None]


def test_ddc_thresholds_over_one_second_windows() -> None:
    oncoming = np.ones((1, T), dtype=bool)
    free = np.zeros((1, T), dtype=bool)
    # the window [t - 10, t] holds 11 step lengths (state 0's is 0): from t = 11 on, 11 x step
    assert driving_direction_v2(_straight(0.15), oncoming, free)[0].tolist() == [1.0]  # 1.65 m
    scores, step, worst = driving_direction_v2(_straight(0.25), oncoming, free)
    assert scores.tolist() == [0.5] and worst[0] == pytest.approx(2.75) and step.tolist() == [11]
    assert driving_direction_v2(_straight(0.6), oncoming, free)[0].tolist() == [0.0]  # 6.6 m


def test_ddc_skips_intersection_points_in_v2() -> None:
    oncoming = np.ones((1, T), dtype=bool)
    inside = np.zeros((1, T), dtype=bool)
    inside[0, ::2] = True  # every other step's centre in an intersection: at most 6 x 0.25 m per window
    scores, step, worst = driving_direction_v2(_straight(0.25), oncoming, inside)
    assert scores.tolist() == [1.0] and step.tolist() == [-1] and worst[0] == pytest.approx(1.5)


def test_ddc_counts_only_oncoming_steps() -> None:
    oncoming = np.zeros((1, T), dtype=bool)
    oncoming[0, 30:] = True
    scores, _, worst = driving_direction_v2(_straight(0.25), oncoming, np.zeros((1, T), dtype=bool))
    assert scores.tolist() == [0.5] and worst[0] == pytest.approx(2.75)


def test_short_row_sums_are_bitwise_numpys() -> None:
    rng = np.random.default_rng(11)
    for k in range(1, 16):
        values = rng.random((3, 41)) * rng.choice([1e-3, 1.0, 1e3])
        window = values[:, 5: 5 + k]
        np.testing.assert_array_equal(_short_row_sums(window), window.sum(axis=-1))
    with pytest.raises(ValueError):
        _short_row_sums(np.zeros((1, 16)))


def test_the_within_distance_test_is_the_deviation_over_the_limit_to_the_bit():
    rng = np.random.default_rng(7)
    line = shapely.LineString(np.cumsum(rng.normal(size=(60, 2)) + [2.0, 0.0], axis=0))
    on_line = shapely.get_coordinates(line.interpolate(rng.uniform(0, line.length, 4000)))
    centres = (on_line + rng.normal(scale=0.4, size=on_line.shape)).reshape(40, 100, 2)
    deviation = centerline_deviation(centres, line)
    assert 0.1 < (deviation > 0.5).mean() < 0.9
    np.testing.assert_array_equal(off_centerline(centres, line, 0.5), deviation > 0.5)
    straight = shapely.LineString([(0.0, 0.0), (10.0, 0.0)])
    on_the_limit = np.array([[[3.0, 0.5], [3.0, -0.5], [3.0, 0.5000001], [10.5, 0.0]]])
    assert off_centerline(on_the_limit, straight, 0.5).tolist() == [[False, False, True, False]]
