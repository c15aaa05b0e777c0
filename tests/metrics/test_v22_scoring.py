"""NAVSIM v2.2 scoring wired into the core (issue 25): MetricsConfig(version="v2.2") through the one scoring path.

The scenario map (tests/metrics/scenario.py): the ego lane 101 runs into lane connector 500 (x in [40, 60], the
route's roadblock connector 900), the lane beside it into connector 501.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import Scene
from goalflow_core.errors import InvalidParameter
from goalflow_core.metrics.observation import build_observation
from goalflow_core.metrics.pdm import MetricsConfig, PreviousPlan
from goalflow_core.metrics.scoring import build_scoring_context, score_plan, scoring_context_from_patches
from goalflow_core.metrics.v2.inputs import drop_overlapping_tracks, red_light_polygons
from tests.metrics.scenario import Agent, make_scene, straight

V22 = MetricsConfig(version="v2.2")
V22_NO_FILTER = MetricsConfig(version="v2.2", human_filter="off")


def with_traffic_lights(scene: Scene, lights: list[tuple[str, bool]]) -> Scene:
    """The scene with the same traffic-light statuses in every frame."""
    frames = [dataclasses.replace(frame, traffic_lights=list(lights)) for frame in scene.frames]
    return Scene(scene.metadata, frames)


def test_config_accepts_v22_and_checks_the_filter_mode():
    assert MetricsConfig(version="v2.2").human_filter == "recompute"
    MetricsConfig(version="v2.2", human_filter="columns_only")
    with pytest.raises(InvalidParameter):
        MetricsConfig(version="v2.2", human_filter="sometimes")


def test_red_light_statuses_are_held_for_five_steps():
    square = object()
    per_step = red_light_polygons([[("7", False)], [("7", True)], [("7", True), ("8", True)]], {"7": square},
                                  num_states=12)
    assert [len(step) for step in per_step] == [0] * 5 + [1] * 5 + [1, 1]  # "8" is not on the route
    assert per_step[5] == (("7", square),)
    short = red_light_polygons([[("7", True)]], {"7": square}, num_states=7)
    assert [len(step) for step in short] == [1] * 5 + [0, 0]  # past the scene's frames: no status, nothing red


@pytest.mark.parametrize(("lights", "expected"), [
    ([("500", True)], 0.0),  # the ego's own connector is red: crossed
    ([("500", False)], 1.0),  # green
    ([("501", True)], 1.0),  # the neighbouring connector is red: not touched
    ([], 1.0),
])
def test_traffic_light_compliance_of_a_red_on_route_connector(scenario_patch, lights, expected):
    scene = with_traffic_lights(make_scene([], ego_speed=12.0), lights)
    context = scoring_context_from_patches(scene, scenario_patch, config=V22_NO_FILTER)
    plan = score_plan(context, {"go": straight(12.0), "stop": np.zeros((8, 3))})
    go = plan.row("go")
    assert go["tlc"] == expected
    assert plan.row("stop")["tlc"] == 1.0  # never reaches x = 40
    if expected == 0.0:
        # The front bumper (4.049 m ahead of the rear axle) reaches x = 40 at about 3 s.
        assert 28 <= go["tlc_step"] <= 32
        assert go["epdms"] == 0.0 and go["pdms"] == 0.0
        assert "TLC=0" in plan.why_failed("go") and "'500'" in plan.why_failed("go")
    else:
        assert go["tlc_step"] == -1


def test_red_light_failure_of_the_human_is_rescued_by_the_filter(scenario_patch):
    scene = with_traffic_lights(make_scene([], ego_speed=12.0), [("500", True)])
    filtered = score_plan(scoring_context_from_patches(scene, scenario_patch, config=V22), {"go": straight(12.0)})
    assert filtered.row("go")["tlc"] == 1.0  # the logged human crosses the same red connector
    assert filtered.row("go")["rescued"] == "tlc"
    assert "rescued tlc" in filtered.why_failed("go")


def test_log_replay_drops_an_agent_overlapping_the_ego_at_t0(scenario_patch):
    inside = Agent("inside", x=2.0, y=0.0, vx=8.0)  # overlaps the ego box now, drives along with it
    ahead = Agent("ahead", x=30.0, y=0.0)  # parked ahead: kept
    scene = make_scene([inside, ahead], ego_speed=8.0)
    v11 = score_plan(scoring_context_from_patches(scene, scenario_patch), {"go": straight(8.0)})
    assert v11.row("go")["nc"] == 0.0 and v11.scores.nc_track[0] == "inside"
    context = scoring_context_from_patches(scene, scenario_patch, config=V22_NO_FILTER)
    assert context.scene_context.dropped_track_tokens == ("inside",)
    assert context.scene_context.observation.track_tokens == ("ahead",)
    assert context.scene_context.observation.num_times == 41  # v2.2's 4 s observation
    v22 = score_plan(context, {"go": straight(8.0)})
    assert v22.scores.nc_track[0] != "inside"


def test_drop_overlapping_tracks_keeps_a_track_that_overlaps_only_later():
    from goalflow_core.data.types import Annotations

    def annotations(tokens, xs):
        boxes = np.array([[x, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0] for x in xs]).reshape(-1, 7)
        return Annotations(boxes, np.array(["vehicle"] * len(xs), dtype=object), np.zeros((len(xs), 3)),
                           list(tokens), [f"i-{t}" for t in tokens])

    frames = [annotations(["a", "b"], [1.0, 40.0]), annotations(["b", "c"], [40.0, 1.0]),
              annotations(["c", "d"], [1.0, 2.0])]
    obs = build_observation(np.array([0.0, 0.5, 1.0]), frames, horizon_s=4.0)
    kept, dropped = drop_overlapping_tracks(obs)
    # "c" overlaps from 0.5 s on only; "d", seen once, is held static at every time, t = 0 included, as NAVSIM's
    # interpolation holds a single observation, so the log-replay policy drops it too.
    assert dropped == ("a", "d")
    assert kept.track_tokens == ("b", "c")


def test_v22_scores_a_small_split_end_to_end(small_split):
    data_root, split, maps_root = small_split
    dataset = NavsimDataset(data_root, split, maps_root=maps_root)
    token = sorted(dataset.tokens())[0]
    scene = dataset.load_scene(token)
    context = build_scoring_context(scene, V22)
    assert context.scene_context.history is not None and len(context.scene_context.history) in (13, 14, 15)
    human = scene.future_trajectory(8).astype(np.float32)
    speed = float(np.hypot(*scene.current_frame.ego.velocity_ego))
    plan = score_plan(context, {"human": human, "cv": straight(speed)})
    for name in ("human", "cv"):
        row = plan.row(name)
        assert row["version"] == "v2.2"
        for key in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "epdms"):
            assert 0.0 <= row[key] <= 1.0
        assert np.isnan(row["ec"]) and row["epdms"] == row["pdms"]
        assert "EPDMS v2.2" in plan.why_failed(name)
    # EC from the previous frame's plan: the same plan 0.5 s earlier (a 36-state overlap), EPDMS then / 16.
    previous = PreviousPlan.of(plan.scores.states, plan.named["human"], 0.5)
    with_ec = score_plan(context, {"human": human}, previous_plan=previous).row("human")
    assert with_ec["ec"] in (0.0, 1.0)
    # v1.1 stays as it was: no v2.2 keys in its rows.
    v11 = score_plan(build_scoring_context(scene), {"human": human}).row("human")
    assert "tlc" not in v11 and v11["version"] == "v1.1"


def test_pdm_closed_picks_its_proposal_with_the_v22_scorer(scenario_patch):
    scene = with_traffic_lights(make_scene([], ego_speed=12.0), [("500", True)])
    context = scoring_context_from_patches(scene, scenario_patch, config=V22_NO_FILTER)
    reference = context.reference_scores
    assert reference is not None and reference.version == "v2.2"
    assert reference.tlc[0] == 1.0  # PDM-Closed stops before the red connector
    assert context.reference_progress_m == pytest.approx(
        reference.ep_raw_m[0] * reference.nc[0] * reference.dac[0] * reference.ddc[0] * reference.tlc[0])
    assert len(context.reference.proposal_scores) > 1 and context.reference.proposal_scores.max() <= 1.0
