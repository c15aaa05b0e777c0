"""`goalflow-viz triage`: plan and score every scene of a split, name why each failed, and write a report with the
worst scenes per cause recorded as `.rrd`.

OUT/ receives triage.json (per scene), triage.md (counts per cause and driving command, the PDMS histogram
pdms_histogram.png, the worst scenes per cause linked to their recordings) and worst/<cause>/<token>.rrd. A rerun
over the same OUT resumes: scenes already scored by the same checkpoint, parameters and scoring are skipped
(`goalflow_core.triage.store`). A bad scene is reported and skipped; the exit code is 1 when any scene failed.
`--compare-checkpoint` / `--compare-set` score a plan B beside A and rank the scenes by how much B regressed.
"""

from __future__ import annotations

from contextlib import ExitStack
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer

from goalflow_core.batch import make_backend
from goalflow_core.data.fileio import check_output_folder
from goalflow_core.errors import InvalidParameter
from goalflow_core.model.types import GoalSource
from goalflow_viz.cli.options import (
    CacheDirOption,
    CheckpointOption,
    DataRootOption,
    MapsRootOption,
    NaviCheckpointOption,
    NoCacheOption,
    RayOption,
    SamplesOption,
    SeedOption,
    SigmaOption,
    SplitOption,
    StepsOption,
    TrustCheckpointOption,
    VocabularyOption,
    WriteGoalScoresOption,
    parse_plan_settings,
    plan_changes_from_flags,
    vocabulary_cache_dir,
)

COMMAND_LINE = "goalflow-viz triage"


