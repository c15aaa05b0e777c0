"""The one logging path: a `Replan` streamed to a Rerun recording, one `streams` call per stream, in one pass.

`scene --save`, `record`, triage's worst scenes, the page's live recording and its saved snapshot all come here
(through `recording.sinks.RerunSink`). What they differ in is on the value: a batch re-plan (`RecordingKind.BATCH`)
is stamped on `frame` / `timestamp` only; an interactive one also at its `index` on the `replan` timeline, with the
scene's streams (sensors, BEV, goal maps, warnings) at replan 0 so they stay visible while a reviewer scrubs
through the re-plans. Per-frame animations (agent and ego boxes) stay on `frame` alone. Logging a later re-plan
of a scene whose streams the recording holds already passes `with_scene=False`.

A what-if plan (`Replan.edited`: a scene with `--edit`s or the page's edits applied) is logged from its edited scene
(the sensors, agents and map the model saw), with `log_whatif`'s marks beside it: the removed agents' ghosts, the
moved agents' logged boxes dashed, "cameras not edited" on logged images of an edited scene, one Log line per edit;
`_log_header` saves the edits as the `whatif` recording property.

Must run on the thread that logs: Rerun's time context is thread-local.

Adding a stream: write its `log_*` function in `recording/streams.py` (its entity path in `recording/paths.py`),
then call it once below, in `_log_scene_streams` (what the model saw) or `_log_plan_streams` (what it decided).
"""

from __future__ import annotations

import time

import numpy as np

from goalflow_core.geometry import global_to_local
from goalflow_core.metrics.pdm import VERSION_V2_2
from goalflow_core.metrics.previous_frame import OUTPUT
from goalflow_core.metrics.v2.explain import explain, previous_output_poses
from goalflow_core.model.plan_limits import param_scalars
from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING
from goalflow_viz.planned_scene import sample_metrics
from goalflow_viz.recording import blueprint, paths, sensitivity, streams, whatif
from goalflow_viz.recording.streams import Recording
from goalflow_viz.recording.summary import (
    decision_line,
    decision_markdown,
    recording_name,
    recording_properties,
    replan_summary_markdown,
    summary_markdown,
)
from goalflow_viz.replan import Replan

SCENE_STREAMS_REPLAN = 0  # the `replan` index an interactive recording stamps the scene's streams at


def log_replan(rec: Recording, replan: Replan, *, with_scene: bool = True, live: bool = False,
               scene_replan: int | None = None) -> None:
    """Stream what GoalFlow saw (`with_scene`: the recording does not hold this scene yet) and decided.

    `scene_replan` (interactive, with `with_scene`): the recording holds the scene already, but this re-plan was
    made on another version of it (a what-if edit, or the logged scene again after one): its streams are logged
    again at this `replan` index, without the layout, properties and start-up notes, so scrubbing the re-plans
    shows each one's own scene.

    `live`: this is the page's own recording, the last view of the re-plan: its latency gains `rerun` (this call)
    and `total` (widget event -> everything shown) before it is logged. A snapshot logs the figures as they are.
    """
    start = time.perf_counter()
    if with_scene:
        if scene_replan is None:
            _log_header(rec, replan)
        else:  # the property is static: it states the newest version of the scene (no edits: empty)
            _log_whatif_property(rec, replan, always=True)
        _log_scene_streams(rec, replan, scene_replan)
    _log_plan_streams(rec, replan)
    if not replan.interactive and with_scene:  # a batch recording is logged once; its summary says how long it took
        replan.planned.loaded.timings_ms["logging"] = (time.perf_counter() - start) * 1e3
    streams.log_summary(rec, summary_markdown(replan))  # static: replaced, so it states the newest plan
    sensitivity.log_sensitivity(rec, replan)  # `scene --sensitivity`: its table in the summary, agents coloured
    if replan.interactive:
        _log_replan_streams(rec, replan)
        if live:
            replan.latency.add("rerun", (time.perf_counter() - start) * 1e3)
            replan.latency.stages_ms["total"] = replan.latency.since_submitted_ms()
        streams.log_latency(rec, replan.latency.stages_ms, streams.scene_time(replan.scene, replan.index))


