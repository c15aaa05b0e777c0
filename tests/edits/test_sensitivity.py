"""The sensitivity pass's pure part on a demo-world scene in the real format: which edits are tried (agents within
the planning range nearest first, on-route lights flipped, the other commands), what an outcome records, the ranking
order rule and the table; and the demo world's renderer drawing only the model's cameras."""

from __future__ import annotations

import math

import numpy as np
import pytest

from goalflow_core.data.types import DrivingCommand, Scene
from goalflow_core.edits.apply import apply_edits, light_connectors
from goalflow_core.edits.demo_world import DemoWorldSensors, sensor_editor_for
from goalflow_core.edits.sensitivity import (
    KIND_AGENT,
    KIND_COMMAND,
    KIND_LIGHT,
    PATH_MARGIN_M,
    PLANNING_RANGE_M,
    Candidate,
    PlanSummary,
    SensitivityReport,
    agents_in_range,
    candidate_edits,
    edit_outcome,
    failed_outcome,
    light_states,
    rank_outcomes,
    verdict_text,
)
from goalflow_core.edits.types import RemoveAgent, SceneEdits, SetCommand, SetLight
from goalflow_core.model.features import STRIP_CAMERAS
from tests.edits.conftest import EditWorld


@pytest.fixture(scope="module")
def scene(edit_world: EditWorld) -> Scene:
    return edit_world.scene()


def _straight(length: float = 16.0) -> np.ndarray:
    poses = np.zeros((8, 3))
    poses[:, 0] = np.linspace(length / 8, length, 8)
    return poses


def test_agents_within_the_planning_range_are_tried_nearest_first(scene: Scene) -> None:
    ann = scene.current_frame.annotations
    boxes = np.asarray(ann.boxes_ego)
    path = _straight()
    found = agents_in_range(scene, path)
    tracks = [c.target for c in found]
    near_path = [min(math.hypot(x - px, y - py) for px, py in path[:, :2]) for x, y in boxes[:, :2]]
    expected = {str(t) for t, (x, y), d in zip(ann.track_tokens, boxes[:, :2], near_path, strict=True)
                if (abs(x) <= PLANNING_RANGE_M and abs(y) <= PLANNING_RANGE_M) or d <= PATH_MARGIN_M}
    assert set(tracks) == expected and 0 < len(tracks) < len(ann.track_tokens)  # the scene has agents beyond it
    distances = [c.distance_m for c in found]
    assert distances == sorted(distances)
    first = found[0]
    row = list(ann.track_tokens).index(first.target)
    assert first.edit == RemoveAgent(first.target) and first.kind == KIND_AGENT
    assert first.agent_class == str(ann.names[row])
    assert first.distance_m == pytest.approx(math.hypot(*boxes[row, :2]))
    assert first.detail.startswith(f"{ann.names[row]}, {first.distance_m:.1f} m ")
    np.testing.assert_array_equal(first.box_ego, boxes[row])
    # a plan that runs past the square brings agents near its end in
    far_path = _straight(80.0)
    far = {c.target for c in agents_in_range(scene, far_path)}
    beside_end = {str(t) for t, (x, y) in zip(ann.track_tokens, boxes[:, :2], strict=True)
                  if x > PLANNING_RANGE_M and math.hypot(x - 80.0, y) <= PATH_MARGIN_M}
    assert beside_end <= far


