"""v2.2 recordings draw the geometry behind the output's failing sub-metrics (issue 25): `/world/metrics_v22/...`
in the ego frame, projected into the cameras, and HC's signal plots; a v1.1 recording draws none of it.

The scene is the viz fixture (tests/viz/scene_fixture.py: four eastbound route lanes 10..13 across y in [-7, 7],
no intersection), its leftmost lane 13 (y in [3.5, 7]) under a red light in every frame. TinyPlanner drives
straight to an override goal 12 m left of the road, so the output crosses lane 13 (TLC), leaves the centerline
(LK) and every on-route lane (DDC)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import rerun as rr

from goalflow_core.data.types import Scene
from goalflow_core.metrics.comfort import COMFORT_BOUNDS, COMFORT_CHECK_NAMES
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.previous_frame import PreviousFrame
from goalflow_core.metrics.scoring import scoring_context_from_patches
from goalflow_core.metrics.v2.explain import explain, previous_output_poses
from goalflow_core.model.types import GoalSource, PlanParams
from goalflow_viz import model_source, palette
from goalflow_viz.geometry import SERIES_X_PER_S, SERIES_Y_PER_BOUND, footprint, lift, series_plot
from goalflow_viz.planned_scene import LoadedScene, plan_scene
from goalflow_viz.recording import blueprint, paths
from goalflow_viz.recording.batch import batch_replan
from goalflow_viz.recording.log_replan import log_replan
from goalflow_viz.replan import RecordingKind, Replan
from tests.viz import scene_fixture as sf
from tests.viz.replan_fixtures import TinyPlanner

V22 = MetricsConfig(version="v2.2", state_mode="interpolated")
V11 = MetricsConfig(state_mode="interpolated")
LEFT_OFF = PlanParams(samples=4, steps=1, sigma=0.01, goal_source=GoalSource.OVERRIDE, goal_override_xy=(30.0, 12.0),
                      shadow=False)
GEOMETRY = (paths.V22_TLC_CONNECTOR, paths.V22_TLC_EGO, paths.V22_INTERSECTIONS, paths.V22_LK_CORRIDOR,
            paths.V22_LK_RUN, paths.V22_DDC_OFF_ROUTE, paths.V22_DDC_WINDOW, paths.V22_TTC_EGO, paths.V22_TTC_AGENT,
            paths.V22_EC_OUTPUT, paths.V22_EC_PREVIOUS)


class _GivenPatchOnly:
    """A scene's map whose patch the test gives (the fixture has no GPKG): any query is a test error."""

    def query(self, *args: object, **kwargs: object) -> None:
        raise AssertionError("the test gives the map patch and the scoring context")


def _red_lane_13(scene: Scene) -> Scene:
    frames = [dataclasses.replace(f, traffic_lights=[("13", True)]) for f in scene.frames]
    return Scene(scene.metadata, frames, map=_GivenPatchOnly())


def _session(tmp_path, config: MetricsConfig) -> LoadedScene:
    scene = _red_lane_13(sf.make_scene(tmp_path / "scene"))
    model = model_source.LoadedPlanner(TinyPlanner(), "tiny", "tiny", False, 0.0)
    session = LoadedScene(scene, model, "hand-built scene", metrics_config=config)
    patch = sf.make_map_patch()  # the fixture scene has no GPKG: its patch, to draw and to score on
    session.__dict__["map_patch"] = patch
    context = scoring_context_from_patches(scene, patch, config=config)
    session.use_scoring_context(context)
    return session


def _record(tmp_path, config: MetricsConfig):
    session = _session(tmp_path, config)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=f"v22-geometry-{config.version}",
                             send_properties=False)
    stream = rec.binary_stream()
    planned = plan_scene(session, LEFT_OFF)
    log_replan(rec, batch_replan(planned, "goalflow-viz scene (test)"))
    return sf.Recording(stream.read(flush=True) or b"", tmp_path), planned


@pytest.fixture(scope="module")
def v22(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("v22_geometry"), V22)


def _colour(rec: sf.Recording, entity: str, column: str) -> tuple[int, int, int]:
    return tuple(int(rec.last(entity, column)[0]).to_bytes(4, "big")[:3])


