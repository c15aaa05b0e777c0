"""`goalflow-viz eval`: score held-out scenes and print the paper-shaped tables (Markdown)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from goalflow_viz.cli.options import (
    CacheDirOption,
    NoCacheOption,
    RayOption,
    WriteGoalScoresOption,
    plan_flag_check,
    vocabulary_cache_dir,
)


def register(app: typer.Typer) -> None:
    @app.command("eval")
    def eval_command(
        data_root: Annotated[
            Path | None, typer.Option(help="OpenScene data root; default $OPENSCENE_DATA_ROOT, else the demo world.")
        ] = None,
        split: Annotated[str | None, typer.Option(help="Held-out split under navsim_logs/.")] = None,
        maps_root: Annotated[Path | None, typer.Option(help="nuPlan maps root; default <data-root>/maps.")] = None,
        checkpoint: Annotated[str, typer.Option(help="'demo' (shipped) or one of our checkpoint files.")] = "demo",
        ego_mlp: Annotated[
            Path | None, typer.Option(help="Ego-status MLP file; default ego_mlp.pt next to the checkpoint "
                                      "(the shipped baseline for demo).")
        ] = None,
        max_scenes: Annotated[int | None, typer.Option(min=1, help="Evaluate at most N scenes.")] = None,
        samples: Annotated[int, typer.Option(help="Trajectories per plan (paper 128).",
                                             callback=plan_flag_check("samples", "--samples"))] = 128,
        seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
        metrics_version: Annotated[str, typer.Option(help="PDMS version: v1.1 or v1.0.")] = "v1.1",
        interpolated_states: Annotated[bool, typer.Option(
            "--interpolated-states", help="Deviation from NAVSIM, for speed: score the poses interpolated at 10 Hz "
            "instead of simulating them with NAVSIM's LQR tracker + kinematic bicycle (the default).")] = False,
        output: Annotated[Path | None, typer.Option(help="Also write the Markdown tables to this file.")] = None,
        threads: Annotated[int | None, typer.Option(min=1, help="torch CPU threads.")] = None,
        workers: Annotated[int | None, typer.Option(help="Worker processes (default 1, in this process); with "
                                                         "--ray, actors (default one per CPU of the cluster).")]
        = None,
        ray: RayOption = None,
        cache_dir: CacheDirOption = None,
        no_cache: NoCacheOption = False,
        write_goal_scores: WriteGoalScoresOption = None,
    ) -> None:
        """Evaluate constant velocity, the ego-status MLP, GoalFlow (+ GT goal) and the human; ablations T and sigma."""
        import torch
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        from goalflow_core.batch import make_backend
        from goalflow_core.data.openscene import NavsimDataset
        from goalflow_core.data.scene_filter import SceneFilter
        from goalflow_core.errors import InvalidParameter
        from goalflow_core.metrics import MetricsConfig
        from goalflow_core.training.evaluate import EvalSettings, evaluate_planner
        from goalflow_core.training.train import load_ego_mlp
        from goalflow_viz.data_source import resolve_root_or_demo, resolve_split
        from goalflow_viz.model_source import GoalScoreWritingPlanner, ModelSpec, demo_checkpoint_path, load_planner

        backend = make_backend(workers, ray) if (ray is not None or (workers or 1) > 1) else None
        if write_goal_scores is not None:
            if backend is not None:
                raise InvalidParameter("--write-goal-scores writes from this process; drop --workers / --ray (or "
                                       "write the files with `record` or `triage`)")
            from goalflow_core.data.fileio import check_output_folder

            check_output_folder(write_goal_scores, "--write-goal-scores")
        if threads is not None:
            torch.set_num_threads(threads)
        loaded = load_planner(ModelSpec(checkpoint, vocabulary_cache_dir=vocabulary_cache_dir(cache_dir, no_cache)))
        if loaded.random_weights:
            typer.echo("warning: no shipped demo checkpoint; evaluating random weights", err=True)
        mlp_path = ego_mlp
        if mlp_path is None:
            ckpt_path = demo_checkpoint_path() if checkpoint == "demo" else Path(checkpoint)
            if ckpt_path is not None:
                for candidate in (ckpt_path.parent / "ego_mlp.pt", ckpt_path.parent / "ego_mlp_baseline.pt"):
                    if candidate.is_file():
                        mlp_path = candidate
                        break
        mlp = load_ego_mlp(mlp_path) if mlp_path is not None else None
        if mlp is None:
            typer.echo("warning: no ego-status MLP file; its row is left out (pass --ego-mlp)", err=True)
        root, _ = resolve_root_or_demo(data_root)
        split_name = resolve_split(root, split)
        dataset = NavsimDataset(root, split_name, maps_root, SceneFilter(max_scenes=max_scenes))
        tokens = dataset.tokens()
        if not tokens:
            raise InvalidParameter(f"split {split_name!r} has no scenes with 10 future frames to evaluate")
        state_mode = "interpolated" if interpolated_states else "lqr_bicycle"
        settings = EvalSettings(samples=samples, seed=seed,
                                metrics=MetricsConfig(version=metrics_version, state_mode=state_mode))
        columns = (TextColumn("eval"), BarColumn(), TextColumn("{task.completed}/{task.total} scenes"),
                   TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
        with Progress(*columns, transient=True) as progress:
            task = progress.add_task("eval", total=len(tokens))
            if backend is None:
                planner = loaded.planner if write_goal_scores is None else \
                    GoalScoreWritingPlanner(loaded.planner, write_goal_scores)
                report = evaluate_planner(planner, dataset, tokens, mlp, settings,
                                          lambda done, _total: progress.update(task, completed=done))
            else:  # one scene per item; the per-scene reports are joined here, in token order
                from goalflow_core.training.eval_job import EvalJob, join_reports

                if loaded.random_weights:
                    raise InvalidParameter("--workers / --ray need a checkpoint file (no demo checkpoint is installed)")
                job = EvalJob(Path(loaded.checkpoint), root, split_name, maps_root, mlp_path if mlp else None,
                              settings, torch_threads=threads or 1)
                reports = {}
                for outcome in backend.run(job, tokens):
                    if outcome.ok:
                        reports[outcome.item] = outcome.value
                    else:
                        progress.console.print(f"skipped {outcome.item}: {outcome.error}")
                    progress.advance(task)
                if not reports:
                    raise InvalidParameter(f"no scene of split {split_name!r} could be evaluated")
                report = join_reports([reports[t] for t in tokens if t in reports])
        text = f"Checkpoint: {loaded.checkpoint}; split {split_name!r}\n\n" + report.to_markdown()
        typer.echo(text)
        if output is not None:
            output.parent.mkdir(parents=True, exist_ok=True)
            tmp = output.with_name(f".{output.name}.tmp")
            tmp.write_text(text + "\n")
            tmp.replace(output)