def test_lights_on_the_route_are_flipped_and_every_other_command_tried(scene: Scene) -> None:
    states = light_states(scene)
    assert set(states) == set(light_connectors(scene)) and states  # the junction has lights
    route = {next(iter(states))}
    candidates = candidate_edits(scene, route, _straight())
    lights = [c for c in candidates if c.kind == KIND_LIGHT]
    connector = next(iter(route))
    assert [c.edit for c in lights] == [SetLight(connector, not states[connector])]
    assert "on-route light" in lights[0].detail
    unknown = [c for c in candidate_edits(scene, None, _straight()) if c.kind == KIND_LIGHT]
    assert {c.target for c in unknown} == set(states) and all("route unknown" in c.detail for c in unknown)
    commands = [c.edit for c in candidates if c.kind == KIND_COMMAND]
    current = scene.current_frame.ego.command
    assert current is DrivingCommand.STRAIGHT
    assert commands == [SetCommand(DrivingCommand.LEFT), SetCommand(DrivingCommand.RIGHT)]
    kinds = [c.kind for c in candidates]
    assert kinds == sorted(kinds, key=[KIND_AGENT, KIND_LIGHT, KIND_COMMAND].index)  # agents, lights, commands


def _summary(x_end: float, failing: tuple[tuple[str, int], ...] = (), goal: tuple[float, float] = (16.0, 0.0),
             score: float | None = 1.0) -> PlanSummary:
    return PlanSummary(_straight(x_end), np.array(goal), score, failing)


def _candidate(name: str) -> Candidate:
    return Candidate(RemoveAgent(name), KIND_AGENT, name, "vehicle")


def test_an_outcome_records_ade_goal_shift_score_change_and_verdicts() -> None:
    before = _summary(16.0, (("nc", 23), ("ttc", 30)), score=0.0)
    after = _summary(8.0, (("ttc", 12),), goal=(8.0, 0.0), score=0.4)
    outcome = edit_outcome(_candidate("a"), before, after, 0.5)
    assert outcome.ade_m == pytest.approx(np.mean(np.linspace(1.0, 8.0, 8)))
    assert outcome.goal_shift_m == pytest.approx(8.0) and outcome.delta_score == pytest.approx(0.4)
    assert outcome.verdict == "NC fails at 2.3 s → passes; TTC fails at 3.0 s → fails at 1.2 s"
    assert outcome.tier == 0 and outcome.verdict_changed
    assert verdict_text(_summary(16.0), _summary(16.0, (("dac", 5),)))[0] == "DAC passes → fails at 0.5 s"
    assert verdict_text(_summary(16.0), _summary(16.0)) == ("all pass", 4)
    assert verdict_text(before, _summary(16.0, (("nc", 23), ("ttc", 30)))) == (
        "NC fails at 2.3 s → still fails at 2.3 s; TTC fails at 3.0 s → still fails at 3.0 s", 4)
    assert verdict_text(before, _summary(16.0, (("nc", 14), ("ttc", 30)))) == (  # the collision comes earlier
        "NC fails at 2.3 s → fails at 1.4 s; TTC fails at 3.0 s → still fails at 3.0 s", 3)
    assert verdict_text(before, _summary(16.0, (("dac", 31),))) == (  # the collision traded for leaving the road
        "NC fails at 2.3 s → passes; TTC fails at 3.0 s → passes; DAC passes → fails at 3.1 s", 1)