def test_v22_recording_draws_what_fails_for_the_output(v22) -> None:
    rec, planned = v22
    scores, row = planned.scores.scores, planned.scores.named["output"]
    found = explain(planned.loaded.scoring_context.scene_context, scores, row)
    assert scores.tlc_step[row] >= 0 and scores.lk_step[row] >= 0 and scores.ddc_step[row] >= 0
    drawn = {entity for entity in GEOMETRY if entity in rec.entity_paths}
    expected = {paths.V22_TLC_CONNECTOR, paths.V22_TLC_EGO, paths.V22_LK_CORRIDOR, paths.V22_LK_RUN,
                paths.V22_DDC_OFF_ROUTE, paths.V22_DDC_WINDOW}
    if found.ttc is not None:
        expected |= {paths.V22_TTC_EGO} | ({paths.V22_TTC_AGENT} if found.ttc.agent_corners is not None else set())
    assert drawn == expected  # no intersections in this map, no previous frame: no EC overlap
    # TLC: the red lane's outline, in the ego frame, at the connector's colour, labelled with its step
    (outline,) = rec.last(paths.V22_TLC_CONNECTOR, "LineStrips3D:strips")
    xy = np.asarray(outline)[:, :2]
    np.testing.assert_allclose([xy[:, 0].min(), xy[:, 1].min(), xy[:, 0].max(), xy[:, 1].max()],
                               [-40.0, 3.5, 60.0, 7.0], atol=1e-4)
    assert _colour(rec, paths.V22_TLC_CONNECTOR, "LineStrips3D:colors") == palette.RED_LIGHT.colour
    label = rec.last(paths.V22_TLC_CONNECTOR, "LineStrips3D:labels")[0]
    assert "13" in label and f"step {int(scores.tlc_step[row])}" in label
    centre = rec.last(paths.V22_TLC_EGO, "Boxes3D:centers")[0]
    np.testing.assert_allclose(centre[:2], footprint(found.tlc.ego_corners)[0], atol=1e-4)
    # LK: the corridor band and the 20 counted centres of the failing run
    run = rec.last(paths.V22_LK_RUN, "Points3D:positions")
    assert len(run) == 20
    np.testing.assert_allclose(np.asarray(run)[:, :2], found.lk.run_centres, atol=1e-4)
    corridor = [np.asarray(s)[:, :2] for s in rec.last(paths.V22_LK_CORRIDOR, "LineStrips3D:strips")]
    widths = [strip[:, 1].max() - strip[:, 1].min() for strip in corridor]
    assert max(widths) == pytest.approx(1.0, abs=0.05)  # 0.5 m either side of a straight centerline
    # DDC: every off-route segment, and the failing window's
    assert len(rec.last(paths.V22_DDC_OFF_ROUTE, "LineStrips3D:strips")) == len(found.ddc.segments)
    window = rec.last(paths.V22_DDC_WINDOW, "LineStrips3D:strips")
    np.testing.assert_allclose(np.asarray(window)[:, :, :2], found.ddc.window_segments, atol=1e-4)
    assert _colour(rec, paths.V22_DDC_WINDOW, "LineStrips3D:colors") == palette.METRIC_FAILURE.colour


def test_hc_plots_are_drawn_exactly_when_hc_fails(v22) -> None:
    rec, planned = v22
    scores, row = planned.scores.scores, planned.scores.named["output"]
    plots = {paths.hc_signal(name) for name in COMFORT_CHECK_NAMES}
    if scores.hc_step[row] < 0:
        assert not plots & rec.entity_paths
        return
    assert plots <= rec.entity_paths
    for name in COMFORT_CHECK_NAMES:
        strips = rec.last(paths.hc_signal(name), "LineStrips2D:strips")
        assert len(strips) >= 5  # zero, now, the two bounds, (the past,) the plan


def test_v11_recording_has_no_v22_geometry(tmp_path) -> None:
    rec, planned = _record(tmp_path, V11)
    assert planned.scores.scores.version == "v1.1"
    assert not any(e.startswith((paths.METRICS_V22, paths.HC_SIGNALS)) for e in rec.entity_paths)
    assert paths.PLAN_OUTPUT in rec.entity_paths


def test_cameras_project_the_connectors_boxes_and_corridor() -> None:
    for entity in (paths.V22_TLC_CONNECTOR, paths.V22_TTC_EGO, paths.V22_TTC_AGENT, paths.V22_LK_CORRIDOR):
        assert entity in blueprint.CAMERA_OVERLAYS
    assert len(blueprint.hc_signals_tab().contents) == len(COMFORT_CHECK_NAMES)


def test_series_plot_scales_time_and_bounds() -> None:
    times = np.arange(-3, 5) * 0.1
    values = np.array([0.0, 0.5, 1.0, 2.0, 3.0, 5.0, -20.0, 0.0])
    plot = series_plot(times, values, COMFORT_BOUNDS["yaw_rate"], history_length=3)
    assert len(plot["history"]) == 4 and len(plot["plan"]) == 5  # joined at t = 0
    np.testing.assert_allclose(plot["plan"][0], [0.0, -2.0 / 0.95 * SERIES_Y_PER_BOUND], rtol=1e-6)
    np.testing.assert_allclose(plot["high"][:, 1], -SERIES_Y_PER_BOUND)  # y up in a y-down 2D view
    np.testing.assert_allclose(plot["low"][:, 1], SERIES_Y_PER_BOUND)
    np.testing.assert_allclose(plot["history"][0, 0], -0.3 * SERIES_X_PER_S)
    assert len(plot["violations"]) == 5  # 1.0, 2.0, 3.0, 5.0 and -20.0 are outside (-0.95, 0.95)
    assert plot["violations"][:, 1].max() <= 3 * SERIES_Y_PER_BOUND  # clipped at three bounds


