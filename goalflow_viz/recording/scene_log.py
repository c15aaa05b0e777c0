"""The one logging path: a `PlannedScene` streamed to a Rerun recording, stream by stream.

A batch recording (`replan=None`) and an interactive one differ only in the timeline they stamp. In an interactive
recording the scene's streams (sensors, BEV, goal maps, warnings) are stamped at `replan` 0, so they stay visible
while a reviewer scrubs through the re-plans, and each plan's streams at its own `replan` index; per-frame
animations (agent and ego boxes) stay on `frame` alone. A re-plan of a scene already logged adds only its plan
(`log_replanned_scene`).
"""

from __future__ import annotations

import time

import rerun as rr

from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING
from goalflow_viz.planned_scene import (
    SAMPLE_METRIC_NAMES,
    PlannedScene,
    comparison_markdown,
    metric_rows,
    output_metrics,
    param_differences,
    why_failed_line,
)
from goalflow_viz.recording import blueprint, paths, streams
from goalflow_viz.recording.summary import recording_name, recording_properties, summary_markdown

SCENE_STREAMS_REPLAN = 0  # the `replan` index an interactive recording stamps the scene's streams at


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


def log_scene_header(rec: rr.RecordingStream, planned: PlannedScene, *, interactive: bool) -> None:
    """The layout, the recording's name and properties, and the static set-up."""
    session, cameras = planned.session, tuple(planned.session.sensors.jpegs)
    if interactive:
        layout = blueprint.interactive_blueprint(cameras)
    else:
        layout = blueprint.build_blueprint(cameras, samples_by_outcome=planned.scores is not None)
    blueprint.send_blueprint(rec, layout)
    name = recording_name(session, planned.params) + (" · interactive" if interactive else "")
    streams.log_properties(rec, name, recording_properties(session, planned.params))
    streams.log_setup(rec)


def log_scene_streams(
    rec: rr.RecordingStream, planned: PlannedScene, *, replan: int | None, lidar_colour: str = "height"
) -> None:
    """What the model saw and encoded: warnings, ego, cameras, LiDAR, map, agents, BEV and the goal-score maps."""
    session, scene = planned.session, planned.scene
    frame_index, timestamp_us = streams.snapshot_time(scene)
    sensors, encoding = session.sensors, session.encoding

    def note(text: str) -> None:
        streams.log_text(rec, text, frame_index, timestamp_us, level="WARN", replan=replan)

    if session.model.random_weights:
        note(RANDOM_WEIGHTS_WARNING)
    if planned.metrics_note is not None and planned.metrics_note.startswith("metrics failed"):
        note(planned.metrics_note)
    if not scene.has_map:
        note(f"map missing: {scene.map_missing_reason}")
    for line in sensors.warnings:  # batch and interactive alike: the Log view lists every camera left out
        note(line)
    streams.log_ego(rec, scene)
    streams.log_cameras(rec, scene.current_frame.cameras, sensors.jpegs, frame_index, timestamp_us, replan=replan)
    if sensors.lidar is not None:
        streams.log_lidar(rec, sensors.lidar, frame_index, timestamp_us, lidar_colour, replan=replan)
        streams.log_lidar_histogram(rec, session.lidar_histogram, frame_index, timestamp_us, replan=replan)
    streams.log_map(rec, session.map_patch)
    streams.log_agents(rec, scene)
    streams.log_bev(rec, encoding, frame_index, timestamp_us, replan=replan)
    if encoding.goal_scores is not None:
        streams.log_goal_scores(rec, encoding.goal_scores, frame_index, timestamp_us, replan=replan)


