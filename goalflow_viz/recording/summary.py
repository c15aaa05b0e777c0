"""What a recording says about itself, as text: its name and `goalflow` properties, the scene summary, the
decision, the re-plan summary and the A/B comparison. Pure functions of a `Replan`, no Rerun calls."""

from __future__ import annotations

import numpy as np

from goalflow_core.metrics.pdm import VERSION_V2_2
from goalflow_core.metrics.scoring import PlanScores
from goalflow_core.model.plan_limits import param_scalars, recorded_properties
from goalflow_core.model.types import PlanResult
from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING
from goalflow_viz.planned_scene import TRAJECTORY_METRIC_NAMES_V2_2, why_failed_line
from goalflow_viz.recording import paths
from goalflow_viz.replan import Replan


def _metrics_markdown(metrics: PlanScores | None, note: str | None = None, used_shadow: bool = False) -> list[str]:
    if metrics is None:
        why = note or "the scene has no map"
        return [f"*Metrics: not available for this scene ({why}).*"]
    scores = metrics.scores
    if scores.version == VERSION_V2_2:
        lines = _metrics_table_v22(metrics)
    else:
        lines = [f"| trajectory | NC | DAC | TTC | EP | C | PDMS {scores.version} |", "|---|---|---|---|---|---|---|"]
        for name, i in metrics.named.items():
            lines.append(f"| {name} | {scores.nc[i]:g} | {scores.dac[i]:g} | {scores.ttc[i]:g} | "
                         f"{scores.ep[i]:.3f} | {scores.comfort[i]:g} | {scores.pdms[i]:.3f} |")
    lines += ["", f"**{why_failed_line(scores, metrics.named, used_shadow)}**", "",
              f"States: {scores.state_mode}; EP: {scores.ep_reference}; centerline: {scores.centerline}.", ""]
    if metrics.num_samples:
        outcomes, counts = np.unique(scores.outcome[: metrics.num_samples], return_counts=True)
        lines.append("Samples by outcome: " + ", ".join(f"{o} {c}" for o, c in zip(outcomes, counts, strict=True)))
    return lines


