"""Trajectory selection score and the shadow rule, hand-computed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from goalflow_core.model.scorer import decide_shadow, minmax, select_trajectory, selection_scores, shadow_deviation
from goalflow_core.model.types import ShadowRule


def _trajs(ends: list[tuple[float, float]]) -> np.ndarray:
    t = np.zeros((len(ends), 12, 3))
    t[:, 8, :2] = ends  # token 8 = 4 s is the evaluation point; other tokens must not matter
    t[:, 11, :2] = 1000.0
    return t


def test_selection_score_trades_distance_and_progress() -> None:
    trajs = _trajs([(10, 0), (20, 0), (30, 0)])
    goal = np.array([20.0, 0.0])
    # dist = [10, 0, 10] -> mm [1, 0, 1]; prog = [10, 20, 30] -> mm [0, .5, 1]
    np.testing.assert_allclose(selection_scores(trajs, goal, 0.2), [0.8, -0.1, 0.6])
    assert select_trajectory(selection_scores(trajs, goal, 0.2)) == 1
    np.testing.assert_allclose(selection_scores(trajs, goal, 0.9), [0.1, -0.45, -0.8])
    assert select_trajectory(selection_scores(trajs, goal, 0.9)) == 2
    np.testing.assert_allclose(selection_scores(trajs, goal, 0.0), [10.0, 0.0, 10.0])  # distance only


def test_minmax_of_equal_values_is_zero_and_pick_is_first() -> None:
    np.testing.assert_array_equal(minmax(np.array([2.0, 2.0, 2.0])), [0.0, 0.0, 0.0])
    assert select_trajectory(selection_scores(_trajs([(5, 1)] * 4), np.array([0.0, 0.0]), 0.2)) == 0


def test_code_rule_compares_shadow_end_with_goal() -> None:
    shadow = _trajs([(10, 0)])[0]
    chosen = _trajs([(10, 5)])[0]
    assert shadow_deviation(ShadowRule.CODE_GOAL_DEVIATION, (10, 0), (20, 0), (10, 5)) == pytest.approx(1.0)
    at_threshold = decide_shadow(chosen, shadow, np.array([20.0, 0.0]), threshold=1.0)
    assert not at_threshold.used_shadow and at_threshold.deviation == pytest.approx(1.0)  # strictly greater needed
    np.testing.assert_array_equal(at_threshold.output, chosen)
    far_goal = decide_shadow(chosen, shadow, np.array([25.0, 0.0]), threshold=1.0)
    assert far_goal.used_shadow and far_goal.deviation == pytest.approx(1.5)
    np.testing.assert_array_equal(far_goal.output, shadow)


def test_paper_rule_compares_shadow_end_with_main_end() -> None:
    dev = shadow_deviation(ShadowRule.PAPER_MAIN_DEVIATION, (10, 0), (25, 0), (10, 5))
    assert dev == pytest.approx(0.5)
    shadow, chosen = _trajs([(10, 0)])[0], _trajs([(10, 5)])[0]
    decision = decide_shadow(chosen, shadow, np.array([25.0, 0.0]), 1.0, ShadowRule.PAPER_MAIN_DEVIATION)
    assert not decision.used_shadow


def test_zero_length_shadow_and_blend_mode() -> None:
    assert math.isinf(shadow_deviation(ShadowRule.CODE_GOAL_DEVIATION, (0, 0), (5, 0), (1, 0)))
    shadow, chosen = _trajs([(0, 0)])[0], _trajs([(10, 0)])[0]
    assert decide_shadow(chosen, shadow, np.array([5.0, 0.0]), 1.0).used_shadow
    pure = decide_shadow(chosen, shadow, np.array([5.0, 0.0]), 0.0)
    np.testing.assert_array_equal(pure.output, shadow)  # release yaml default: threshold 0, beta 0
    half = decide_shadow(chosen, shadow, np.array([5.0, 0.0]), 0.0, beta=0.5)
    np.testing.assert_allclose(half.output[8, :2], [5.0, 0.0])
