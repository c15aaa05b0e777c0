"""metrics.v2.explain: the geometry behind each v2.2 sub-metric of one trajectory, on the scenario map
(tests/metrics/scenario.py: the ego lane 101 (y in [-1.75, 1.75]) runs into the route's connector 500 in the
intersection x in [40, 60]; lanes 201 / 202 (y > 1.75) are oncoming, off the route)."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import score_plan, scoring_context_from_patches
from goalflow_core.metrics.v2.explain import (
    box_corners,
    corridor,
    ec_overlap,
    explain,
    lane_keeping_run,
    off_route_steps,
)
from tests.metrics.scenario import Agent, make_scene, straight
from tests.metrics.test_v22_scoring import with_traffic_lights

V22 = MetricsConfig(version="v2.2", human_filter="off")


def lateral(speed: float, y: float) -> np.ndarray:
    """(8, 3) poses at 0.5 .. 4.0 s: forward at `speed`, `y` metres to the left from the first pose on."""
    poses = straight(speed)
    poses[:, 1] = y
    return poses


def scored(patch, scene, trajectories, config=V22):
    context = scoring_context_from_patches(scene, patch, config=config)
    return context, score_plan(context, trajectories)


def test_tlc_draws_the_red_connector_the_ego_meets(scenario_patch):
    scene = with_traffic_lights(make_scene([], ego_speed=12.0), [("500", True)])
    context, plan = scored(scenario_patch, scene, {"go": straight(12.0), "stop": np.zeros((8, 3))})
    go = explain(context.scene_context, plan.scores, plan.named["go"])
    assert go.tlc is not None and go.tlc.connector_id == "500" and go.tlc.shown == 0.0
    assert go.tlc.step == plan.row("go")["tlc_step"]
    np.testing.assert_allclose(go.tlc.polygon.bounds, (40.0, -1.75, 60.0, 1.75), atol=1e-6)
    assert go.tlc.ego_corners.shape == (4, 2) and go.tlc.ego_corners[:, 0].max() >= 40.0 - 1e-6  # front reaches it
    assert explain(context.scene_context, plan.scores, plan.named["stop"]).tlc is None


def test_tlc_also_draws_the_other_red_connectors_met(scenario_patch):
    # Centred on the lane line y = -1.75 the ego box overlaps both connectors, 500 and 501, both red.
    scene = with_traffic_lights(make_scene([], ego_speed=12.0), [("500", True), ("501", True)])
    context, plan = scored(scenario_patch, scene, {"between": lateral(12.0, -1.75)})
    found = explain(context.scene_context, plan.scores, 0)
    assert found.tlc is not None
    met = {found.tlc.connector_id: found.tlc.step, **{cid: step for step, cid, _ in found.tlc.later}}
    assert set(met) == {"500", "501"} and min(met.values()) == found.tlc.step
    bounds = {cid: poly.bounds for _, cid, poly in found.tlc.later}
    other = next(iter(bounds))
    expected = (40.0, -1.75, 60.0, 1.75) if other == "500" else (40.0, -5.25, 60.0, -1.75)
    np.testing.assert_allclose(bounds[other], expected, atol=1e-6)


def test_lk_run_is_the_twenty_counted_steps_that_failed(scenario_patch):
    context, plan = scored(scenario_patch, make_scene([], ego_speed=8.0), {"off": lateral(8.0, 1.2),
                                                                          "keep": straight(8.0)})
    off = explain(context.scene_context, plan.scores, plan.named["off"])
    step = plan.row("off")["lk_step"]
    assert plan.row("off")["lk"] == 0.0 and step >= 19
    assert off.lk is not None and off.lk.step == step
    np.testing.assert_array_equal(off.lk.run_steps, np.arange(step - 19, step + 1))  # no intersection on the way
    assert (np.abs(off.lk.run_centres[:, 1]) > 0.5).all()
    minx, miny, maxx, maxy = off.lk.corridor.bounds
    assert miny == pytest.approx(-0.5, abs=1e-6) and maxy == pytest.approx(0.5, abs=1e-6)  # centerline y = 0
    assert minx >= -16.0 and maxx <= 8.0 * 4 + 1.5 + 15.0 + 1e-6  # kept near the path
    keep = explain(context.scene_context, plan.scores, plan.named["keep"])
    assert keep.lk is None and keep.empty


def test_lane_keeping_run_skips_intersection_steps():
    deviation = np.array([0.0, 0.9, 0.9, 0.0, 0.9, 0.9, 0.9])
    skip = np.array([False, False, False, True, False, False, False])
    np.testing.assert_array_equal(lane_keeping_run(deviation, skip, 6, required=5), [1, 2, 4, 5, 6])
    np.testing.assert_array_equal(lane_keeping_run(deviation, skip, 6, required=2), [5, 6])


def test_ddc_windows_are_the_off_route_segments(scenario_patch):
    context, plan = scored(scenario_patch, make_scene([], ego_speed=8.0), {"wrong_way": lateral(8.0, 3.5)})
    row = plan.named["wrong_way"]
    found = explain(context.scene_context, plan.scores, row)
    step = plan.row("wrong_way")["ddc_step"]
    assert plan.row("wrong_way")["ddc"] == 0.0 and found.ddc is not None
    assert found.ddc.window == (max(0, step - 10), step)
    assert len(found.ddc.segments) == len(found.ddc.segment_steps) > 0
    assert (found.ddc.segments[..., 1].min(axis=1) > -1e-9).all()  # heading into the oncoming lanes
    counted = found.ddc.segment_steps
    assert ((counted >= found.ddc.window[0]) & (counted <= step)).sum() == len(found.ddc.window_segments)
    assert found.ddc.window_m >= 6.0  # DDC = 0: at least 6 m off-route in one second
    lengths = np.linalg.norm(np.diff(found.ddc.segments, axis=1)[:, 0], axis=-1)
    assert (lengths > 0).all()


def test_off_route_steps_exclude_intersections_and_the_first_state():
    counted = off_route_steps(np.array([True, True, True, False]), np.array([False, True, False, False]))
    np.testing.assert_array_equal(counted, [False, False, True, False])


def test_intersections_are_drawn_where_they_exempt_a_deviation(scenario_patch):
    context, plan = scored(scenario_patch, make_scene([], ego_speed=14.0),
                           {"centred": straight(14.0), "offset": lateral(14.0, 1.0)})
    centred = explain(context.scene_context, plan.scores, plan.named["centred"])
    assert centred.intersections == ()  # enters the intersection, but on the centerline and on the route
    offset = explain(context.scene_context, plan.scores, plan.named["offset"])
    assert len(offset.intersections) == 1
    np.testing.assert_allclose(offset.intersections[0].bounds, (40.0, -5.25, 60.0, 8.75), atol=1e-6)


def test_ttc_boxes_of_the_first_failing_step(scenario_patch):
    parked = Agent("parked", x=30.0, y=0.0)
    context, plan = scored(scenario_patch, make_scene([parked], ego_speed=10.0), {"go": straight(10.0)})
    found = explain(context.scene_context, plan.scores, plan.named["go"])
    row = plan.row("go")
    assert row["ttc"] == 0.0 and found.ttc is not None
    assert found.ttc.step == row["ttc_step"] and found.ttc.track == "parked"
    assert found.ttc.agent_corners is not None
    np.testing.assert_allclose(found.ttc.agent_corners.mean(axis=0), [30.0, 0.0], atol=1e-6)
    assert found.ttc.future in (0, 3, 6, 9)
    assert found.ttc.projected_ego_corners[:, 0].max() >= found.ttc.ego_corners[:, 0].max()


def test_box_corners_are_fl_rl_rr_fr():
    corners = box_corners(np.array([1.0, 2.0, 0.0, 4.0, 2.0, 1.5, np.pi / 2]))
    np.testing.assert_allclose(corners, [[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]], atol=1e-12)


def test_hc_signals_are_what_the_scorer_bounded(scenario_patch):
    context, plan = scored(scenario_patch, make_scene([], ego_speed=12.0),
                           {"brake": np.zeros((8, 3)), "cruise": straight(12.0)})
    row = plan.named["brake"]
    assert plan.row("brake")["hc"] == 0.0
    found = explain(context.scene_context, plan.scores, row)
    hc = found.hc
    assert hc is not None and hc.history_length == len(context.scene_context.history) > 0
    assert len(hc.times_s) == hc.history_length + 41 and hc.times_s[hc.history_length] == 0.0
    assert hc.times_s[0] < 0.0
    checks = plan.scores.hc_checks[row]
    assert hc.failing == tuple(n for n, ok in zip(COMFORT_CHECK_NAMES, checks, strict=True) if not ok)
    assert "lon_acceleration" in hc.failing
    first = hc.first_failure["lon_acceleration"]
    low, _ = hc.bounds["lon_acceleration"]
    assert hc.values["lon_acceleration"][first] <= low
    assert explain(context.scene_context, plan.scores, plan.named["cruise"]).hc is None


def test_ec_overlap_pairs_the_same_times():
    current = np.stack([np.arange(41.0), np.zeros(41), np.zeros(41)], axis=-1)
    previous = current + np.array([5.0, 0.0, 0.0])
    overlap = ec_overlap(current, previous, 0.5)
    assert overlap.offset == 5 and overlap.current.shape == overlap.previous.shape == (36, 3)
    np.testing.assert_array_equal(overlap.current[0], current[0])
    np.testing.assert_array_equal(overlap.previous[0], previous[5])


def test_corridor_is_the_half_metre_band_near_the_path():
    from shapely.geometry import LineString

    band = corridor(LineString([(-100, 0), (100, 0)]), np.array([[0.0, 0.0], [10.0, 1.0]]), margin_m=5.0)
    np.testing.assert_allclose(band.bounds, (-5.0, -0.5, 15.0, 0.5), atol=1e-9)


def test_v11_scores_explain_nothing(scenario_patch):
    scene = make_scene([Agent("parked", x=30.0, y=0.0)], ego_speed=10.0)
    context, plan = scored(scenario_patch, scene, {"go": straight(10.0)}, config=MetricsConfig())
    assert explain(context.scene_context, plan.scores, 0).empty
