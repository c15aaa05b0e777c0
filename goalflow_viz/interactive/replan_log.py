"""Rerun logging of one interactive re-plan on the `replan` sequence timeline.

The plan itself goes through `streams.log_plan` / `log_goal_markers` (same entities as the batch `scene` command,
plus the `replan` index); this module adds what only an interactive session has: every parameter as a scalar
series, the latency of each stage, the final-score cloud re-coloured when a score weight changes, and a markdown
summary of the parameters and the decision, so a reviewer can scrub back through what they tried. Every trajectory
of a re-plan carries its poses at that `replan` index (`goalflow_viz.trajectory_poses`), so any re-plan a reviewer
saw can be re-scored from the recording.

Must run on the thread that logs (the re-plan worker): Rerun's time context is thread-local.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np
import rerun as rr

from goalflow_core.model.types import GoalScores, PlanParams, PlanResult
from goalflow_viz.recording import colormaps, paths, streams

# `types.py` uses postponed annotations, so field types are the strings as written.
SCALAR_PARAM_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(PlanParams) if f.type in ("float", "int", "bool")
)


def param_scalars(params: PlanParams) -> dict[str, float]:
    """Every numeric / boolean PlanParams field as a float (booleans 0/1), plus the override (x, y) when set."""
    out = {name: float(getattr(params, name)) for name in SCALAR_PARAM_FIELDS}
    if params.goal_override_xy is not None:
        out["goal_override_x"], out["goal_override_y"] = (float(v) for v in params.goal_override_xy)
    return out


def replan_summary_markdown(
    replan: int, token: str, reason: str, result: PlanResult, latency_ms: Mapping[str, float],
    metrics: Mapping[str, float] | None,
) -> str:
    """The parameters, the decision, the latency and (when known) the output's metrics, as markdown."""
    params = result.params
    rows = [f"| {name} | {value:g} |" for name, value in param_scalars(params).items()]
    lines = [
        f"### Re-plan #{replan} of scene `{token}` ({reason})", "",
        f"- goal source **{params.goal_source.value}**, goal used: "
        + ("none" if result.goal_xy is None else f"({float(result.goal_xy[0]):.2f}, {float(result.goal_xy[1]):.2f})"),
        f"- output: **{'shadow' if result.used_shadow else 'chosen'}**: {result.output_reason}",
        "- latency (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in latency_ms.items()),
    ]
    if metrics:
        lines.append("- metrics: " + ", ".join(f"{k} {v:.3f}" for k, v in metrics.items()))
    lines += ["", "| parameter | value |", "|---|---|", *rows]
    return "\n".join(lines) + "\n"


def log_final_score_cloud(
    rec: rr.RecordingStream, scores: GoalScores, final_score: np.ndarray, frame_index: int, timestamp_us: int,
    replan: int,
) -> None:
    """Re-log the `final` score map with the slider weights (same entity and colour map as `rerun_log`)."""
    streams.set_frame_time(rec, frame_index, timestamp_us, replan=replan)
    rng = colormaps.value_range(final_score, lower_percentile=1.0)
    colours = colormaps.apply_colormap(final_score, streams.SCORE_COLORMAP, rng.low, rng.high)
    rec.log(paths.score_map("final"), rr.Points3D(streams.poses_to_points(scores.vocabulary, streams.GOAL_Z),
                                                  colors=colours, radii=0.25),
            rr.AnyValues(score=np.asarray(final_score, dtype=np.float32)))


def log_replan(
    rec: rr.RecordingStream, replan: int, token: str, reason: str, result: PlanResult,
    latency_ms: Mapping[str, float], frame_index: int, timestamp_us: int, *,
    vocabulary: np.ndarray | None = None, ground_truth_goal: np.ndarray | None = None,
    metrics: Mapping[str, float] | None = None,
) -> None:
    """Log one re-plan: trajectories and goal markers, parameter scalars, and the summary (with the plan's
    `latency_ms` so far; `log_latency` adds the complete figures once the Viser page is updated)."""
    streams.log_plan(rec, result, frame_index, timestamp_us, replan=replan)
    streams.log_goal_markers(rec, result, vocabulary, ground_truth_goal, frame_index, timestamp_us, replan=replan)
    if result.denoise_steps is not None:  # the "keep x_t steps" toggle: scrub the flow on `denoise_step`
        streams.log_denoise_steps(rec, result, frame_index, timestamp_us)
    streams.set_frame_time(rec, frame_index, timestamp_us, replan=replan)
    for name, value in param_scalars(result.params).items():
        rec.log(paths.replan_param(name), rr.Scalars(value))
    markdown = replan_summary_markdown(replan, token, reason, result, latency_ms, metrics)
    rec.log(paths.REPLAN_SUMMARY, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))


def log_latency(
    rec: rr.RecordingStream, replan: int, latency_ms: Mapping[str, float], frame_index: int, timestamp_us: int
) -> None:
    """Each stage's milliseconds (plan, rerun, viser, total ...) as scalars at this re-plan."""
    streams.set_frame_time(rec, frame_index, timestamp_us, replan=replan)
    for stage, ms in latency_ms.items():
        rec.log(paths.replan_latency(stage), rr.Scalars(float(ms)))
