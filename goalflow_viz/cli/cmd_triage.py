"""`goalflow-viz triage`: plan and score every scene of a split, name why each failed, and write a report with the
worst scenes per cause recorded as `.rrd`.

OUT/ receives triage.json (per scene), triage.md (counts per cause and driving command, the PDMS histogram
pdms_histogram.png, the worst scenes per cause linked to their recordings) and worst/<cause>/<token>.rrd. A rerun
over the same OUT resumes: scenes already scored by the same checkpoint, parameters and scoring are skipped
(`goalflow_core.triage.store`). A bad scene is reported and skipped; the exit code is 1 when any scene failed.
`--compare-checkpoint` / `--compare-set` score a plan B beside A and rank the scenes by how much B regressed.
`--metrics-version v2.2` names the causes in NAVSIM v2.2's terms (EC against the previous frame's plan unless
`--no-extended-comfort`); `--metrics-version both` scores each scene's plan under v2.2 and v1.1 in one pass and
lists the scenes whose verdict changes between them. `--sensitivity` runs the what-if sensitivity pass
(`goalflow_viz.whatif_sensitivity`) over the worst scenes only and lists each one's top edits in triage.md.
"""

from __future__ import annotations

import sys
from contextlib import ExitStack
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.types import GoalSource
from goalflow_viz.cli.options import (
    DataOptions,
    ExtendedComfortOption,
    ModelOptions,
    PlanOptions,
    TriageScoringOptions,
    WorkerOptions,
    WriteGoalScoresOption,
    absolute,
    check_output_folders,
    parse_plan_settings,
    with_option_bundles,
)

if TYPE_CHECKING:  # the triage and recording layers load when the command runs
    from goalflow_core.batch import Backend
    from goalflow_core.edits.sensitivity import SensitivityReport
    from goalflow_core.triage import PlannerSpec, TriageJob, TriageResults, TriageSummary
    from goalflow_viz.data_source import OpenedDataset
    from goalflow_viz.model_source import ModelSpec

COMMAND_LINE = "goalflow-viz triage"


@dataclass(frozen=True)
class TriageOptions:
    """The parsed command line of `triage`.

    Attributes:
        out: the output folder (a rerun resumes); data / filter_yaml / limit: the scenes.
        model / goal_scores / write_goal_scores: plan A's model, the release's goal logits to use instead of the
            navi model, and where to write each scene's navi logits.
        plan_changes: plan A's plan flags as PlanParams field -> value (enums as such).
        compare_checkpoint / compare_changes: plan B's checkpoint and its plan changes from A's (JSON values).
        worst / record_worst: the worst scenes per cause listed, and whether they are recorded as .rrd.
        scoring / progress_threshold: how plans are scored and when a low EP is a progress failure.
        extended_comfort: v2.2: EC against each scene's previous frame, planned too.
        workers / chunk_size: where scenes run and how many a worker gets at a time.
        sensitivity: run the what-if sensitivity pass over the worst scenes (in this process) and list their top
            edits in the report.
    """

    out: Path
    data: DataOptions
    filter_yaml: Path | None
    limit: int | None
    model: ModelOptions
    goal_scores: Path | None
    write_goal_scores: Path | None
    plan_changes: dict[str, object]
    compare_checkpoint: str | None
    compare_changes: dict[str, object]
    worst: int
    record_worst: bool
    scoring: TriageScoringOptions
    progress_threshold: float
    workers: WorkerOptions
    chunk_size: int | None
    extended_comfort: bool = True
    sensitivity: bool = False

    @property
    def plain_changes(self) -> dict[str, object]:
        """Plan A's changes as the run's JSON description holds them (enums by value)."""
        return {k: v.value if isinstance(v, Enum) else v for k, v in self.plan_changes.items()}

    @property
    def has_plan_b(self) -> bool:
        return self.compare_checkpoint is not None or bool(self.compare_changes)

    def with_absolute_paths(self) -> TriageOptions:
        """Workers (a Ray actor may run in another folder) read and write the same paths."""
        return replace(self, out=self.out.absolute(), filter_yaml=absolute(self.filter_yaml),
                       write_goal_scores=absolute(self.write_goal_scores))


def _path(value: Path | None) -> str | None:
    return None if value is None else str(value)


def planner_spec(model: ModelSpec, changes: dict[str, object], label: str, goal_scores: Path | None,
                 write_goal_scores: Path | None = None) -> PlannerSpec:
    """A triage plan (`goalflow_core.triage.PlannerSpec`) of the model flags and the plan changes."""
    from goalflow_core.triage import PlannerSpec

    return PlannerSpec(model.checkpoint, _path(model.navi_checkpoint), _path(model.vocabulary), model.trust_pickle,
                       tuple(sorted(changes.items())), _path(goal_scores), label, _path(model.vocabulary_cache_dir),
                       _path(write_goal_scores))


