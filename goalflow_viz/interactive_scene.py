"""What the interactive session needs of one scene, built on `session.SceneSession` (encode once, cached sensors and
map patch): the scene context logged into its recording, the output trajectory's metrics, the preview context.

Kept apart from `interactive.py` so the wiring module stays small; everything here runs on the re-plan worker.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from goalflow_core.errors import GoalflowError
from goalflow_core.model.types import PlanParams, PlanResult
from goalflow_viz import blueprint, paths, rerun_log
from goalflow_viz.preview import PreviewContext, drivable_triangles
from goalflow_viz.session import (
    RANDOM_WEIGHTS_WARNING,
    TRAJECTORY_METRIC_NAMES,
    LoadedPlanner,
    SceneSession,
    metric_rows,
    recording_name,
    recording_properties,
    summary_markdown,
    why_failed_line,
)

SceneLogger = Callable[[rr.RecordingStream, SceneSession, PlanParams], None]
MetricsFn = Callable[[SceneSession, PlanResult], "OutputMetrics | None"]
METRIC_NAMES: tuple[str, ...] = TRAJECTORY_METRIC_NAMES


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
    frame_index, timestamp_us = rerun_log.snapshot_time(scene)
    sensors, encoding = scene_session.sensors, scene_session.encoding
    snapshot: Any = _AlsoAtReplanZero(rec)
    rec.send_blueprint(interactive_blueprint(tuple(sensors.jpegs)), make_active=False, make_default=True)
    rerun_log.log_properties(rec, recording_name(scene_session, params) + " · interactive",
                             recording_properties(scene_session, params))
    rerun_log.log_setup(rec)
    if model.random_weights:
        rerun_log.log_text(snapshot, RANDOM_WEIGHTS_WARNING, frame_index, timestamp_us, level="WARN")
    if not scene.has_map:
        rerun_log.log_text(snapshot, f"map missing: {scene.map_missing_reason}", frame_index, timestamp_us,
                           level="WARN")
    rerun_log.log_ego(rec, scene)
    rerun_log.log_cameras(snapshot, scene.current_frame.cameras, sensors.jpegs, frame_index, timestamp_us)
    if sensors.lidar is not None:
        rerun_log.log_lidar(snapshot, sensors.lidar, frame_index, timestamp_us)
        histogram = scene_session.lidar_histogram
        if histogram is not None:
            rerun_log.log_lidar_histogram(snapshot, histogram, frame_index, timestamp_us)
    rerun_log.log_map(rec, scene_session.map_patch)
    rerun_log.log_agents(rec, scene)
    rerun_log.log_bev(snapshot, encoding, frame_index, timestamp_us)
    if encoding.goal_scores is not None:
        rerun_log.log_goal_scores(snapshot, encoding.goal_scores, frame_index, timestamp_us)
    rec.reset_time()


def log_scene_summary(
    rec: rr.RecordingStream, scene_session: SceneSession, result: PlanResult, metrics: OutputMetrics | None
) -> None:
    """The scene summary (static, replaced on every re-plan so it states the latest parameters)."""
    raw = None if metrics is None else {"scores": metrics.scores, "named": metrics.named}
    rerun_log.log_summary(rec, summary_markdown(scene_session, result, "goalflow-viz (interactive)", raw))


@dataclass(frozen=True)
class OutputMetrics:
    """PDM sub-metrics of the named trajectories of one plan.

    Attributes:
        scores: `goalflow_core.metrics.pdm.TrajectoryMetrics` over the rows of `named`.
        named: trajectory name ("output", "chosen", "shadow", "human") -> row.
    """

    scores: Any
    named: dict[str, int]

    def row(self, name: str = "output") -> dict[str, float]:
        """name -> {nc, dac, ttc, ep, comfort, pdms} as floats."""
        i = self.named[name]
        return {metric: float(getattr(self.scores, metric)[i]) for metric in METRIC_NAMES}


class OutputMetricsScorer:
    """Scores only the output, chosen and shadow trajectories (not all M samples) so a re-plan stays fast;
    the scene context is built once per scene. Returns None without a map or the metrics module."""

    def __init__(self) -> None:
        self._contexts: dict[str, Any] = {}

    def __call__(self, scene_session: SceneSession, result: PlanResult) -> OutputMetrics | None:
        if scene_session.map_patch is None:
            return None
        try:
            from goalflow_core.metrics.pdm import scene_context_from_scene, score_trajectories
        except ImportError:
            return None
        token = scene_session.scene.token
        if token not in self._contexts:
            self._contexts[token] = scene_context_from_scene(scene_session.scene, scene_session.map_patch)
        named = {"output": result.output, "chosen": result.chosen}
        if result.shadow is not None:
            named["shadow"] = result.shadow
        if scene_session.scene.metadata.num_future_frames >= 8:  # scored too, and part of EP's normalisation
            named["human"] = scene_session.scene.future_trajectory(8).astype(np.float32)
        try:
            scores = score_trajectories(np.stack(list(named.values())), self._contexts[token])
        except GoalflowError:
            return None
        return OutputMetrics(scores, {name: i for i, name in enumerate(named)})


def log_output_metrics(
    rec: rr.RecordingStream, metrics: OutputMetrics, result: PlanResult, frame_index: int, timestamp_us: int,
    replan: int,
) -> None:
    """The named trajectories' sub-metrics as scalars and the "why did it fail" line, at this re-plan."""
    rerun_log.log_trajectory_metrics(rec, metric_rows(metrics.scores, metrics.named),
                                     why_failed_line(metrics.scores, metrics.named, result.used_shadow), frame_index,
                                     timestamp_us, replan=replan)


def metrics_line(metrics: OutputMetrics | None) -> Mapping[str, float] | None:
    """The output trajectory's metrics, or None."""
    return None if metrics is None else metrics.row("output")


def metrics_table(metrics: OutputMetrics | None) -> dict[str, dict[str, float]] | None:
    """The output's and the scorer's chosen trajectory's metrics (the page shows both), or None."""
    if metrics is None:
        return None
    return {name: metrics.row(name) for name in ("output", "chosen") if name in metrics.named}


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
