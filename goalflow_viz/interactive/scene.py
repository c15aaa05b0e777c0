"""What the interactive session needs of one scene, built on `session.SceneSession` (encode once, cached sensors and
map patch): the scene context logged into its recording, the output trajectory's metrics, the preview context.

Kept apart from `interactive.py` so the wiring module stays small; everything here runs on the re-plan worker.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from goalflow_core.errors import GoalflowError
from goalflow_core.metrics.scoring import PlanScores
from goalflow_core.model.types import PlanParams, PlanResult
from goalflow_viz.interactive.preview import PreviewContext, drivable_triangles
from goalflow_viz.recording import blueprint, paths, streams
from goalflow_viz.session import (
    RANDOM_WEIGHTS_WARNING,
    LoadedPlanner,
    SceneSession,
    metric_rows,
    recording_name,
    recording_properties,
    summary_markdown,
    why_failed_line,
)

SceneLogger = Callable[[rr.RecordingStream, SceneSession, PlanParams], None]
MetricsFn = Callable[[SceneSession, PlanResult], "PlanScores | None"]


def as_loaded_planner(planner: object) -> LoadedPlanner:
    """A `LoadedPlanner` as is; a bare planner (encode/plan) wrapped with what is known about it."""
    if isinstance(planner, LoadedPlanner):
        return planner
    config = getattr(planner, "config", None)
    return LoadedPlanner(planner, f"in-process {type(planner).__name__}", getattr(config, "name", "unknown"),
                         False, 0.0)


def interactive_blueprint(camera_names: tuple[str, ...]) -> rrb.Blueprint:
    """The batch layout as a "Scene" tab plus a "Re-plans" tab (parameter and latency series, the re-plan summary),
    with the time panel on the `replan` timeline so a reviewer scrubs through what they tried. The scene snapshot
    is stamped at replan 0 (see `_AlsoAtReplanZero`); the per-frame agent and ego boxes show on `frame`."""
    base = blueprint.build_blueprint(camera_names)
    replans = rrb.Horizontal(
        rrb.Vertical(
            rrb.TimeSeriesView(name="Parameters", origin=paths.REPLAN_PARAMS),
            rrb.TimeSeriesView(name="Latency (ms)", origin=paths.REPLAN_LATENCY),
            rrb.TimeSeriesView(name="Output metrics", origin=f"{paths.METRICS}/output"),
        ),
        rrb.Vertical(
            rrb.TextDocumentView(name="Re-plan", origin=paths.REPLAN_SUMMARY),
            rrb.TextDocumentView(name="Why it failed", origin=paths.METRICS_WHY_FAILED),
            row_shares=[4, 1],
        ),
        column_shares=[3, 2], name="Re-plans",
    )
    return rrb.Blueprint(
        rrb.Tabs(base.root_container, replans, active_tab=0),
        rrb.TimePanel(timeline=paths.TIMELINE_REPLAN, play_state="paused"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        collapse_panels=False,
    )


class _AlsoAtReplanZero:
    """A RecordingStream view whose every time reset also sets `replan` = 0.

    Rerun hides data that lacks the selected timeline, and the snapshot streams (cameras, LiDAR, BEV, goal maps)
    are logged on `frame` only; stamped at replan 0 they stay visible while a reviewer scrubs `replan`. Only for
    streams logged at one time: per-frame animations (agent and ego boxes) would collapse onto their last frame.
    """

    def __init__(self, rec: rr.RecordingStream) -> None:
        self._rec = rec

    def reset_time(self) -> None:
        self._rec.reset_time()
        self._rec.set_time(paths.TIMELINE_REPLAN, sequence=0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rec, name)


def log_scene_context(rec: rr.RecordingStream, scene_session: SceneSession, params: PlanParams) -> None:
    """Everything `session.log_scene` logs except the plan (the re-plans add it on the `replan` timeline)."""
    scene, model = scene_session.scene, scene_session.model
    frame_index, timestamp_us = streams.snapshot_time(scene)
    sensors, encoding = scene_session.sensors, scene_session.encoding
    snapshot: Any = _AlsoAtReplanZero(rec)
    rec.send_blueprint(interactive_blueprint(tuple(sensors.jpegs)), make_active=False, make_default=True)
    streams.log_properties(rec, recording_name(scene_session, params) + " · interactive",
                             recording_properties(scene_session, params))
    streams.log_setup(rec)
    if model.random_weights:
        streams.log_text(snapshot, RANDOM_WEIGHTS_WARNING, frame_index, timestamp_us, level="WARN")
    if not scene.has_map:
        streams.log_text(snapshot, f"map missing: {scene.map_missing_reason}", frame_index, timestamp_us,
                           level="WARN")
    streams.log_ego(rec, scene)
    streams.log_cameras(snapshot, scene.current_frame.cameras, sensors.jpegs, frame_index, timestamp_us)
    if sensors.lidar is not None:
        streams.log_lidar(snapshot, sensors.lidar, frame_index, timestamp_us)
        histogram = scene_session.lidar_histogram
        if histogram is not None:
            streams.log_lidar_histogram(snapshot, histogram, frame_index, timestamp_us)
    streams.log_map(rec, scene_session.map_patch)
    streams.log_agents(rec, scene)
    streams.log_bev(snapshot, encoding, frame_index, timestamp_us)
    if encoding.goal_scores is not None:
        streams.log_goal_scores(snapshot, encoding.goal_scores, frame_index, timestamp_us)
    rec.reset_time()


def log_scene_summary(
    rec: rr.RecordingStream, scene_session: SceneSession, result: PlanResult, metrics: PlanScores | None
) -> None:
    """The scene summary (static, replaced on every re-plan so it states the latest parameters)."""
    streams.log_summary(rec, summary_markdown(scene_session, result, "goalflow-viz (interactive)", metrics))


def score_named_trajectories(scene_session: SceneSession, result: PlanResult) -> PlanScores | None:
    """The page's scores: the output, chosen, shadow and human rows of `score_plan` (the samples are not scored on
    a re-plan, to keep it fast; a row's numbers are the same either way). None without a map, or where the map
    cannot be scored (the reason is logged once by the recording)."""
    try:
        return scene_session.metrics(result, with_samples=False)
    except GoalflowError:
        return None


def log_output_metrics(
    rec: rr.RecordingStream, metrics: PlanScores, result: PlanResult, frame_index: int, timestamp_us: int,
    replan: int,
) -> None:
    """The named trajectories' sub-metrics as scalars and the "why did it fail" line, at this re-plan."""
    streams.log_trajectory_metrics(rec, metric_rows(metrics.scores, metrics.named),
                                     why_failed_line(metrics.scores, metrics.named, result.used_shadow), frame_index,
                                     timestamp_us, replan=replan)


def metrics_line(metrics: PlanScores | None) -> Mapping[str, float] | None:
    """The output trajectory's metrics, or None."""
    return None if metrics is None else metric_rows(metrics.scores, {"output": metrics.named["output"]})["output"]


def metrics_table(metrics: PlanScores | None) -> dict[str, dict[str, float]] | None:
    """The output's and the scorer's chosen trajectory's metrics (the page shows both), or None."""
    if metrics is None:
        return None
    shown = {name: metrics.named[name] for name in ("output", "chosen") if name in metrics.named}
    return metric_rows(metrics.scores, shown)


def preview_context(scene_session: SceneSession) -> PreviewContext:
    """The preview's per-scene data: the map's drivable area, the current frame's agents, the goal scores."""
    patch = scene_session.map_patch
    boxes = np.asarray(scene_session.scene.current_frame.annotations.boxes_ego, dtype=np.float64).reshape(-1, 7)
    return PreviewContext(
        token=scene_session.scene.token,
        drivable_triangles=drivable_triangles(None if patch is None else patch.drivable_area),
        agent_boxes=boxes,
        goal_scores=scene_session.encoding.goal_scores,
    )
