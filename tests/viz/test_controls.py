"""Viser controllers on a real server: each widget write makes exactly one request with the new value; out-of-range
values are clamped or refused with a visible message; clicks and batches fold into one request."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import viser

from goalflow_core.model.types import GoalSource, PlanParams
from goalflow_viz.interactive.controls import (
    NUMERIC_SPECS,
    ActionButtons,
    MessageBoard,
    PlanControls,
    RequestGate,
    SceneNavigator,
    clamp_goal_xy,
    clamp_numeric,
    ray_ground_intersection,
    snap_to_vocabulary,
)

SPEC = {spec.field: spec for spec in NUMERIC_SPECS}


class Harness:
    """The controllers wired to a gate that records (reason, params, token) instead of submitting to a worker."""

    def __init__(self, server: viser.ViserServer, defaults: PlanParams) -> None:
        self.requests: list[tuple[str, PlanParams, str]] = []
        self.saves: list[object] = []
        self.gate = RequestGate(self._record)
        self.messages = MessageBoard(server)
        self.nav = SceneNavigator(server, self.gate, self.messages, ["tok_a", "tok_b", "tok_c"], "tok_a")
        self.plan = PlanControls(server, self.gate, self.messages, defaults)
        self.actions = ActionButtons(server, self.gate, self.plan, defaults, self.saves.append)

    def _record(self, reason: str) -> None:
        self.requests.append((reason, self.plan.params(), self.nav.token))


@pytest.fixture
def harness(server: viser.ViserServer) -> Harness:
    return Harness(server, PlanParams())


def test_widget_defaults_match_the_slider_ranges(harness: Harness) -> None:
    numeric = harness.plan.numeric
    sigma, steps, samples = numeric["sigma"], numeric["steps"], numeric["samples"]
    assert (sigma.min, sigma.max, sigma.value) == (0.0, 0.5, 0.1)
    assert (steps.min, steps.max, steps.value) == (1, 50, 5)
    assert (samples.min, samples.max, samples.value) == (1, 512, 128)
    assert harness.plan.params() == PlanParams(goal_override_xy=(0.0, 0.0))
    assert harness.requests == []  # building the GUI requests nothing


NEW_VALUES = {
    "sigma": 0.3, "steps": 12, "samples": 64, "seed": 7, "alpha": 1.5, "top_k": 3, "distance_weight": 0.5,
    "dac_weight": 2.0, "progress_weight": 0.0, "scorer_lambda": 0.6, "shadow_threshold": 0.25,
}


@pytest.mark.parametrize("field", sorted(NEW_VALUES))
def test_each_numeric_control_makes_exactly_one_request_with_its_value(harness: Harness, field: str) -> None:
    harness.plan.numeric[field].value = NEW_VALUES[field]
    assert len(harness.requests) == 1
    reason, params, _ = harness.requests[0]
    assert reason == field
    assert getattr(params, field) == pytest.approx(NEW_VALUES[field])
    expected = PlanParams(goal_override_xy=(0.0, 0.0))
    for other in NEW_VALUES:
        if other != field:
            assert getattr(params, other) == getattr(expected, other)


def test_toggles_goal_source_and_override_each_make_one_request(harness: Harness) -> None:
    harness.plan.toggles["shadow"].value = False
    harness.plan.goal_source.value = "ground_truth"
    harness.plan.goal_xy.value = (12.0, -3.0)
    reasons = [r for r, _, _ in harness.requests]
    assert reasons == ["shadow", "goal_source", "goal_override"]
    last = harness.requests[-1][1]
    assert last.shadow is False
    assert harness.requests[-2][1].goal_source is GoalSource.GROUND_TRUTH
    assert last.goal_source is GoalSource.OVERRIDE  # typing a goal chose it: the source follows
    assert harness.plan.goal_source.value == "override"
    assert last.goal_override_xy == (12.0, -3.0)
    assert tuple(harness.plan.goal_handle.position) == (12.0, -3.0, 0.0)  # the draggable handle follows


@pytest.mark.parametrize("source", ["predicted", "ground_truth", "none"])
def test_typing_a_goal_override_switches_the_source_in_one_request(harness: Harness, source: str) -> None:
    harness.plan.goal_source.value = source
    harness.requests.clear()
    harness.plan.goal_xy.value = (20.0, 2.5)
    assert [r for r, _, _ in harness.requests] == ["goal_override"]
    params = harness.requests[0][1]
    assert params.goal_source is GoalSource.OVERRIDE and params.goal_override_xy == (20.0, 2.5)
    harness.plan.goal_xy.value = (21.0, 2.5)  # already on override: still one request per move
    assert len(harness.requests) == 2 and harness.requests[1][1].goal_override_xy == (21.0, 2.5)


def test_resetting_the_goal_override_for_a_new_scene_keeps_the_other_parameters(harness: Harness) -> None:
    harness.plan.numeric["sigma"].value = 0.3
    harness.plan.goal_xy.value = (44.8, 15.3)
    harness.requests.clear()
    note = harness.plan.reset_goal_override(PlanParams())
    assert harness.requests == []  # the scene change makes the one request
    params = harness.plan.params()
    assert params.goal_source is GoalSource.PREDICTED and params.goal_override_xy == (0.0, 0.0)
    assert params.sigma == 0.3
    assert "goal override reset" in note and "plan parameters kept" in note


def test_out_of_range_values_are_clamped_once_with_a_visible_message(harness: Harness) -> None:
    sigma = harness.plan.numeric["sigma"]
    sigma.value = 5.0  # Viser accepts it; the controller must not
    assert sigma.value == 0.5
    assert len(harness.requests) == 1 and harness.requests[0][1].sigma == 0.5
    assert "clamped to 0.5" in harness.messages.last_message
    harness.plan.numeric["steps"].value = 0
    assert harness.plan.numeric["steps"].value == 1 and harness.requests[-1][1].steps == 1
    harness.plan.numeric["samples"].value = 10_000
    assert harness.requests[-1][1].samples == 512
    assert len(harness.requests) == 3


def test_refused_values_revert_without_a_request(harness: Harness) -> None:
    harness.plan.numeric["alpha"].value = float("nan")
    assert harness.plan.numeric["alpha"].value == 3.0
    assert "not finite" in harness.messages.last_message
    harness.plan.goal_source.value = "somewhere"  # not an option: Viser does not check
    assert harness.plan.goal_source.value == "predicted"
    assert "refused" in harness.messages.last_message
    harness.nav.token_box.value = "no_such_token"
    assert harness.nav.token_box.value == "tok_a" and harness.nav.token == "tok_a"
    assert "not in this split" in harness.messages.last_message
    assert harness.requests == []


def test_goal_override_is_clamped_to_the_limit(harness: Harness) -> None:
    harness.plan.goal_xy.value = (500.0, -2.0)
    assert tuple(harness.plan.goal_xy.value) == (100.0, -2.0)
    assert len(harness.requests) == 1 and harness.requests[0][1].goal_override_xy == (100.0, -2.0)


def test_ground_click_snaps_switches_source_and_requests_once(harness: Harness) -> None:
    vocabulary = np.array([[10.0, 0.0, 0.0], [20.0, 5.0, 0.0], [30.0, -5.0, 0.0]], np.float32)
    harness.plan.set_vocabulary(vocabulary)
    # a ray from (0, 0, 20) through the ground at (19, 4.5)
    origin = np.array([0.0, 0.0, 20.0])
    direction = np.array([19.0, 4.5, -20.0]) / np.linalg.norm([19.0, 4.5, -20.0])
    harness.plan.set_goal_override(ray_ground_intersection(origin, direction), snap=True, reason="ground_click")
    assert len(harness.requests) == 1
    reason, params, _ = harness.requests[0]
    assert reason == "ground_click"
    assert params.goal_source is GoalSource.OVERRIDE and params.goal_override_xy == (20.0, 5.0)
    harness.plan.keep_raw_click.value = True
    harness.plan.set_goal_override((19.0, 4.5), snap=not harness.plan.keep_raw_click.value, reason="ground_click")
    assert harness.requests[-1][1].goal_override_xy == (19.0, 4.5) and len(harness.requests) == 2


def test_reset_restores_defaults_in_one_request(harness: Harness) -> None:
    harness.plan.numeric["sigma"].value = 0.4
    harness.plan.numeric["steps"].value = 20
    harness.plan.toggles["shadow"].value = False
    harness.requests.clear()
    harness.actions.reset_button.value = True  # Viser fires on_click for a programmatic button press
    assert len(harness.requests) == 1
    reason, params, _ = harness.requests[0]
    assert reason == "reset"
    assert (params.sigma, params.steps, params.shadow) == (0.1, 5, True)


def test_rerun_save_and_scene_navigation(harness: Harness) -> None:
    harness.actions.rerun_button.value = True
    harness.actions.save_button.value = True
    harness.nav.next_button.value = True
    harness.nav.next_button.value = True
    harness.nav.prev_button.value = True
    harness.nav.token_box.value = "tok_c"
    assert [r for r, _, _ in harness.requests] == ["re-run", "scene", "scene", "scene", "scene"]
    assert [t for _, _, t in harness.requests] == ["tok_a", "tok_b", "tok_c", "tok_b", "tok_c"]
    assert len(harness.saves) == 1
    assert harness.nav.position.content == "scene 3 of 3"


def test_pure_validators() -> None:
    assert clamp_numeric(SPEC["sigma"], 0.2) == (0.2, None)
    value, message = clamp_numeric(SPEC["steps"], 99.4)
    assert value == 50 and isinstance(value, int) and "clamped" in message
    assert clamp_numeric(SPEC["sigma"], "abc")[0] is None
    assert clamp_goal_xy((1.0, float("inf")))[0] is None
    assert clamp_goal_xy((-150.0, 3.0))[0] == (-100.0, 3.0)
    assert ray_ground_intersection((0, 0, 10), (1, 0, 0)) is None  # parallel to the ground
    assert ray_ground_intersection((0, 0, 10), (0, 0, 1)) is None  # pointing up, away from it
    assert ray_ground_intersection((1, 2, 10), (0.6, 0.0, -0.8)) == pytest.approx((8.5, 2.0))
    index, xy = snap_to_vocabulary((9.0, 1.0), np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]]))
    assert index == 1 and xy == (10.0, 0.0)


def test_a_batch_holds_back_only_its_own_thread() -> None:
    reasons: list[str] = []
    gate = RequestGate(reasons.append)
    with gate.batch("click"):
        gate.request("inside")  # folded into the batch
        other = threading.Thread(target=lambda: gate.request("other client"))
        other.start()
        other.join()
    with gate.suppressed():
        gate.request("revert")
    assert reasons == ["other client", "click"]