def _metrics_table_v22(metrics: PlanScores) -> list[str]:
    """The named trajectories' v2.2 sub-metrics and EPDMS (EC "-" without a previous plan), and the filter."""
    scores = metrics.scores
    heads = [name.upper() for name in TRAJECTORY_METRIC_NAMES_V2_2[:-1]] + ["EPDMS v2.2"]
    lines = ["| trajectory | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for name, i in metrics.named.items():
        cells = ["-" if np.isnan(float(getattr(scores, m)[i])) else f"{float(getattr(scores, m)[i]):.3f}"
                 for m in TRAJECTORY_METRIC_NAMES_V2_2]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return [*lines, "", f"Human filter: {scores.human_filter or 'off'}."]


def _provisional_note(result: PlanResult) -> list[str]:
    """A progressive re-plan's early stage scores only its first K samples: say so above its metrics."""
    if not result.provisional:
        return []
    return [f"> **PROVISIONAL ({result.stage_label}): the full plan and its metrics follow**", ""]


def whatif_section(replan: Replan) -> list[str]:
    """A what-if plan's edits (description and `--edit` text), how its sensors were made, and where the edits'
    marks are drawn; nothing for a plan of the logged scene."""
    edited = replan.edited
    if edited is None or not edited.edits:
        return []
    lines = ["## What-if edits", "",
             "> **An edited scene, not the logged one**: the model saw the scene with these edits.", ""]
    lines += [f"{i}. {edit.describe()} (`--edit {edit.text}`)" for i, edit in enumerate(edited.edits, 1)]
    lines += ["", f"- sensors: {edited.sensor_note}"]
    if not edited.cameras_edited:
        lines.append("- **cameras not edited**: the images are the logged ones and still show what the edits removed "
                     "or moved; the model's cameras were not edited either (only its LiDAR and annotations were)")
    lines += [f"- removed agents: grey ghost outlines at `{paths.WHATIF_REMOVED}`; moved or shifted agents: their "
              f"logged boxes dashed at `{paths.WHATIF_MOVED_FROM}`; added vehicles: outlined at "
              f"`{paths.WHATIF_ADDED}`", ""]
    return lines


def _comparison_section(replan: Replan) -> list[str]:
    reference = replan.reference
    if reference is None:
        return []
    which = "shadow" if reference.result.used_shadow else "chosen"
    title = "## Comparison (what-if vs the logged scene)" if replan.edits != reference.edits else "## Comparison (A/B)"
    return [title, "", f"- **{replan.own_label}**: drawn as usual (`{paths.PLAN_OUTPUT}`)",
            f"- **{reference.label}**: drawn in magenta at `{paths.PLAN_REFERENCE_OUTPUT}`; output = {which}, "
            f"{reference.result.output_reason}", "", replan.comparison()]


def summary_markdown(replan: Replan) -> str:
    """The recording's summary: why it was made, the comparison, then the scene and log, command and speed,
    checkpoint and config, parameters, goal source, metrics and timings per stage."""
    loaded, result = replan.planned.loaded, replan.result
    scene, meta, frame = loaded.scene, loaded.scene.metadata, loaded.scene.current_frame
    params = result.params
    goal = "none" if result.goal_xy is None else f"({result.goal_xy[0]:.2f}, {result.goal_xy[1]:.2f}) m"
    lines = [replan.heading.rstrip(), ""] if replan.heading else []
    lines += whatif_section(replan)
    lines += _comparison_section(replan)
    if loaded.model.random_weights:
        lines += [f"> **WARNING — {RANDOM_WEIGHTS_WARNING}**", ""]
    lines += [
        f"## Scene `{scene.token}`", "",
        f"- log: `{meta.log_name}` ({meta.split}), map: {meta.map_location}"
        + ("" if scene.has_map else f" — **map missing**: {scene.map_missing_reason}"),
        f"- data: {loaded.data_description}",
        f"- frames: {meta.num_history_frames} history + {meta.num_future_frames} future; the current frame is "
        f"`frame` #{scene.current_index}; its sensors and the model's outputs are shown at every frame",
        f"- driving command: **{frame.ego.command.name.lower()}**, speed {frame.ego.speed:.2f} m/s",
    ]
    if meta.time_gaps:
        lines.append("- time gaps: " + ", ".join(f"frame {i}: {d / 1e6:.2f} s" for i, d in meta.time_gaps))
    lines += [
        "", "## Model", "",
        f"- checkpoint: `{loaded.model.checkpoint}`, config: **{loaded.model.config_name}**",
        f"- sigma {params.sigma:g}, steps {params.steps}, samples {params.samples}, seed {params.seed}, "
        f"alpha {params.alpha:g}, top-k {params.top_k}",
        f"- goal source: **{result.goal_source.value}**, goal {goal}",
        f"- output: **{'shadow' if result.used_shadow else 'chosen'}** — {result.output_reason}",
        "", "## Metrics", "", *_provisional_note(result),
        *_metrics_markdown(replan.scores, replan.planned.scores_note, result.used_shadow),
        "", "## Timings (ms)", "", "| stage | ms |", "|---|---|",
    ]
    stage_times = {**loaded.timings_ms, **{f"encode/{k}": v for k, v in loaded.encoding.timings_ms.items()},
                   **{f"plan/{k}": v for k, v in result.timings_ms.items()}}
    lines += [f"| {stage} | {ms:.1f} |" for stage, ms in stage_times.items()]
    if replan.command_line:
        lines += ["", "## Command", "", f"`{replan.command_line}`"]
    return "\n".join(lines) + "\n"


def decision_markdown(result: PlanResult) -> str:
    """Which trajectory was output and why (deviation ratio vs threshold)."""
    which = "shadow" if result.used_shadow else "chosen"
    lines = [f"### Output: **{which}** trajectory", "", result.output_reason, ""]
    if result.provisional:  # an early stage of a progressive re-plan: the full plan may still change the pick
        lines[:0] = [f"## PROVISIONAL ({result.stage_label}): the full plan follows", ""]
    if result.shadow_deviation is not None:
        lines.append(f"- shadow deviation ||shadow_end - goal|| / ||shadow_end|| = **{result.shadow_deviation:.3f}** "
                     f"vs threshold **{result.params.shadow_threshold:.3f}**")
    else:
        lines.append("- shadow trajectory: off")
    if result.chosen_index is None:
        lines.append(f"- no goal to score against: chosen = the mean of the {len(result.samples)} samples")
    else:
        score = float(result.selection_scores[result.chosen_index])
        lines.append(f"- chosen sample: #{result.chosen_index} of {len(result.samples)} "
                     f"(selection score {score:.4f}, lower is better)")
    return "\n".join(lines) + "\n"


def decision_line(replan: Replan) -> str:
    """The Log view's line of a plan: which trajectory was output and why (with its re-plan and stage)."""
    result = replan.result
    line = f"output = {'shadow' if result.used_shadow else 'chosen'}: {result.output_reason}"
    if not replan.interactive:
        return line
    stage = f" ({result.stage_label})" if result.provisional else ""  # each line at its own index: the history
    return f"re-plan #{replan.index}{stage}: {line}"


def replan_summary_markdown(replan: Replan) -> str:
    """The parameters, the decision, the latency and (when known) the output's metrics, as markdown."""
    result, params = replan.result, replan.params
    rows = [f"| {name} | {value:g} |" for name, value in param_scalars(params).items()]
    goal = "none" if result.goal_xy is None else f"({float(result.goal_xy[0]):.2f}, {float(result.goal_xy[1]):.2f})"
    lines = [
        f"### Re-plan #{replan.index} of scene `{replan.token}` ({replan.reason})", "",
        f"- stage: **{result.stage_label}**" + (" (the full plan follows at this index)" if result.provisional
                                                else ""),
        f"- goal source **{params.goal_source.value}**, goal used: {goal}",
        f"- output: **{'shadow' if result.used_shadow else 'chosen'}**: {result.output_reason}",
        "- latency (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in replan.latency.stages_ms.items()),
    ]
    if replan.output_row:
        lines.append("- metrics: " + ", ".join(f"{k} {v:.3f}" for k, v in replan.output_row.items()))
    if replan.reference is not None:
        lines.append(f"- reference: **{replan.reference.label}** (magenta)")
    lines += ["", "| parameter | value |", "|---|---|", *rows]
    return "\n".join(lines) + "\n"


def recording_properties(replan: Replan) -> dict[str, str | int | float | bool]:
    """What makes a recording self-describing: token, log, checkpoint, the metrics version (and v2.2's human
    filter mode) and every plan parameter."""
    loaded = replan.planned.loaded
    config = loaded.scoring_config
    scoring: dict[str, str] = {"metrics_version": config.version}
    if config.version == VERSION_V2_2:
        scoring["human_filter"] = config.human_filter
    return {
        "token": loaded.scene.token, "log_name": loaded.scene.metadata.log_name,
        "split": loaded.scene.metadata.split, "checkpoint": loaded.model.checkpoint,
        "config": loaded.model.config_name, "random_weights": loaded.model.random_weights,
        **scoring, **recorded_properties(replan.params),
    }


def recording_name(replan: Replan) -> str:
    loaded, params = replan.planned.loaded, replan.params
    interactive = " · interactive" if replan.interactive else ""
    if replan.edits:
        interactive = f" · what-if ({len(replan.edits)} edit{'s' if len(replan.edits) > 1 else ''}){interactive}"
    return (f"{loaded.scene.token} · {loaded.model.config_name}"
            f"{' (random weights)' if loaded.model.random_weights else ''} · sigma={params.sigma:g} "
            f"steps={params.steps} M={params.samples} seed={params.seed} goal={params.goal_source.value}"
            f"{interactive}")