def _log_header(rec: Recording, replan: Replan) -> None:
    """The layout, the recording's name and properties, and the static set-up."""
    cameras = tuple(replan.planned.loaded.sensors.jpegs)
    scores = replan.scores
    metrics_v22 = scores is not None and scores.scores.version == VERSION_V2_2
    cameras_edited = not cameras_not_edited(replan)
    if replan.interactive:
        layout = blueprint.interactive_blueprint(cameras, metrics_v22=metrics_v22, cameras_edited=cameras_edited)
    else:
        layout = blueprint.build_blueprint(cameras, samples_by_outcome=scores is not None, metrics_v22=metrics_v22,
                                           cameras_edited=cameras_edited)
    blueprint.send_blueprint(rec, layout)
    streams.log_properties(rec, recording_name(replan), recording_properties(replan), replan.properties)
    _log_whatif_property(rec, replan)
    streams.log_setup(rec)


def _log_whatif_property(rec: Recording, replan: Replan, always: bool = False) -> None:
    """The `whatif` property of an edited scene (`always`: also of the logged one, with no edits)."""
    edited = replan.edited
    if edited is not None and edited.edits:
        streams.log_whatif_properties(rec, edited.edits.texts(), edited.edits.describe(), edited.sensor_note,
                                      edited.cameras_edited)
    elif always:
        streams.log_whatif_properties(rec, [], [], "sensors as logged", True)


def cameras_not_edited(replan: Replan) -> bool:
    """The plan's scene is edited but its cameras are the logged images (a real log): every camera says so."""
    edited = replan.edited
    return edited is not None and bool(edited.edits) and not edited.cameras_edited


def log_whatif(rec: Recording, replan: Replan, at: streams.StreamTime) -> None:
    """A what-if plan's marks: the removed agents' ghosts, the moved agents' logged boxes dashed, the ego's logged
    start, "cameras not edited" on logged images, and one Log line per edit. An interactive plan of the logged
    scene clears what an edited one drew; a batch recording of the logged scene logs nothing here."""
    edited = replan.edited
    if (edited is None or not edited.edits) and not replan.interactive:
        return
    streams.log_whatif(rec, whatif.whatif_overlay(edited), at, clear=replan.interactive)
    note = whatif.CAMERAS_NOT_EDITED_NOTE if cameras_not_edited(replan) else None
    streams.log_camera_notes(rec, replan.planned.loaded.sensors.jpegs, note, at, clear=replan.interactive)
    if edited is not None and edited.edits:
        for line in whatif.edit_lines(edited):
            streams.log_text(rec, line, at)
        streams.log_text(rec, f"what-if sensors: {edited.sensor_note}", at,
                         level="INFO" if edited.cameras_edited else "WARN")


def _notes(replan: Replan) -> list[str]:
    """The warnings every recording of this scene lists in its Log view."""
    loaded, scene, note = replan.planned.loaded, replan.scene, replan.planned.scores_note
    notes = [RANDOM_WEIGHTS_WARNING] if loaded.model.random_weights else []
    if note is not None and note.startswith("metrics failed"):
        notes.append(note)
    if not scene.has_map:
        notes.append(f"map missing: {scene.map_missing_reason}")
    return notes + list(loaded.sensors.warnings)  # batch and interactive alike: every camera left out


def _log_scene_streams(rec: Recording, replan: Replan, scene_replan: int | None = None) -> None:
    """What the model saw and encoded: warnings, ego, cameras, LiDAR, map, agents, BEV and the goal-score maps
    (at `scene_replan` when the scene is logged again, see `log_replan`)."""
    loaded, scene = replan.planned.loaded, replan.scene
    index = SCENE_STREAMS_REPLAN if scene_replan is None else scene_replan
    at = streams.scene_time(scene, index if replan.interactive else None)
    sensors, encoding = loaded.sensors, loaded.encoding
    for line in _notes(replan) if scene_replan is None else ():
        streams.log_text(rec, line, at, level="WARN")
    streams.log_ego(rec, scene)
    streams.log_cameras(rec, scene.current_frame.cameras, sensors.jpegs, at)
    if sensors.lidar is not None:
        streams.log_lidar(rec, sensors.lidar, replan.lidar_colour, at)
        streams.log_lidar_histogram(rec, loaded.lidar_histogram, at)
    streams.log_map(rec, loaded.map_patch)
    streams.log_agents(rec, scene, at.replan)
    log_whatif(rec, replan, at)
    streams.log_bev(rec, encoding, at)
    if encoding.goal_scores is not None:
        streams.log_goal_scores(rec, encoding.goal_scores, at)