def log_plan_streams(rec: rr.RecordingStream, planned: PlannedScene, *, replan: int | None) -> None:
    """What the model decided: goal markers, samples, chosen / shadow / output, their scores and the x_t steps."""
    result, encoding = planned.result, planned.encoding
    frame_index, timestamp_us = streams.snapshot_time(planned.scene)
    vocabulary = None if encoding.goal_scores is None else encoding.goal_scores.vocabulary
    streams.log_goal_markers(rec, result, vocabulary, encoding.ground_truth_goal, frame_index, timestamp_us,
                             replan=replan)
    streams.log_plan(rec, result, frame_index, timestamp_us, replan=replan)
    scores = planned.scores
    if scores is not None:
        if scores.num_samples:
            count, table = scores.num_samples, scores.scores
            sub = {name: getattr(table, name)[:count] for name in SAMPLE_METRIC_NAMES}
            labels = [f"sample {i}: {table.why_failed(i)}" for i in range(count)]
            streams.log_sample_outcomes(rec, result.samples, table.outcome[:count], sub, frame_index, timestamp_us,
                                        replan=replan, labels=labels)
        streams.log_trajectory_metrics(rec, metric_rows(scores.scores, scores.named),
                                       why_failed_line(scores.scores, scores.named, result.used_shadow),
                                       frame_index, timestamp_us, replan=replan)
    streams.log_denoise_steps(rec, result, frame_index, timestamp_us)
    decision = f"output = {'shadow' if result.used_shadow else 'chosen'}: {result.output_reason}"
    if replan is not None:  # each re-plan's line sits at its own index, so the Log view reads as the history
        stage = f" ({result.stage_label})" if result.provisional else ""
        decision = f"re-plan #{replan}{stage}: {decision}"
    streams.log_text(rec, decision, frame_index, timestamp_us, replan=replan)


def log_planned_scene(
    rec: rr.RecordingStream, planned: PlannedScene, *, replan: int | None = None, command_line: str = "",
    lidar_colour: str = "height",
) -> None:
    """Stream everything GoalFlow saw and decided for one planned scene to `rec`.

    `replan=None`: a batch recording, on `frame` / `timestamp` only. `replan=k`: an interactive recording whose
    scene streams are stamped at replan 0 and this plan at replan k. `lidar_colour`: "height" or "intensity".
    """
    start = time.perf_counter()
    interactive = replan is not None
    log_scene_header(rec, planned, interactive=interactive)
    log_scene_streams(rec, planned, replan=SCENE_STREAMS_REPLAN if interactive else None, lidar_colour=lidar_colour)
    log_plan_streams(rec, planned, replan=replan)
    if not interactive:  # a batch recording is logged once, and its summary says how long that took
        planned.session.timings_ms["logging"] = _ms(start)
    streams.log_summary(rec, summary_markdown(planned, command_line))


def log_replanned_scene(rec: rr.RecordingStream, planned: PlannedScene, *, replan: int, command_line: str) -> None:
    """A new plan of a scene `log_planned_scene` already logged into `rec`: its streams at `replan`, and the summary
    (static, replaced so it states the newest parameters)."""
    log_plan_streams(rec, planned, replan=replan)
    streams.log_summary(rec, summary_markdown(planned, command_line))




def log_compared_scenes(
    rec: rr.RecordingStream, plan_a: PlannedScene, plan_b: PlannedScene, *, label_a: str, label_b: str,
    command_line: str = "", lidar_colour: str = "height",
) -> None:
    """Two plans of one scene in one recording: plan A exactly as `log_planned_scene` logs it, plan B's output
    (and chosen) at `paths.PLAN_REFERENCE`, both plans' sub-metrics under `/metrics/a/...` and `/metrics/b/...`,
    and a summary that names both and tabulates the deltas. A batch recording (no `replan` timeline)."""
    log_planned_scene(rec, plan_a, command_line=command_line, lidar_colour=lidar_colour)
    frame_index, timestamp_us = streams.snapshot_time(plan_a.scene)
    streams.log_reference_plan(rec, plan_b.result, f"B: {label_b}", frame_index, timestamp_us)
    streams.set_frame_time(rec, frame_index, timestamp_us)
    for side, planned in zip(paths.COMPARE_SIDES, (plan_a, plan_b), strict=True):
        if planned.scores is None:
            continue
        for trajectory, row in metric_rows(planned.scores.scores, planned.scores.named).items():
            for metric, value in row.items():
                rec.log(paths.compare_metric(side, trajectory, metric), rr.Scalars(float(value)))
    table = comparison_markdown(f"A: {label_a}", output_metrics(plan_a.scores), f"B: {label_b}",
                                output_metrics(plan_b.scores), param_differences(plan_a.params, plan_b.params))
    which_b = "shadow" if plan_b.result.used_shadow else "chosen"
    compare = ["## Comparison (A/B)", "", f"- **A**: {label_a}: drawn as usual (`{paths.PLAN_OUTPUT}`)",
               f"- **B**: {label_b}: drawn in magenta at `{paths.PLAN_REFERENCE_OUTPUT}`; output = {which_b}, "
               f"{plan_b.result.output_reason}", "", table]
    streams.log_summary(rec, "\n".join(compare) + "\n" + summary_markdown(plan_a, command_line))