def selected_tokens(options: TriageOptions, opened: OpenedDataset) -> list[str]:
    """The split's scenes (the first --limit of them)."""
    dataset = opened.dataset
    tokens = dataset.tokens()[:options.limit] if options.limit else dataset.tokens()
    if not tokens:
        raise InvalidParameter(f"no scenes selected in split {dataset.split!r}")
    return tokens


def triage_job(options: TriageOptions, opened: OpenedDataset) -> TriageJob:
    """Plans A (and B) on the opened split, scored as the flags say."""
    from goalflow_core.triage import DataSpec as TriageData
    from goalflow_core.triage import TriageJob

    dataset = opened.dataset
    plain = options.plain_changes
    plan_a = planner_spec(options.model.spec(), plain, "A", options.goal_scores, options.write_goal_scores)
    plan_b = None
    if options.has_plan_b:
        plan_b = planner_spec(options.model.with_checkpoint(options.compare_checkpoint).spec(),
                              {**plain, **options.compare_changes}, "B", options.goal_scores)
    return TriageJob(TriageData(dataset.data_root, dataset.split, dataset.maps_root, options.filter_yaml), plan_a,
                     plan_b, options.scoring.config(), options.progress_threshold,
                     torch_threads=options.workers.torch_threads, other_metrics=options.scoring.other_config(),
                     extended_comfort=options.extended_comfort)


def _label(checkpoint: str, changes: dict[str, object]) -> str:
    shown = ", ".join(f"{k}={v}" for k, v in sorted(changes.items()))
    return f"{Path(checkpoint).name}" + (f" ({shown})" if shown else "")


def run_info(options: TriageOptions, opened: OpenedDataset, job: TriageJob) -> dict[str, Any]:
    """The run's description in triage.json (what `serve --triage` reads back)."""
    dataset, plain, checkpoint = opened.dataset, options.plain_changes, options.model.checkpoint
    info: dict[str, Any] = {
        "data": opened.description, "data_root": str(dataset.data_root), "split": dataset.split,
        "maps_root": None if dataset.maps_root is None else str(dataset.maps_root),
        "checkpoint": checkpoint, "plan_changes": plain, "metrics": options.scoring.description,
        "progress_threshold": options.progress_threshold, "label_a": _label(checkpoint, plain),
        "versions": " + ".join(job.versions),
    }
    if "v2.2" in job.versions:
        info["extended_comfort"] = "previous frame planned" if job.uses_previous_frame else "off (EC undefined)"
    if job.compare is not None:
        info |= {"compare_checkpoint": job.compare.checkpoint, "compare_changes": dict(job.compare.plan_changes),
                 "label_b": _label(job.compare.checkpoint, options.compare_changes)}
    return info


def score_with_progress(options: TriageOptions, job: TriageJob, tokens: list[str], backend: Backend,
                        info: dict[str, Any]) -> TriageSummary:
    """Plan and score every scene not already scored in OUT, with a progress bar; each skipped scene is a line."""
    from goalflow_core.triage import run_triage as triage_scenes

    out = options.out
    with ExitStack() as bars:
        bar = None

        def progress(outcome, done: int, total: int) -> None:
            nonlocal bar
            if bar is None:
                reused = len(tokens) - total
                label = f"triaging {total} scenes" + (f" ({reused} already scored in {out}, skipped)"
                                                      if reused else "")
                bar = bars.enter_context(typer.progressbar(length=total, label=label, show_eta=True))
            if not outcome.ok:
                typer.echo(f"\nskipped {outcome.item}: {outcome.error}", err=True)
            bar.update(1)

        summary = triage_scenes(job, tokens, out, backend, info, progress, worst=options.worst,
                                chunk_size=options.chunk_size)
    if summary.reused:
        typer.echo(f"resumed: {summary.reused} scenes already scored in {out} were skipped", err=True)
    return summary