def register(app: typer.Typer) -> None:
    @app.command("triage")
    def triage_command(
        out: Annotated[Path, typer.Option(help="Output folder: triage.json, triage.md, pdms_histogram.png and "
                                               "worst/<cause>/<token>.rrd; a rerun resumes.")] = Path("triage"),
        data_root: DataRootOption = None,
        maps_root: MapsRootOption = None,
        split: SplitOption = None,
        filter_yaml: Annotated[Path | None, typer.Option("--filter", help="NAVSIM scene-filter YAML.")] = None,
        limit: Annotated[int | None, typer.Option(min=1, help="Triage only the split's first N scenes.")] = None,
        checkpoint: CheckpointOption = "demo",
        navi_checkpoint: NaviCheckpointOption = None,
        vocabulary: VocabularyOption = None,
        trust_checkpoint: TrustCheckpointOption = False,
        cache_dir: CacheDirOption = None,
        no_cache: NoCacheOption = False,
        write_goal_scores: WriteGoalScoresOption = None,
        goal_scores: Annotated[Path | None, typer.Option(
            help="The release's per-token goal logits (im/, dac/) instead of the navi model.")] = None,
        sigma: SigmaOption = None,
        steps: StepsOption = None,
        samples: SamplesOption = None,
        seed: SeedOption = None,
        goal_source: Annotated[GoalSource | None, typer.Option(help="Where plan A's goal comes from.")] = None,
        compare_checkpoint: Annotated[str | None, typer.Option(
            help="A/B: score plan B with this checkpoint too and rank scenes by B's regression.")] = None,
        compare_set: Annotated[list[str] | None, typer.Option(
            help="A/B: plan B's parameter changes from A's as FIELD=VALUE (repeatable, or several separated by "
                 "commas, as scene --compare takes them), e.g. seed=1 or goal_source=ground_truth,sigma=0.2.")]
        = None,
        worst: Annotated[int, typer.Option(min=0, help="Worst scenes per cause listed and recorded as .rrd.")] = 5,
        record_worst: Annotated[bool, typer.Option(help="Record the worst scenes per cause as .rrd.")] = True,
        metrics_version: Annotated[str, typer.Option(help="PDMS version: v1.1 or v1.0.")] = "v1.1",
        interpolated_states: Annotated[bool, typer.Option(
            "--interpolated-states", help="Deviation from NAVSIM, for speed: score poses interpolated at 10 Hz "
            "instead of NAVSIM's LQR tracker + kinematic bicycle.")] = False,
        progress_threshold: Annotated[float, typer.Option(
            min=0.0, max=1.0, help="EP below this is a progress failure when nothing else failed.")] = 0.5,
        workers: Annotated[int | None, typer.Option(help="Worker processes (default 1, in this process); with "
                                                         "--ray, actors (default one per CPU of the cluster).")]
        = None,
        ray: RayOption = None,
        chunk_size: Annotated[int | None, typer.Option(min=1, help="Scenes per chunk handed to a worker.")] = None,
    ) -> None:
        """Plan and score every scene, name each failure's cause, report, and record the worst scenes per cause."""
        from goalflow_core.metrics import MetricsConfig
        from goalflow_core.triage import DataSpec as TriageData
        from goalflow_core.triage import PlannerSpec, TriageJob, run_triage, write_report
        from goalflow_viz.data_source import DataSpec, open_dataset
        from goalflow_viz.model_source import ModelSpec
        from goalflow_viz.recording.batch import RecordJob
        from goalflow_viz.recording.worst_scenes import record_worst_scenes

        if metrics_version not in ("v1.1", "v1.0"):
            raise InvalidParameter(f"--metrics-version must be v1.1 or v1.0, got {metrics_version!r}")
        changes = plan_changes_from_flags(sigma=sigma, steps=steps, samples=samples, seed=seed, goal_xy=None,
                                          goal_source=goal_source, keep_denoise_steps=None)
        plain_changes = {k: v.value if isinstance(v, GoalSource) else v for k, v in changes.items()}
        compare_changes = {k: v.value if isinstance(v, Enum) else v  # as the run's JSON description holds them
                           for k, v in parse_plan_settings(compare_set or [], "--compare-set").items()}
        backend = make_backend(workers, ray)  # a bad --workers or a missing Ray: one line, before anything loads
        check_output_folder(out, "--out")
        if write_goal_scores is not None:
            check_output_folder(write_goal_scores, "--write-goal-scores")
        cache = vocabulary_cache_dir(cache_dir, no_cache)
        # absolute: workers (a Ray actor may run in another folder) read and write the same paths
        out, data_root, maps_root, filter_yaml, write_goal_scores, cache = (
            None if p is None else p.absolute()
            for p in (out, data_root, maps_root, filter_yaml, write_goal_scores, cache))
        parallel = ray is not None or (workers or 1) > 1

        data = DataSpec(data_root, maps_root, split, filter_yaml)
        opened = open_dataset(data)
        dataset = opened.dataset
        tokens = dataset.tokens()[:limit] if limit else dataset.tokens()
        if not tokens:
            raise InvalidParameter(f"no scenes selected in split {dataset.split!r}")
        plan_a = PlannerSpec(checkpoint, _path(navi_checkpoint), _path(vocabulary), trust_checkpoint,
                             tuple(sorted(plain_changes.items())), _path(goal_scores), "A", _path(cache),
                             _path(write_goal_scores))
        plan_b = None
        if compare_checkpoint is not None or compare_changes:
            both = {**plain_changes, **compare_changes}
            plan_b = PlannerSpec(compare_checkpoint or checkpoint, plan_a.navi_checkpoint, plan_a.vocabulary,
                                 trust_checkpoint, tuple(sorted(both.items())), plan_a.goal_scores_dir, "B",
                                 plan_a.vocabulary_cache_dir)
        state_mode = "interpolated" if interpolated_states else "lqr_bicycle"
        job = TriageJob(TriageData(dataset.data_root, dataset.split, dataset.maps_root, filter_yaml), plan_a,
                        plan_b, MetricsConfig(version=metrics_version, state_mode=state_mode), progress_threshold,
                        torch_threads=1 if parallel else None)
        run_info: dict[str, Any] = {
            "data": opened.description, "data_root": str(dataset.data_root), "split": dataset.split,
            "maps_root": None if dataset.maps_root is None else str(dataset.maps_root),
            "checkpoint": checkpoint, "plan_changes": plain_changes, "metrics": f"{metrics_version}, {state_mode}",
            "progress_threshold": progress_threshold, "label_a": _label(checkpoint, plain_changes),
        }
        if plan_b is not None:
            run_info |= {"compare_checkpoint": plan_b.checkpoint, "compare_changes": dict(plan_b.plan_changes),
                         "label_b": _label(plan_b.checkpoint, compare_changes)}
        typer.echo(f"triage of {len(tokens)} scenes from {opened.description} on {backend.name}, into {out}",
                   err=True)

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

            summary = run_triage(job, tokens, out, backend, run_info, progress, worst=worst, chunk_size=chunk_size)
        results = summary.results
        if summary.reused:
            typer.echo(f"resumed: {summary.reused} scenes already scored in {out} were skipped", err=True)

        recorded_text = ""
        if record_worst and worst > 0 and results.records:
            record_job = RecordJob(data, ModelSpec(checkpoint, navi_checkpoint, vocabulary, trust_checkpoint, cache),
                                   tuple(changes.items()), out, torch_threads=1 if parallel else None,
                                   command_line=COMMAND_LINE)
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

                batch_summary, kept = record_worst_scenes(results, out, worst, record_job, backend, started,
                                                          recorded)
            write_report(out, results, worst)  # again, now linking the recordings
            recorded_text = f"; {len(batch_summary.written) + kept} worst-scene recordings under {out / 'worst'}" \
                            + (f" ({kept} kept from an earlier run)" if kept else "")
        md_path, png_path = summary.report or (out / "triage.md", out / "pdms_histogram.png")
        typer.echo(f"triaged {len(results.records)} scenes in {summary.seconds:.1f} s ({summary.scored} scored now, "
                   f"{summary.reused} reused, {len(summary.failed)} failed) on {backend.name}")
        typer.echo(_cause_line(results))
        typer.echo(f"report: {md_path}, histogram: {png_path}{recorded_text}")
        if summary.stopped_by is not None:
            typer.echo(f"stopped early: {summary.stopped_by.error}", err=True)
        if summary.failed:
            typer.echo(f"{len(summary.failed)} scenes failed:")
            for failure in summary.failed:
                typer.echo(f"  {failure.token}: {failure.error}")
            raise typer.Exit(code=1)


def _path(value: Path | None) -> str | None:
    return None if value is None else str(value)


def _label(checkpoint: str, changes: dict[str, object]) -> str:
    shown = ", ".join(f"{k}={v}" for k, v in sorted(changes.items()))
    return f"{Path(checkpoint).name}" + (f" ({shown})" if shown else "")


def _cause_line(results) -> str:
    from goalflow_core.triage.ranking import cause_counts

    counts = cause_counts(results.records)
    return "causes: " + ", ".join(f"{cause.label} {n}" for cause, n in counts.items())
