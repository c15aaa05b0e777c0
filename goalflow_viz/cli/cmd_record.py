"""`goalflow-viz record TOKENS... | --filter YAML | --all`: one `.rrd` per scene, with a progress bar.

A bad scene is reported and skipped; the summary lists what failed and why, and the exit code is non-zero when any
scene failed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from goalflow_core.errors import InvalidParameter
from goalflow_viz.cli.options import (
    AnyScoringOptions,
    DataOptions,
    MetricsOption,
    ModelOptions,
    PlanOptions,
    WorkerOptions,
    WriteGoalScoresOption,
    absolute,
    check_output_folders,
    loud_warning,
    with_option_bundles,
)

if TYPE_CHECKING:  # the recording layer loads when the command runs
    from goalflow_core.batch import Backend
    from goalflow_viz.data_source import OpenedDataset
    from goalflow_viz.model_source import LoadedPlanner, ModelSpec
    from goalflow_viz.recording.batch import BatchSummary, RecordJob


@dataclass(frozen=True)
class RecordOptions:
    """The parsed command line of `record`.

    Attributes:
        tokens / filter_yaml / all_scenes: which scenes (exactly one of the three).
        out: the output folder (one <token>.rrd per scene).
        workers / data / model: where it runs, the data and the model flags.
        plan_changes: the plan flags given, as PlanParams field -> value.
        metrics: score the trajectories; write_goal_scores: also write each scene's navi logits there.
        scoring: how they are scored (`--metrics-version` v1.1, v1.0 or v2.2, `--interpolated-states`).
    """

    tokens: tuple[str, ...]
    filter_yaml: Path | None
    all_scenes: bool
    out: Path
    workers: WorkerOptions
    data: DataOptions
    model: ModelOptions
    plan_changes: tuple[tuple[str, object], ...]
    metrics: bool = True
    write_goal_scores: Path | None = None
    scoring: AnyScoringOptions = AnyScoringOptions()


def check_selection(options: RecordOptions) -> None:
    """InvalidParameter unless exactly one of TOKENS, --filter and --all chooses the scenes."""
    chosen = [name for name, on in (("TOKENS", bool(options.tokens)), ("--filter", options.filter_yaml is not None),
                                    ("--all", options.all_scenes)) if on]
    if len(chosen) != 1:
        raise InvalidParameter("give exactly one of TOKENS..., --filter YAML or --all"
                               + (f" (got {', '.join(chosen)})" if chosen else ""))


def record_job(options: RecordOptions) -> RecordJob:
    """The picklable job the workers run, with absolute paths (a Ray actor may run in another folder)."""
    from goalflow_viz.recording.batch import RecordJob

    return RecordJob(
        data=options.data.spec(options.filter_yaml, absolute_paths=True), model=options.model.spec(),
        plan_changes=options.plan_changes, out_dir=options.out.absolute(), with_metrics=options.metrics,
        torch_threads=options.workers.torch_threads, goal_scores_out=absolute(options.write_goal_scores),
        metrics_config=options.scoring.config(),
    )


def scenes_to_record(options: RecordOptions, opened: OpenedDataset) -> list[str]:
    """The tokens given (once each), else every scene the split (and --filter) selects."""
    todo = list(dict.fromkeys(options.tokens)) if options.tokens else opened.dataset.tokens()
    if not todo:
        raise InvalidParameter(f"no scenes selected in split {opened.dataset.split!r}")
    return todo


def load_model_here(spec: ModelSpec) -> LoadedPlanner:
    """The model, loaded in this process (the random-weights case said loudly)."""
    from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING, load_planner

    model = load_planner(spec)
    if model.random_weights:
        typer.echo(loud_warning(RANDOM_WEIGHTS_WARNING), err=True)
    return model


def record_with_progress(job: RecordJob, todo: list[str], backend: Backend, opened: OpenedDataset,
                         model: LoadedPlanner | None) -> BatchSummary:
    """Record `todo` on `backend` with a progress bar; each skipped scene is one line."""
    from goalflow_viz.recording import batch

    with typer.progressbar(length=len(todo), label=f"recording {len(todo)} scenes", file=None) as bar:
        def done(outcome: batch.SceneOutcome) -> None:
            if outcome.error is not None:
                typer.echo(f"\nskipped {outcome.token}: {outcome.error}", err=True)
            bar.update(1)

        return batch.record_scenes(job, todo, backend, done, opened=opened, model=model)


def run_record(options: RecordOptions) -> None:
    """Check the flags and the output, open the split, load the model (in this process unless workers do), record
    every scene and print the summary; typer.Exit(1) when any scene failed."""
    from goalflow_viz.data_source import open_dataset

    check_selection(options)
    backend = options.workers.backend()  # a bad --workers or a missing Ray: one line, before anything loads
    check_output_folders(("--out", options.out), ("--write-goal-scores", options.write_goal_scores))
    job = record_job(options)
    opened = open_dataset(job.data)
    todo = scenes_to_record(options, opened)
    model = None if options.workers.parallel else load_model_here(job.model)
    summary = record_with_progress(job, todo, backend, opened, model)
    typer.echo(summary.text())
    if summary.failed:
        raise typer.Exit(code=1)


@with_option_bundles
def record_command(
    *,
    tokens: Annotated[list[str] | None, typer.Argument(help="Scene tokens to record.")] = None,
    filter_yaml: Annotated[Path | None, typer.Option("--filter", help="NAVSIM scene-filter YAML: record every scene "
                                                                      "it selects.")] = None,
    all_scenes: Annotated[bool, typer.Option("--all", help="Record every scene of the split.")] = False,
    out: Annotated[Path, typer.Option(help="Output folder (one <token>.rrd per scene).")] = Path("recordings"),
    workers: WorkerOptions,
    data: DataOptions,
    model: ModelOptions,
    plan: PlanOptions,
    denoise_steps: Annotated[bool, typer.Option(help="Log every x_t on a denoise_step timeline.")] = True,
    metrics: MetricsOption = True,
    scoring: AnyScoringOptions,
    write_goal_scores: WriteGoalScoresOption = None,
) -> None:
    """Write one .rrd per scene for reviews; bad scenes are reported and skipped."""
    run_record(RecordOptions(
        tuple(tokens or ()), filter_yaml, all_scenes, out, workers, data, model,
        tuple(plan.changes(keep_denoise_steps=denoise_steps).items()), metrics, write_goal_scores, scoring))


def register(app: typer.Typer) -> None:
    app.command("record")(record_command)
