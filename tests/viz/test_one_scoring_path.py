"""One output trajectory gets identical numbers in the `.rrd` (read back with Rerun's reader), in
the interactive page's status and in an eval row, because all three call `metrics.scoring.score_plan`."""

from __future__ import annotations

import pytest
import rerun as rr

from goalflow_core.metrics.scoring import build_scoring_context
from goalflow_core.training.evaluate import metric_values
from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.model_source import load_planner
from goalflow_viz.planned_scene import named_scores, open_loaded_scene, output_metrics, plan_scene
from goalflow_viz.recording import paths
from goalflow_viz.recording.batch import batch_replan
from goalflow_viz.recording.log_replan import log_replan
from tests.viz.scene_fixture import Recording

EVAL_COLUMN = {"nc": "NC", "dac": "DAC", "ttc": "TTC", "ep": "EP", "comfort": "C", "pdms": "PDMS"}


@pytest.fixture(scope="module")
def planned(small_split, tmp_path_factory):
    data_root, split, maps_root = small_split
    opened = open_dataset(DataSpec(data_root, maps_root, split))
    scene_session = open_loaded_scene(opened, opened.dataset.tokens()[0], load_planner())
    params = scene_session.default_params(samples=16, steps=2, seed=3)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="one-scoring-path", send_properties=False)
    stream = rec.binary_stream()
    planned = plan_scene(scene_session, params)
    log_replan(rec, batch_replan(planned, "goalflow-viz scene (test)"))
    result = planned.result
    recording = Recording(stream.read(flush=True) or b"", tmp_path_factory.mktemp("one_scoring_path"))
    return scene_session, result, recording


def test_recording_page_and_eval_agree_on_the_output(planned):
    scene_session, result, recording = planned
    assert scene_session.scoring_context.reference is not None  # scored beside PDM-Closed, not a fallback
    page = output_metrics(named_scores(scene_session, result))
    evaluated = metric_values(result.output, build_scoring_context(scene_session.scene))
    recorded = {m: recording.last(paths.trajectory_metric("output", m), "Scalars:scalars")[0] for m in page}
    assert set(page) == set(EVAL_COLUMN)
    for metric, value in page.items():
        assert recorded[metric] == value, metric
        assert evaluated[EVAL_COLUMN[metric]] == value, metric


def test_a_row_does_not_depend_on_what_else_is_scored(planned):
    scene_session, result, _ = planned
    with_samples = scene_session.score(result, with_samples=True)
    named_only = scene_session.score(result, with_samples=False)
    assert with_samples.num_samples == len(result.samples) and named_only.num_samples == 0
    for name in named_only.named:
        assert with_samples.row(name) == named_only.row(name), name