def test_footprint_and_lift() -> None:
    corners = np.array([[3.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [3.0, -1.0]])
    centre, length, width, yaw = footprint(corners)
    np.testing.assert_allclose(centre, [1.0, 0.0])
    assert (length, width, yaw) == (4.0, 2.0, 0.0)
    assert lift(np.zeros((3, 2, 2)), 0.5).shape == (3, 2, 3)


def _turning(speed: float, yaw_rate: float) -> np.ndarray:
    """(8, 3) poses at 0.5 .. 4.0 s on a circle of `speed` / `yaw_rate` from the origin."""
    t = np.arange(1, 9) * 0.5
    radius, heading = speed / yaw_rate, yaw_rate * t
    return np.stack([radius * np.sin(heading), radius * (1 - np.cos(heading)), heading], axis=-1)


def test_ec_draws_both_plans_over_their_overlap(tmp_path) -> None:
    session = _session(tmp_path, V22)
    scene = session.scene
    before = scene.frames[scene.current_index - 1]  # 0.5 s earlier: 2 m behind, same heading
    previous = PreviousFrame(before.token, {"output": _turning(4.0, 0.6)}, np.array([4.0, 0.0]), np.zeros(2), 0.5)
    session.previous_frame = lambda params: previous  # what LoadedScene(split=) plans for the scene before
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="v22-ec", send_properties=False)
    stream = rec.binary_stream()
    planned = plan_scene(session, LEFT_OFF)
    log_replan(rec, batch_replan(planned, "goalflow-viz scene (test)"))
    read = sf.Recording(stream.read(flush=True) or b"", tmp_path)
    row = planned.scores.named["output"]
    assert planned.scores.scores.ec[row] == 0.0  # a left turn 0.5 s ago, a straight swerve now
    (current,) = read.last(paths.V22_EC_OUTPUT, "LineStrips3D:strips")
    (earlier,) = read.last(paths.V22_EC_PREVIOUS, "LineStrips3D:strips")
    assert len(current) == len(earlier) == 36  # 41 - round(0.5 / 0.1) states at the same times
    states = planned.scores.scores.states
    np.testing.assert_allclose(np.asarray(current)[:, :2], states.poses[row, :36, :2], atol=1e-4)
    expected = previous_output_poses(previous, np.array([-2.0, 0.0, 0.0]), V22.state_mode)[5:]
    np.testing.assert_allclose(np.asarray(earlier)[:, :2], expected[:, :2], atol=1e-3)
    assert np.asarray(earlier)[0, 0] == pytest.approx(expected[0, 0], abs=1e-3) and expected[0, 1] > 0.0
    assert _colour(read, paths.V22_EC_PREVIOUS, "LineStrips3D:colors") == palette.PREVIOUS_PLAN.colour


def test_an_interactive_recording_clears_the_geometry_once_scores_are_not_v22(tmp_path) -> None:
    session = _session(tmp_path, V22)
    session.use_scoring_context(scoring_context_from_patches(session.scene, session.map_patch, config=V11),
                                select=False)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="v22-interactive", send_properties=False)
    stream = rec.binary_stream()
    log_replan(rec, Replan(plan_scene(session, LEFT_OFF), RecordingKind.INTERACTIVE, index=1, reason="start"))
    session.metrics_config = V11  # the page's metrics-version switch
    log_replan(rec, Replan(plan_scene(session, LEFT_OFF), RecordingKind.INTERACTIVE, index=2, reason="version"),
               with_scene=False)
    read = sf.Recording(stream.read(flush=True) or b"", tmp_path)
    assert read.column(paths.V22_TLC_CONNECTOR, "LineStrips3D:strips")  # drawn at re-plan 1 ...
    for root in (paths.METRICS_V22, paths.HC_SIGNALS):  # ... and cleared, recursively, at re-plans 1 and 2
        clears = [(b.column(paths.TIMELINE_REPLAN).to_pylist(), b.column("Clear:is_recursive").to_pylist())
                  for b in read.batches[root] if "Clear:is_recursive" in b.schema.names]
        replans = sorted(r for indices, _ in clears for r in indices)
        assert replans == [1, 2] and all(v == [True] for _, flags in clears for v in flags), root