def _log_plan_streams(rec: Recording, replan: Replan) -> None:
    """What the model decided: goal markers, samples, chosen / shadow / output, the reference, their scores and the
    x_t steps."""
    result, encoding, scores = replan.result, replan.planned.encoding, replan.scores
    at = streams.scene_time(replan.scene, replan.index if replan.interactive else None)
    vocabulary = None if encoding.goal_scores is None else encoding.goal_scores.vocabulary
    streams.log_goal_markers(rec, result, vocabulary, encoding.ground_truth_goal, at)
    streams.log_plan(rec, result, decision_markdown(result), at)
    if replan.reference is not None or replan.interactive:  # an unpinned page clears what it drew
        reference = replan.reference
        streams.log_reference_plan(rec, replan.reference_in_view(), "" if reference is None else reference.label,
                                   at)
    if scores is not None:
        if scores.num_samples:
            count, table = scores.num_samples, scores.scores
            sub = sample_metrics(table, count)
            labels = [f"sample {i}: {table.why_failed(i)}" for i in range(count)]
            streams.log_sample_outcomes(rec, result.samples, table.outcome[:count], sub, at, labels=labels)
        streams.log_trajectory_metrics(rec, replan.metric_rows(), replan.why_failed() or "", at)
    _log_metric_explanation(rec, replan, at)
    _log_compare_metrics(rec, replan, at)
    streams.log_denoise_steps(rec, result, at)
    streams.log_text(rec, decision_line(replan), at)


def _log_metric_explanation(rec: Recording, replan: Replan, at: streams.StreamTime) -> None:
    """v2.2 only: the geometry behind the output's failing sub-metrics (metrics.v2.explain), EC's overlap where
    the plan was scored against a previous frame."""
    scores, context = replan.scores, replan.planned.loaded.scoring_context
    if scores is None or context is None or scores.scores.version != VERSION_V2_2 or OUTPUT not in scores.named:
        if replan.interactive:  # the page may have switched from v2.2: what an earlier re-plan drew goes
            streams.clear_metric_explanation(rec, at)
        return
    row = scores.named[OUTPUT]
    previous = _previous_output(replan, context.config.state_mode) if scores.scores.ec[row] == 0.0 else (None, None)
    found = explain(context.scene_context, scores.scores, row, *previous)
    streams.log_metric_explanation(rec, found, at, clear_first=replan.interactive)


def _previous_output(replan: Replan, state_mode: str) -> tuple[np.ndarray | None, float | None]:
    """The previous frame's simulated output in the current ego frame and the frames' interval (the previous scene
    planned again with this plan's parameters, as scoring did), when this scene's history holds that frame's
    pose; (None, None) otherwise."""
    previous = replan.planned.loaded.previous_frame(replan.params)
    if previous is None or OUTPUT not in previous.trajectories:
        return None, None
    scene = replan.scene
    frame = next((f for f in scene.frames if f.token == previous.token), None)
    if frame is None:
        return None, None
    pose = global_to_local(np.asarray(frame.ego.pose_global), scene.current_frame.ego.pose_global)
    return previous_output_poses(previous, pose, state_mode), previous.interval_s


def _log_compare_metrics(rec: Recording, replan: Replan, at: streams.StreamTime) -> None:
    """Both plans' sub-metrics side by side under `/metrics/a/...` and `/metrics/b/...` when there is a
    reference."""
    if replan.reference is None:
        return
    for side, rows in zip(paths.COMPARE_SIDES, (replan.metric_rows(), replan.reference.metric_rows()), strict=True):
        if rows:
            streams.log_compare_metrics(rec, side, rows, at)


def _log_replan_streams(rec: Recording, replan: Replan) -> None:
    """What only an interactive re-plan has: every parameter as a scalar series, the final-score cloud under the
    plan's weights (the map goal selection ranked) and the re-plan's summary (with the latency so far)."""
    result, goal_scores = replan.result, replan.planned.encoding.goal_scores
    at = streams.scene_time(replan.scene, replan.index)
    if goal_scores is not None and result.goal_final_score is not None:
        # recoloured only: the scene's streams (replan 0, or this re-plan's own scene) hold the cloud's points
        streams.log_score_map(rec, "final", None, result.goal_final_score, at)
    streams.log_param_scalars(rec, param_scalars(result.params), at)
    streams.log_replan_summary(rec, replan_summary_markdown(replan), at)
