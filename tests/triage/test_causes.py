"""Failure causes and the first failing sub-metric, on hand-built score rows: a real TrajectoryMetrics of one scene
whose sub-metrics are then set row by row."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from goalflow_core.metrics.pdm import VERSION_V1_0
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.triage import FailureCause, classify_failure
from goalflow_core.triage.records import plan_outcome

ROWS = 7


@pytest.fixture(scope="module")
def hand_built_scores(triage_data):
    dataset = triage_data.open()
    scene = dataset.load_scene(dataset.tokens()[0])
    human = scene.future_trajectory(8)
    scored = score_plan(build_scoring_context(scene), {}, np.repeat(human[None], ROWS, axis=0)).scores
    ok, never = np.ones(ROWS), np.full(ROWS, -1)
    rows = {name: ok.copy() for name in ("nc", "dac", "ddc", "ttc", "comfort")}
    steps = {f"{name}_step": never.copy() for name in ("nc", "dac", "ddc", "ttc", "comfort")}
    ep = np.full(ROWS, 0.9)

    def fail(row: int, metric: str, step: int, value: float = 0.0) -> None:
        rows[metric][row], steps[f"{metric}_step"][row] = value, step

    # row 0 passes; row 1: TTC at 3.4 s, then the collision at 3.5 s; row 2: off-road at 2.0 s, collision at 3.0 s;
    # row 3: comfort at 0.5 s, TTC at 1.2 s; row 4: nothing fails, EP 0.3; row 5: DDC fails (v1.1 ignores it);
    # row 6: NC and DAC fail at the same step.
    fail(1, "ttc", 34), fail(1, "nc", 35)
    fail(2, "dac", 20), fail(2, "nc", 30)
    fail(3, "comfort", 5), fail(3, "ttc", 12)
    ep[4] = 0.3
    fail(5, "ddc", 8, 0.5)
    fail(6, "dac", 15), fail(6, "nc", 15, 0.5)
    checks = np.ones((ROWS, 6), dtype=bool)
    checks[3, 2] = False
    return dataclasses.replace(scored, **rows, **steps, ep=ep, comfort_checks=checks)


@pytest.mark.parametrize(("row", "cause", "first", "step"), [
    (0, FailureCause.NONE, None, -1),
    (1, FailureCause.COLLISION, "ttc", 34),  # TTC fails first, but the collision is what zeroes the score
    (2, FailureCause.OFF_ROAD, "dac", 20),
    (3, FailureCause.TTC, "comfort", 5),  # TTC weighs 5 of 12, comfort 2
    (4, FailureCause.PROGRESS, None, -1),
    (5, FailureCause.NONE, None, -1),
    (6, FailureCause.COLLISION, "nc", 15),  # same step: NC before DAC
])
def test_cause_and_first_failure_of_each_row(hand_built_scores, row, cause, first, step):
    outcome = plan_outcome(hand_built_scores, row, "predicted", False)
    assert outcome.cause is cause
    assert (outcome.first_failure, outcome.first_failure_step) == (first, step)
    assert outcome.why_failed == hand_built_scores.why_failed(row)
    if first is not None:  # the record names what why_failed names first
        prefix = {"nc": "NC=", "dac": "DAC=", "ttc": "TTC=", "comfort": "comfort="}[first]
        assert outcome.why_failed.startswith(f"{prefix}") and f"step {step} " in outcome.why_failed
        assert outcome.first_failure_s == pytest.approx(step * 0.1)


def test_ddc_is_a_multiplier_cause_only_in_v1_0(hand_built_scores):
    v10 = dataclasses.replace(hand_built_scores, version=VERSION_V1_0)
    outcome = plan_outcome(v10, 5, "predicted", False)
    assert outcome.cause is FailureCause.WRONG_WAY
    assert (outcome.first_failure, outcome.first_failure_step) == ("ddc", 8)


def test_classification_rule():
    assert classify_failure([], 1.0) is FailureCause.NONE
    assert classify_failure([], 0.49) is FailureCause.PROGRESS
    assert classify_failure([], 0.49, progress_threshold=0.4) is FailureCause.NONE
    assert classify_failure(["comfort"], 0.1) is FailureCause.COMFORT
    assert classify_failure(["comfort", "ttc"], 1.0) is FailureCause.TTC
    assert classify_failure(["ttc", "dac", "nc"], 1.0) is FailureCause.OFF_ROAD
    assert classify_failure(["ttc", "nc", "dac"], 1.0) is FailureCause.COLLISION