def test_ranking_puts_the_logged_failure_passing_first_then_verdict_changes_then_ade() -> None:
    before = _summary(16.0, (("nc", 23), ("ttc", 30)), score=0.0)
    same = _summary(16.0, (("nc", 23), ("ttc", 30)), score=0.0)
    outcomes = [
        edit_outcome(_candidate("no_change"), before, same, 0.1),
        edit_outcome(_candidate("big_ade"), before, _summary(4.0, (("nc", 23), ("ttc", 30)), score=0.0), 0.1),
        failed_outcome(_candidate("error"), "EditError: no such agent", 0.1),
        edit_outcome(_candidate("other_verdict"), before, _summary(15.0, (("nc", 23),), score=0.0), 0.1),
        edit_outcome(_candidate("cause_small_ade"), before, _summary(15.5, (("ttc", 30),), score=0.5), 0.1),
        edit_outcome(_candidate("cause_larger_ade"), before, _summary(14.0, (), score=1.0), 0.1),
        edit_outcome(_candidate("small_ade"), before, _summary(15.0, (("nc", 23), ("ttc", 30)), score=0.0), 0.1),
        edit_outcome(_candidate("failure_moves"), before, _summary(16.0, (("nc", 9), ("ttc", 30)), score=0.0), 0.1),
        edit_outcome(_candidate("cause_traded"), before, _summary(2.0, (("dac", 20),), score=0.0), 0.1),
    ]
    ranked = [o.candidate.target for o in rank_outcomes(outcomes)]
    assert ranked == ["cause_larger_ade", "cause_small_ade", "cause_traded", "other_verdict", "failure_moves",
                      "big_ade", "small_ade", "no_change", "error"]
    # equal tier and ADE: the larger score change first, then the candidate order
    a = edit_outcome(_candidate("a"), before, _summary(15.0, (("nc", 23), ("ttc", 30)), score=0.0), 0.1)
    b = edit_outcome(_candidate("b"), before, _summary(15.0, (("nc", 23), ("ttc", 30)), score=0.3), 0.1)
    c = edit_outcome(_candidate("c"), before, _summary(15.0, (("nc", 23), ("ttc", 30)), score=0.0), 0.1)
    assert [o.candidate.target for o in rank_outcomes([a, b, c])] == ["b", "a", "c"]


def test_the_table_names_each_edit_and_the_pass_cost() -> None:
    before = _summary(16.0, (("nc", 23),), score=0.0)
    candidate = Candidate(RemoveAgent("1a2b3c4d5e6f7a8b"), KIND_AGENT, "1a2b3c4d5e6f7a8b", "vehicle, 9.5 m ahead",
                          "vehicle", 9.5)
    light = Candidate(SetLight("1094", False), KIND_LIGHT, "1094", "on-route light red → green")
    outcomes = rank_outcomes([edit_outcome(light, before, before, 0.4),
                              edit_outcome(candidate, before, _summary(12.0, (), score=1.0), 0.6)])
    report = SensitivityReport("tok", "v1.1", "PDMS", before, tuple(outcomes), 3.0, 1.0)
    table = report.markdown()
    assert report.per_edit_seconds == pytest.approx(0.5)
    assert "Pass: 3.0 s, 0.50 s per edit (logged plan 1.0 s)." in table
    assert "| 1 | remove | `1a2b3c4d5e6f7a8b` | vehicle, 9.5 m ahead | 2.25 | 0.00 | +1.000 | NC fails at 2.3 s → " \
           "passes | 0.60 |" in table
    assert "| 2 | light | `1094` | on-route light red → green | 0 | 0.00 | +0.000 | NC fails at 2.3 s → still " \
           "fails at 2.3 s | 0.40 |" in table
    assert "(1 more edits not shown)" in report.markdown(top=1)
    assert report.headline().startswith("top edit: remove agent 1a2b3c4d5e6f7a8b (vehicle, 9.5 m ahead)")


def test_the_demo_world_can_render_only_the_cameras_the_model_reads(edit_world: EditWorld, scene: Scene) -> None:
    full, _ = sensor_editor_for(edit_world.root, "demo", scene)
    assert isinstance(full, DemoWorldSensors) and full.cameras is None
    strip = DemoWorldSensors(full.log, full.frame_index, cameras=STRIP_CAMERAS)
    track = agents_in_range(scene)[0].target
    edits = SceneEdits((RemoveAgent(track),))
    all_cameras = apply_edits(scene, edits, full).scene.current_frame
    some = apply_edits(scene, edits, strip).scene.current_frame
    assert set(some.cameras) == set(all_cameras.cameras) == set(scene.current_frame.cameras)
    for name, camera in some.cameras.items():  # the model's cameras as the full render draws them, the rest logged
        source = all_cameras if name in STRIP_CAMERAS else scene.current_frame
        assert camera.image_bytes == source.cameras[name].image_bytes, name
    np.testing.assert_array_equal(some.lidar.points, all_cameras.lidar.points)
