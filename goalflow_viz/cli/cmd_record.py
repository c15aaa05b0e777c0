"""`goalflow-viz record TOKENS... | --filter YAML | --all`: one `.rrd` per scene, with a progress bar.

A bad scene is reported and skipped; the summary lists what failed and why, and the exit code is non-zero when any
scene failed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from goalflow_core.batch import make_backend
from goalflow_core.data.fileio import check_output_folder
from goalflow_core.errors import InvalidParameter
from goalflow_viz.cli.options import (
    CacheDirOption,
    CheckpointOption,
    DataRootOption,
    MapsRootOption,
    MetricsOption,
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
    loud_warning,
    plan_changes_from_flags,
    vocabulary_cache_dir,
)


def register(app: typer.Typer) -> None:
    @app.command("record")
    def record_command(
        tokens: Annotated[list[str] | None, typer.Argument(help="Scene tokens to record.")] = None,
        filter_yaml: Annotated[Path | None, typer.Option("--filter", help="NAVSIM scene-filter YAML: record "
                                                                          "every scene it selects.")] = None,
        all_scenes: Annotated[bool, typer.Option("--all", help="Record every scene of the split.")] = False,
        out: Annotated[Path, typer.Option(help="Output folder (one <token>.rrd per scene).")] = Path("recordings"),
        workers: Annotated[int | None, typer.Option(help="Worker processes (default 1, in this process); with "
                                                         "--ray, actors (default one per CPU of the cluster).")]
        = None,
        ray: RayOption = None,
        data_root: DataRootOption = None,
        maps_root: MapsRootOption = None,
        split: SplitOption = None,
        checkpoint: CheckpointOption = "demo",
        navi_checkpoint: NaviCheckpointOption = None,
        vocabulary: VocabularyOption = None,
        sigma: SigmaOption = None,
        steps: StepsOption = None,
        samples: SamplesOption = None,
        seed: SeedOption = None,
        denoise_steps: Annotated[bool, typer.Option(help="Log every x_t on a denoise_step timeline.")] = True,
        metrics: MetricsOption = True,
        trust_checkpoint: TrustCheckpointOption = False,
        cache_dir: CacheDirOption = None,
        no_cache: NoCacheOption = False,
        write_goal_scores: WriteGoalScoresOption = None,
    ) -> None:
        """Write one .rrd per scene for reviews; bad scenes are reported and skipped."""
        from goalflow_viz.data_source import DataSpec, open_dataset
        from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING, ModelSpec, load_planner
        from goalflow_viz.recording import batch

        chosen = [name for name, on in (("TOKENS", bool(tokens)), ("--filter", filter_yaml is not None),
                                        ("--all", all_scenes)) if on]
        if len(chosen) != 1:
            raise InvalidParameter("give exactly one of TOKENS..., --filter YAML or --all"
                                   + (f" (got {', '.join(chosen)})" if chosen else ""))
        backend = make_backend(workers, ray)  # a bad --workers or a missing Ray: one line, before anything loads
        check_output_folder(out, "--out")  # before the split and the model load, not after
        if write_goal_scores is not None:
            check_output_folder(write_goal_scores, "--write-goal-scores")
        # absolute: workers (a Ray actor may run in another folder) read and write the same paths
        out, data_root, maps_root, filter_yaml, write_goal_scores = (
            None if p is None else p.absolute() for p in (out, data_root, maps_root, filter_yaml, write_goal_scores))
        data = DataSpec(data_root, maps_root, split, filter_yaml)
        opened = open_dataset(data)
        todo = list(dict.fromkeys(tokens)) if tokens else opened.dataset.tokens()
        if not todo:
            raise InvalidParameter(f"no scenes selected in split {opened.dataset.split!r}")
        changes = plan_changes_from_flags(sigma=sigma, steps=steps, samples=samples, seed=seed, goal_xy=None,
                                          goal_source=None, keep_denoise_steps=denoise_steps)
        parallel = ray is not None or (workers or 1) > 1
        job = batch.RecordJob(
            data=data, model=ModelSpec(checkpoint, navi_checkpoint, vocabulary, trust_checkpoint,
                                       vocabulary_cache_dir(cache_dir, no_cache)),
            plan_changes=tuple(changes.items()), out_dir=out, with_metrics=metrics,
            torch_threads=1 if parallel else None, goal_scores_out=write_goal_scores,
        )
        model = None
        if not parallel:
            model = load_planner(job.model)
            if model.random_weights:
                typer.echo(loud_warning(RANDOM_WEIGHTS_WARNING), err=True)
        with typer.progressbar(length=len(todo), label=f"recording {len(todo)} scenes", file=None) as bar:
            def done(outcome: batch.SceneOutcome) -> None:
                if outcome.error is not None:
                    typer.echo(f"\nskipped {outcome.token}: {outcome.error}", err=True)
                bar.update(1)

            summary = batch.record_scenes(job, todo, backend, done, opened=opened, model=model)
        typer.echo(summary.text())
        if summary.failed:
            raise typer.Exit(code=1)
