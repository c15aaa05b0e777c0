"""What a recording says about itself: its name, its `goalflow` properties and the scene summary document."""

from __future__ import annotations

import numpy as np

from goalflow_core.metrics.scoring import PlanScores
from goalflow_core.model.types import PlanParams, PlanResult
from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING
from goalflow_viz.planned_scene import PlannedScene, SceneSession, why_failed_line


def _metrics_markdown(metrics: PlanScores | None, note: str | None = None, used_shadow: bool = False) -> list[str]:
    if metrics is None:
        why = note or "the scene has no map"
        return [f"*Metrics: not available for this scene ({why}).*"]
    scores = metrics.scores
    lines = [f"| trajectory | NC | DAC | TTC | EP | C | PDMS {scores.version} |", "|---|---|---|---|---|---|---|"]
    for name, i in metrics.named.items():
        lines.append(f"| {name} | {scores.nc[i]:g} | {scores.dac[i]:g} | {scores.ttc[i]:g} | {scores.ep[i]:.3f} | "
                     f"{scores.comfort[i]:g} | {scores.pdms[i]:.3f} |")
    lines += ["", f"**{why_failed_line(scores, metrics.named, used_shadow)}**", "",
              f"States: {scores.state_mode}; EP: {scores.ep_reference}; centerline: {scores.centerline}.", ""]
    if metrics.num_samples:
        outcomes, counts = np.unique(scores.outcome[: metrics.num_samples], return_counts=True)
        lines.append("Samples by outcome: " + ", ".join(f"{o} {c}" for o, c in zip(outcomes, counts, strict=True)))
    return lines


def _provisional_note(result: PlanResult) -> list[str]:
    """A progressive re-plan's early stage scores only its first K samples: say so above its metrics."""
    if not result.provisional:
        return []
    return [f"> **PROVISIONAL ({result.stage_label}): the full plan and its metrics follow**", ""]


def summary_markdown(planned: PlannedScene, command_line: str) -> str:
    """The recording's summary: scene and log, command and speed, checkpoint and config, parameters, goal source,
    timings per stage and metrics."""
    session, result = planned.session, planned.result
    scene, meta, frame = session.scene, session.scene.metadata, session.scene.current_frame
    params = result.params
    goal = "none" if result.goal_xy is None else f"({result.goal_xy[0]:.2f}, {result.goal_xy[1]:.2f}) m"
    lines = []
    if session.model.random_weights:
        lines += [f"> **WARNING — {RANDOM_WEIGHTS_WARNING}**", ""]
    lines += [
        f"## Scene `{scene.token}`", "",
        f"- log: `{meta.log_name}` ({meta.split}), map: {meta.map_location}"
        + ("" if scene.has_map else f" — **map missing**: {scene.map_missing_reason}"),
        f"- data: {session.data_description}",
        f"- frames: {meta.num_history_frames} history + {meta.num_future_frames} future; the current frame is "
        f"`frame` #{scene.current_index}; its sensors and the model's outputs are shown at every frame",
        f"- driving command: **{frame.ego.command.name.lower()}**, speed {frame.ego.speed:.2f} m/s",
    ]
    if meta.time_gaps:
        lines.append("- time gaps: " + ", ".join(f"frame {i}: {d / 1e6:.2f} s" for i, d in meta.time_gaps))
    lines += [
        "", "## Model", "",
        f"- checkpoint: `{session.model.checkpoint}`, config: **{session.model.config_name}**",
        f"- sigma {params.sigma:g}, steps {params.steps}, samples {params.samples}, seed {params.seed}, "
        f"alpha {params.alpha:g}, top-k {params.top_k}",
        f"- goal source: **{result.goal_source.value}**, goal {goal}",
        f"- output: **{'shadow' if result.used_shadow else 'chosen'}** — {result.output_reason}",
        "", "## Metrics", "", *_provisional_note(result),
        *_metrics_markdown(planned.scores, planned.metrics_note, result.used_shadow),
        "", "## Timings (ms)", "", "| stage | ms |", "|---|---|",
    ]
    stage_times = {**session.timings_ms, **{f"encode/{k}": v for k, v in session.encoding.timings_ms.items()},
                   **{f"plan/{k}": v for k, v in result.timings_ms.items()}}
    lines += [f"| {stage} | {ms:.1f} |" for stage, ms in stage_times.items()]
    if command_line:
        lines += ["", "## Command", "", f"`{command_line}`"]
    return "\n".join(lines) + "\n"


def recording_properties(session: SceneSession, params: PlanParams) -> dict[str, str | int | float | bool]:
    """What makes a recording self-describing: token, log, checkpoint and every plan parameter."""
    props: dict[str, str | int | float | bool] = {
        "token": session.scene.token, "log_name": session.scene.metadata.log_name,
        "split": session.scene.metadata.split, "checkpoint": session.model.checkpoint,
        "config": session.model.config_name, "random_weights": session.model.random_weights,
        "sigma": float(params.sigma), "steps": int(params.steps), "samples": int(params.samples),
        "seed": int(params.seed), "alpha": float(params.alpha), "goal_source": params.goal_source.value,
        "top_k": int(params.top_k), "shadow": bool(params.shadow), "shadow_threshold": float(params.shadow_threshold),
    }
    if params.goal_override_xy is not None:
        props["goal_override_x"], props["goal_override_y"] = (float(v) for v in params.goal_override_xy)
    return props


def recording_name(session: SceneSession, params: PlanParams) -> str:
    return (f"{session.scene.token} · {session.model.config_name}"
            f"{' (random weights)' if session.model.random_weights else ''} · sigma={params.sigma:g} "
            f"steps={params.steps} M={params.samples} seed={params.seed} goal={params.goal_source.value}")