def worst_sensitivity(options: TriageOptions, results: TriageResults) -> dict[str, SensitivityReport]:
    """`--sensitivity`: the what-if sensitivity pass of each worst scene (the ones the report lists), planned with
    plan A's model, parameters and scoring, with a progress bar; a scene that cannot be planned is a line."""
    from goalflow_core.errors import GoalflowError
    from goalflow_core.triage import worst_per_cause
    from goalflow_viz.data_source import open_dataset
    from goalflow_viz.model_source import load_planner
    from goalflow_viz.planned_scene import open_loaded_scene
    from goalflow_viz.whatif_sensitivity import run_sensitivity

    tokens = list(dict.fromkeys(r.token for chosen in worst_per_cause(results.records, options.worst).values()
                                for r in chosen))
    if not (options.sensitivity and tokens):
        return {}
    opened = open_dataset(options.data.spec(options.filter_yaml, absolute_paths=True))
    model = load_planner(options.model.spec())
    reports: dict[str, SensitivityReport] = {}
    with typer.progressbar(tokens, label=f"sensitivity of the {len(tokens)} worst scenes", file=sys.stderr) as bar:
        for token in bar:
            try:
                loaded = open_loaded_scene(opened, token, model, options.scoring.config())
                reports[token] = run_sensitivity(loaded, loaded.default_params(**options.plan_changes))
            except GoalflowError as exc:
                typer.echo(f"\nno sensitivity for {token}: {exc}", err=True)
    return reports


def record_worst(options: TriageOptions, results: TriageResults, backend: Backend,
                 sensitivity: dict[str, SensitivityReport] | None = None) -> str:
    """Record the worst scenes per cause as .rrd (with a progress bar), link them from the report, and say so in
    a line's tail ("" when nothing is recorded)."""
    from goalflow_core.triage import write_report
    from goalflow_viz.recording.batch import RecordJob
    from goalflow_viz.recording.worst_scenes import record_worst_scenes

    if not (options.record_worst and options.worst > 0 and results.records):
        if sensitivity:
            write_report(options.out, results, options.worst, sensitivity)
        return ""
    out = options.out
    job = RecordJob(options.data.spec(options.filter_yaml, absolute_paths=True), options.model.spec(),
                    tuple(options.plan_changes.items()), out, torch_threads=options.workers.torch_threads,
                    command_line=COMMAND_LINE, metrics_config=options.scoring.config())
    with ExitStack() as bars:
        rec_bar = None

        def started(todo: int, kept: int) -> None:
            nonlocal rec_bar
            if todo:
                label = f"recording the {todo} worst scenes" + (f" ({kept} kept)" if kept else "")
                rec_bar = bars.enter_context(typer.progressbar(length=todo, label=label, show_eta=True))

        def recorded(outcome) -> None:
            if outcome.error is not None:
                typer.echo(f"\nnot recorded {outcome.token}: {outcome.error}", err=True)
            if rec_bar is not None:
                rec_bar.update(1)

        batch_summary, kept = record_worst_scenes(results, out, options.worst, job, backend, started, recorded)
    write_report(out, results, options.worst, sensitivity)  # again, now linking the recordings
    return f"; {len(batch_summary.written) + kept} worst-scene recordings under {out / 'worst'}" \
           + (f" ({kept} kept from an earlier run)" if kept else "")


def _cause_line(results: TriageResults) -> str:
    from goalflow_core.triage.ranking import cause_counts

    counts = cause_counts(results.records, results.version)
    return f"causes ({results.version}): " + ", ".join(f"{cause.label} {n}" for cause, n in counts.items())


def _verdict_line(results: TriageResults) -> str | None:
    """A both-versions triage's count of verdict changes, else None."""
    from goalflow_core.triage.ranking import verdict_changes

    if results.other_version is None:
        return None
    changes = verdict_changes(results.records)
    kinds = ", ".join(f"{kind} {sum(c.kind == kind for c in changes)}"
                      for kind in ("pass -> fail", "fail -> pass", "cause changed"))
    return f"verdict changes {results.other_version} -> {results.version}: {len(changes)} scenes ({kinds})"


def print_summary(options: TriageOptions, summary: TriageSummary, backend: Backend, recorded_text: str) -> None:
    """What was triaged, the causes and where the report is; typer.Exit(1) when any scene failed."""
    results, out = summary.results, options.out
    md_path, png_path = summary.report or (out / "triage.md", out / "pdms_histogram.png")
    typer.echo(f"triaged {len(results.records)} scenes in {summary.seconds:.1f} s ({summary.scored} scored now, "
               f"{summary.reused} reused, {len(summary.failed)} failed) on {backend.name}")
    typer.echo(_cause_line(results))
    if (verdicts := _verdict_line(results)) is not None:
        typer.echo(verdicts)
    typer.echo(f"report: {md_path}, histogram: {png_path}{recorded_text}")
    if summary.stopped_by is not None:
        typer.echo(f"stopped early: {summary.stopped_by.error}", err=True)
    if summary.failed:
        typer.echo(f"{len(summary.failed)} scenes failed:")
        for failure in summary.failed:
            typer.echo(f"  {failure.token}: {failure.error}")
        raise typer.Exit(code=1)


