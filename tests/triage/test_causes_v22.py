"""Failure causes in NAVSIM v2.2's terms (issue 25), on the pure rule and on hand-built v2.2 score rows: red light
(TLC) and wrong way (DDC) are multipliers, TTC weighs 5, lane departure (LK), history comfort (HC) and extended
comfort (EC) 2 each; a record keeps the v2.2 sub-metrics and round-trips through JSON with EC undefined."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.triage import FailureCause, TriageRecord, classify_failure
from goalflow_core.triage.causes import V1_CAUSE_ORDER, V22_CAUSE_ORDER, cause_order
from goalflow_core.triage.records import V22_SCORE_NAMES, plan_outcome

C = FailureCause


@pytest.mark.parametrize(("failing", "ep", "cause"), [
    (["tlc"], 1.0, C.RED_LIGHT),
    (["lk", "ttc", "tlc"], 1.0, C.RED_LIGHT),  # a multiplier beats the weighted terms, however late
    (["ddc"], 1.0, C.WRONG_WAY),  # DDC multiplies the EPDMS (v1.1 ignores it; v1.0 multiplies it too)
    (["tlc", "ddc", "nc"], 1.0, C.RED_LIGHT),  # the earliest multiplier
    (["dac", "tlc"], 1.0, C.OFF_ROAD),
    (["hc", "ttc"], 1.0, C.TTC),  # TTC weighs 5, HC 2
    (["lk"], 1.0, C.LANE_DEPARTURE),
    (["hc"], 1.0, C.HISTORY_COMFORT),
    (["ec"], 1.0, C.EXTENDED_COMFORT),
    (["ec", "lk"], 1.0, C.EXTENDED_COMFORT),  # equal weights: the earliest
    (["hc", "ec"], 0.1, C.HISTORY_COMFORT),  # any failing term before progress
    ([], 0.3, C.PROGRESS),
    ([], 0.9, C.NONE),
])
def test_v22_classification_rule(failing, ep, cause):
    assert classify_failure(failing, ep) is cause


def test_v1_causes_and_their_order_are_unchanged_and_v22_has_its_own():
    assert [c.value for c in cause_order("v1.1")] == ["collision", "off_road", "wrong_way", "ttc", "comfort",
                                                      "progress", "none"]
    assert cause_order("v1.0") == V1_CAUSE_ORDER
    assert cause_order("v2.2") == V22_CAUSE_ORDER and C.COMFORT not in V22_CAUSE_ORDER
    assert {C.RED_LIGHT, C.LANE_DEPARTURE, C.HISTORY_COMFORT, C.EXTENDED_COMFORT} <= set(V22_CAUSE_ORDER)
    assert not {C.RED_LIGHT, C.LANE_DEPARTURE, C.HISTORY_COMFORT, C.EXTENDED_COMFORT} & set(V1_CAUSE_ORDER)
    assert C.RED_LIGHT.label == "red light (TLC)" and C.RED_LIGHT.metric == "tlc"
    assert classify_failure(["comfort", "ttc"], 1.0) is C.TTC and classify_failure(["comfort"], 1.0) is C.COMFORT


ROWS = 6


@pytest.fixture(scope="module")
def v22_rows(triage_data):
    """Six rows of a real v2.2 TrajectoryMetrics (the logged human, EC against itself), then set by hand."""
    dataset = triage_data.open()
    scene = dataset.load_scene(dataset.tokens()[0])
    human = scene.future_trajectory(8)
    context = build_scoring_context(scene, MetricsConfig(version="v2.2", human_filter="off"))
    scored = score_plan(context, {}, np.repeat(human[None], ROWS, axis=0)).scores
    assert scored.version == "v2.2"
    values = {name: np.ones(ROWS) for name in ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc")}
    steps = {f"{name}_step": np.full(ROWS, -1) for name in ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc")}
    ec = np.ones(ROWS)

    def fail(row: int, metric: str, step: int) -> None:
        values[metric][row], steps[f"{metric}_step"][row] = 0.0, step

    # row 0 passes, EC undefined; row 1: LK at 1.0 s then a red light at 2.5 s; row 2: HC from the past (step 0),
    # TTC at 1.2 s; row 3: EC fails (step 0), LK at 3.0 s; row 4: DDC at 0.8 s; row 5: HC at step 0, EC at 0.
    ec[0] = math.nan
    fail(1, "lk", 10), fail(1, "tlc", 25)
    fail(2, "hc", 0), fail(2, "ttc", 12)
    ec[3] = 0.0
    fail(3, "lk", 30)
    fail(4, "ddc", 8)
    fail(5, "hc", 0)
    ec[5] = 0.0
    hc_checks = np.ones((ROWS, 6), dtype=bool)
    hc_checks[[2, 5], 1] = False
    rescued = np.empty(ROWS, dtype=object)
    for row in range(ROWS):
        rescued[row] = ()
    return dataclasses.replace(scored, **values, **steps, ec=ec, hc_checks=hc_checks, ep=np.full(ROWS, 0.9),
                               rescued=rescued)


@pytest.mark.parametrize(("row", "cause", "first", "step"), [
    (0, C.NONE, None, -1),
    (1, C.RED_LIGHT, "lk", 10),  # LK fails first, the red light zeroes the score
    (2, C.TTC, "hc", 0),
    (3, C.EXTENDED_COMFORT, "ec", 0),  # EC and LK weigh the same: the earlier
    (4, C.WRONG_WAY, "ddc", 8),
    (5, C.HISTORY_COMFORT, "hc", 0),  # same step 0: HC before EC in failing_metrics' tie order
])
def test_v22_cause_and_first_failure_of_each_row(v22_rows, row, cause, first, step):
    outcome = plan_outcome(v22_rows, row, "predicted", False)
    assert outcome.version == "v2.2" and outcome.score_names == V22_SCORE_NAMES
    assert outcome.cause is cause
    assert (outcome.first_failure, outcome.first_failure_step) == (first, step)
    assert outcome.why_failed == v22_rows.why_failed(row) and "EPDMS v2.2" in outcome.why_failed
    assert outcome.tlc == v22_rows.tlc[row] and outcome.lk == v22_rows.lk[row] and outcome.hc == v22_rows.hc[row]
    assert outcome.ec == v22_rows.ec[row] or (math.isnan(outcome.ec) and math.isnan(v22_rows.ec[row]))


def test_a_v22_record_round_trips_through_json_with_ec_undefined(v22_rows):
    outcome = plan_outcome(v22_rows, 0, "predicted", False)
    other = dataclasses.replace(outcome, version="v1.1", cause=C.COLLISION, tlc=math.nan, lk=math.nan,
                                hc=math.nan, ec=math.nan)
    record = TriageRecord("t0", "log", "STRAIGHT", "f" * 16, outcome, other_version=other, previous_token="t_before")
    data = json.loads(json.dumps(record.to_dict()))  # JSON has no NaN: EC is null there
    assert data["plan"]["ec"] is None
    back = TriageRecord.from_dict(data)
    assert back.same_result(record) and math.isnan(back.plan.ec) and back.plan.lk == outcome.lk
    assert back.other_version.cause is C.COLLISION and back.previous_token == "t_before"
    v1 = TriageRecord.from_dict({**data, "plan": {k: v for k, v in data["plan"].items()
                                                  if k not in ("tlc", "lk", "hc", "ec")}})
    assert math.isnan(v1.plan.tlc)  # a v1.x record written before v2.2 existed still reads
