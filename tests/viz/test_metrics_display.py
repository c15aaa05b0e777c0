"""The batch recording of a hand-built scene whose output is known to leave the road, read back
with RrdReader: samples by outcome (coloured, one entity per group, metrics per strip), the chosen / shadow / human
sub-scores as scalars and in the summary, the "why did it fail" line, and `--no-metrics`."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import score_plan, scoring_context_from_patches
from goalflow_core.model.types import GoalSource, PlanParams
from goalflow_viz import model_source, palette, planned_scene
from goalflow_viz.planned_scene import LoadedScene, plan_scene
from goalflow_viz.recording import paths
from goalflow_viz.recording.batch import batch_replan
from goalflow_viz.recording.log_replan import log_replan
from tests.viz import scene_fixture as sf
from tests.viz.replan_fixtures import TinyPlanner

SAMPLES = 16
# TinyPlanner drives straight from the ego to the goal: (30, -20) is 13 m beyond the fixture road's |y| < 7 m edge.
OFF_ROAD = PlanParams(samples=SAMPLES, steps=2, sigma=0.05, goal_source=GoalSource.OVERRIDE,
                      goal_override_xy=(30.0, -20.0), shadow=True, shadow_threshold=100.0)


def _scene_session(tmp_path) -> LoadedScene:
    scene = sf.make_scene(tmp_path / "scene")
    model = model_source.LoadedPlanner(TinyPlanner(), "tiny", "tiny", False, 0.0)
    scene_session = LoadedScene(scene, model, "hand-built scene")
    patch = sf.make_map_patch()  # the fixture scene has no GPKG; give its patch, to draw and to score on
    scene_session.__dict__["map_patch"] = patch
    # Unsimulated states: the fixture's geometry (every sample leaves the road before it meets an agent) is laid
    # out for the poses as planned; the LQR default rounds the turn into the oncoming agent at y = -3.5 first.
    scene_session.use_scoring_context(scoring_context_from_patches(
        scene, patch, config=MetricsConfig(state_mode="interpolated")))
    return scene_session


def _record(tmp_path, with_metrics: bool) -> tuple[sf.Recording, LoadedScene, object]:
    scene_session = _scene_session(tmp_path)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="metrics-display", send_properties=False)
    stream = rec.binary_stream()
    planned = plan_scene(scene_session, OFF_ROAD, with_metrics=with_metrics)
    log_replan(rec, batch_replan(planned, "goalflow-viz scene (test)"))
    result = planned.result
    data = stream.read(flush=True) or b""
    return sf.Recording(data, tmp_path), scene_session, result


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("metrics_display"), True)


def _alone(scene_session: LoadedScene, trajectory: np.ndarray):
    """The trajectory scored on its own (rows never depend on what else is scored)."""
    return score_plan(scene_session.scoring_context, {"alone": trajectory}).scores


def test_samples_are_coloured_by_outcome_in_separate_toggleable_groups(recorded):
    rec, scene_session, result = recorded
    groups = {o: rec.last(paths.plan_outcome(o), "LineStrips3D:strips")
              for o in paths.OUTCOMES if rec.column(paths.plan_outcome(o), "LineStrips3D:strips")}
    assert sum(len(strips) for strips in groups.values()) == SAMPLES
    assert "off_road" in groups  # every sample heads to a goal 13 m off the road
    for outcome in groups:
        r, g, b, a = palette.OUTCOME_COLOURS[outcome]
        assert rec.last(paths.plan_outcome(outcome), "LineStrips3D:colors") == [(r << 24) | (g << 16) | (b << 8) | a]
    for outcome in set(paths.OUTCOMES) - set(groups):  # empty groups are cleared, not left stale
        assert paths.plan_outcome(outcome) not in rec.entity_paths or not rec.column(
            paths.plan_outcome(outcome), "LineStrips3D:strips")
    assert {paths.plan_outcome(o).rsplit("/", 1)[0] for o in groups} == {paths.PLAN_OUTCOMES}


def test_each_strip_carries_its_metrics_for_hovering(recorded):
    rec, scene_session, result = recorded
    entity = paths.plan_outcome("off_road")
    index = rec.last(entity, "sample_index")
    labels = rec.last(entity, "LineStrips3D:labels")
    assert len(labels) == len(index) == len(rec.last(entity, "LineStrips3D:strips"))
    assert rec.last(entity, "LineStrips3D:show_labels") == [False]  # shown on hover, not painted over the view
    dac, dac_step = rec.last(entity, "dac"), rec.last(entity, "dac_step")
    for k, i in enumerate(index):
        alone = _alone(scene_session, result.samples[i])
        assert dac[k] == 0.0 and dac_step[k] == alone.dac_step[0] > 0
        assert labels[k].startswith(f"sample {i}: ") and f"DAC=0 at step {alone.dac_step[0]}" in labels[k]
    for name in planned_scene.SAMPLE_METRIC_NAMES:
        assert len(rec.last(entity, name)) == len(index), name


def test_chosen_shadow_and_human_sub_scores_are_scalars_and_in_the_summary(recorded):
    rec, scene_session, result = recorded
    summary = rec.last(paths.SUMMARY, "TextDocument:text")[0]
    for trajectory in ("output", "chosen", "shadow", "human"):
        for metric in planned_scene.TRAJECTORY_METRIC_NAMES:
            values = rec.column(paths.trajectory_metric(trajectory, metric), "Scalars:scalars")
            assert len(values) == 1, (trajectory, metric)
        assert f"| {trajectory} |" in summary
    scalar = lambda t, m: rec.last(paths.trajectory_metric(t, m), "Scalars:scalars")[0]  # noqa: E731
    assert scalar("chosen", "dac") == 0.0 and scalar("output", "dac") == 0.0 and scalar("chosen", "pdms") == 0.0
    assert scalar("shadow", "dac") == _alone(scene_session, result.shadow).dac[0]
    assert scalar("human", "nc") == 1.0 and scalar("human", "dac") == 1.0  # the human drives straight in lane
    assert 0.0 < scalar("human", "pdms") <= 1.0


def test_why_did_it_fail_names_the_first_failing_sub_metric_and_step(recorded):
    rec, scene_session, result = recorded
    assert not result.used_shadow
    alone = _alone(scene_session, result.output)
    first_step, first_text = alone.failures(0)[0]
    assert alone.dac[0] == 0.0 and first_step <= alone.dac_step[0]
    why = rec.last(paths.METRICS_WHY_FAILED, "TextDocument:text")[0]
    assert why.startswith("Why (output = chosen): ") and first_text in why
    assert why in rec.last(paths.SUMMARY, "TextDocument:text")[0]


def test_no_metrics_logs_no_outcome_groups_and_says_so(tmp_path):
    rec, _, _ = _record(tmp_path, with_metrics=False)
    assert not any(e.startswith((paths.PLAN_OUTCOMES, paths.METRICS)) for e in rec.entity_paths)
    assert "turned off (--no-metrics)" in rec.last(paths.SUMMARY, "TextDocument:text")[0]
    assert len(rec.last(paths.PLAN_SAMPLES, "LineStrips3D:strips")) == SAMPLES  # the plain batch is still there