def run_triage(options: TriageOptions) -> None:
    """Check the flags and the output, open the split, score every scene (resuming OUT), report, record the worst
    scenes per cause and print the summary."""
    from goalflow_viz.data_source import open_dataset

    backend = options.workers.backend()  # a bad --workers or a missing Ray: one line, before anything loads
    check_output_folders(("--out", options.out), ("--write-goal-scores", options.write_goal_scores))
    options.model.spec()  # contradicting cache flags: one line, before the split opens
    options = options.with_absolute_paths()
    opened = open_dataset(options.data.spec(options.filter_yaml, absolute_paths=True))
    tokens = selected_tokens(options, opened)
    job = triage_job(options, opened)
    info = run_info(options, opened, job)
    typer.echo(f"triage of {len(tokens)} scenes from {opened.description} on {backend.name}, scored with "
               f"{' + '.join(job.versions)}"
               + (" (EC: each scene's previous frame planned too)" if job.uses_previous_frame else "")
               + f", into {options.out}", err=True)
    summary = score_with_progress(options, job, tokens, backend, info)
    sensitivity = worst_sensitivity(options, summary.results)
    recorded = record_worst(options, summary.results, backend, sensitivity)
    print_summary(options, summary, backend, recorded + (f"; what-if sensitivity of {len(sensitivity)} worst "
                                                         "scenes in the report" if sensitivity else ""))


@with_option_bundles
def triage_command(
    *,
    out: Annotated[Path, typer.Option(help="Output folder: triage.json, triage.md, pdms_histogram.png and "
                                           "worst/<cause>/<token>.rrd; a rerun resumes.")] = Path("triage"),
    data: DataOptions,
    filter_yaml: Annotated[Path | None, typer.Option("--filter", help="NAVSIM scene-filter YAML.")] = None,
    limit: Annotated[int | None, typer.Option(min=1, help="Triage only the split's first N scenes.")] = None,
    model: ModelOptions,
    write_goal_scores: WriteGoalScoresOption = None,
    goal_scores: Annotated[Path | None, typer.Option(
        help="The release's per-token goal logits (im/, dac/) instead of the navi model.")] = None,
    plan: PlanOptions,
    goal_source: Annotated[GoalSource | None, typer.Option(help="Where plan A's goal comes from.")] = None,
    compare_checkpoint: Annotated[str | None, typer.Option(
        help="A/B: score plan B with this checkpoint too and rank scenes by B's regression.")] = None,
    compare_set: Annotated[list[str] | None, typer.Option(
        help="A/B: plan B's parameter changes from A's as FIELD=VALUE (repeatable, or several separated by "
             "commas, as scene --compare takes them), e.g. seed=1 or goal_source=ground_truth,sigma=0.2.")] = None,
    worst: Annotated[int, typer.Option(min=0, help="Worst scenes per cause listed and recorded as .rrd.")] = 5,
    record_worst: Annotated[bool, typer.Option(help="Record the worst scenes per cause as .rrd.")] = True,
    scoring: TriageScoringOptions,
    extended_comfort: ExtendedComfortOption = True,
    progress_threshold: Annotated[float, typer.Option(
        min=0.0, max=1.0, help="EP below this is a progress failure when nothing else failed.")] = 0.5,
    workers: WorkerOptions,
    chunk_size: Annotated[int | None, typer.Option(min=1, help="Scenes per chunk handed to a worker.")] = None,
    sensitivity: Annotated[bool, typer.Option(
        help="Run the what-if sensitivity pass (each agent in range removed, each on-route light flipped, each "
             "other command) over the worst scenes only and list each one's top edits in triage.md.")] = False,
) -> None:
    """Plan and score every scene, name each failure's cause, report, and record the worst scenes per cause."""
    if sensitivity and goal_scores is not None:
        raise InvalidParameter("--sensitivity plans edited scenes, which the release's goal-score files do not "
                               "cover; drop --goal-scores or --sensitivity")
    compare_changes = {k: v.value if isinstance(v, Enum) else v  # as the run's JSON description holds them
                       for k, v in parse_plan_settings(compare_set or [], "--compare-set").items()}
    run_triage(TriageOptions(
        out, data, filter_yaml, limit, model, goal_scores, write_goal_scores, plan.changes(goal_source=goal_source),
        compare_checkpoint, compare_changes, worst, record_worst, scoring, progress_threshold, workers, chunk_size,
        extended_comfort, sensitivity))


def register(app: typer.Typer) -> None:
    app.command("triage")(triage_command)
