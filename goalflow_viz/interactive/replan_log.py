"""Rerun logging of what only an interactive re-plan has, on the `replan` sequence timeline.

The plan itself goes through `recording.scene_log` (the same entities as a batch recording, at the `replan`
index); this module adds every parameter as a scalar series, the final-score cloud under the plan's weights (the
map goal selection ranked, re-logged on every re-plan), the latency of each stage, and a markdown summary of the
parameters and the decision, so a reviewer can scrub back through what they tried.

Must run on the thread that logs (the re-plan worker): Rerun's time context is thread-local.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import rerun as rr

from goalflow_core.data.types import Scene
from goalflow_core.model.types import PlanParams, PlanResult
from goalflow_viz.planned_scene import PlannedScene
from goalflow_viz.recording import paths, streams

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
        f"- stage: **{result.stage_label}**" + (" (the full plan follows at this index)" if result.provisional
                                                else ""),
        f"- goal source **{params.goal_source.value}**, goal used: "
        + ("none" if result.goal_xy is None else f"({float(result.goal_xy[0]):.2f}, {float(result.goal_xy[1]):.2f})"),
        f"- output: **{'shadow' if result.used_shadow else 'chosen'}**: {result.output_reason}",
        "- latency (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in latency_ms.items()),
    ]
    if metrics:
        lines.append("- metrics: " + ", ".join(f"{k} {v:.3f}" for k, v in metrics.items()))
    lines += ["", "| parameter | value |", "|---|---|", *rows]
    return "\n".join(lines) + "\n"


def log_replan(
    rec: rr.RecordingStream, planned: PlannedScene, replan: int, reason: str, latency_ms: Mapping[str, float], *,
    metrics: Mapping[str, float] | None = None,
) -> None:
    """Log one re-plan's parameter scalars, its final-score cloud and its summary (with the `latency_ms` so far;
    `log_latency` adds the complete figures once the Viser page is updated)."""
    result, scores = planned.result, planned.encoding.goal_scores
    frame_index, timestamp_us = streams.snapshot_time(planned.scene)
    if scores is not None and result.goal_final_score is not None:
        streams.log_score_map(rec, "final", scores.vocabulary, result.goal_final_score, frame_index, timestamp_us,
                              replan=replan)
    streams.set_frame_time(rec, frame_index, timestamp_us, replan=replan)
    for name, value in param_scalars(result.params).items():
        rec.log(paths.replan_param(name), rr.Scalars(value))
    markdown = replan_summary_markdown(replan, planned.scene.token, reason, result, latency_ms, metrics)
    rec.log(paths.REPLAN_SUMMARY, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))


def log_latency(
    rec: rr.RecordingStream, planned: PlannedScene, replan: int, latency_ms: Mapping[str, float]
) -> None:
    """Each stage's milliseconds (plan, rerun, viser, total ...) as scalars at this re-plan."""
    streams.set_frame_time(rec, *streams.snapshot_time(planned.scene), replan=replan)
    for stage, ms in latency_ms.items():
        rec.log(paths.replan_latency(stage), rr.Scalars(float(ms)))


def log_reference(
    rec: rr.RecordingStream, scene: Scene, pinned: PlanResult | None, label: str, replan: int
) -> None:
    """The reference plan named `label` ("pinned #3", "B (...)") at `paths.PLAN_REFERENCE`, at re-plan `replan`
    (logged again on every re-plan, so the newest re-plan always shows it); `pinned=None` clears it from `replan`
    on (unpinned)."""
    frame_index, timestamp_us = streams.snapshot_time(scene)
    streams.log_reference_plan(rec, pinned, label, frame_index, timestamp_us, replan=replan)
