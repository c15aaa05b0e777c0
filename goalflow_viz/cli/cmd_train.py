"""`goalflow-viz train`: build the vocabulary, cache features and labels, and run GoalFlow's training stages.

Progress bars (rich) show each stage's loss and ETA; checkpoints and the loss log land in --out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

STAGE_CHOICES = ("all", "perception", "flow", "goal", "ego_mlp")


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train_command(
        out: Annotated[Path, typer.Option(help="Output folder (vocabulary, cache, states, checkpoint, log).")],
        data_root: Annotated[
            Path | None, typer.Option(help="OpenScene data root; default $OPENSCENE_DATA_ROOT, else the demo world.")
        ] = None,
        split: Annotated[str | None, typer.Option(help="Training split under navsim_logs/.")] = None,
        maps_root: Annotated[Path | None, typer.Option(help="nuPlan maps root; default <data-root>/maps.")] = None,
        stage: Annotated[
            list[str] | None, typer.Option(help=f"Stage(s) to run (repeatable): {', '.join(STAGE_CHOICES)}.")
        ] = None,
        epochs: Annotated[int | None, typer.Option(min=0, help="Epochs for every selected stage.")] = None,
        resume: Annotated[bool, typer.Option(help="Continue from the training states in --out.")] = False,
        max_scenes: Annotated[int | None, typer.Option(min=1, help="Use at most N training scenes.")] = None,
        config: Annotated[str, typer.Option(help="Model configuration: demo or official.")] = "demo",
        threads: Annotated[int | None, typer.Option(min=1, help="torch CPU threads.")] = None,
        seed: Annotated[int, typer.Option(help="Initialisation / vocabulary / sampling seed.")] = 0,
        vocabulary_size: Annotated[
            int | None, typer.Option(min=1, help="Goal vocabulary size N (default: the config's).")
        ] = None,
    ) -> None:
        """Train GoalFlow (stage 1 perception, stage 2 flow planner, stage 3 goal scorer) and the ego-status MLP."""
        from dataclasses import replace

        import torch
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        from goalflow_core.errors import InvalidParameter
        from goalflow_core.model.config import GoalFlowConfig
        from goalflow_core.training.stages import STAGES
        from goalflow_core.training.train import TrainPlan, train_goalflow
        from goalflow_viz.data_source import resolve_root_or_demo, resolve_split

        chosen = list(stage or ["all"])
        bad = [s for s in chosen if s not in STAGE_CHOICES]
        if bad:
            raise InvalidParameter(f"unknown --stage {bad[0]!r}; choose from {', '.join(STAGE_CHOICES)}")
        stages = STAGES if "all" in chosen else tuple(s for s in STAGES if s in chosen)
        if config not in ("demo", "official"):
            raise InvalidParameter(f"--config must be demo or official, got {config!r}")
        if threads is not None:
            torch.set_num_threads(threads)
        root, _ = resolve_root_or_demo(data_root)
        split_name = resolve_split(root, split)
        model_config = GoalFlowConfig.demo() if config == "demo" else GoalFlowConfig.official()
        if vocabulary_size is not None:
            model_config = replace(model_config, goal=replace(model_config.goal, vocabulary_size=vocabulary_size),
                                   plan=replace(model_config.plan, top_k=min(model_config.plan.top_k,
                                                                             vocabulary_size)))
        plan = TrainPlan(config=model_config, seed=seed, max_scenes=max_scenes)
        plan = replace(plan, **{s: replace(plan.settings(s), seed=seed) for s in STAGES})
        if epochs is not None:
            plan = plan.with_epochs(stages, epochs)

        columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                   TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
        with Progress(*columns, transient=False) as progress:
            tasks: dict[str, int] = {}

            def task(name: str, total: int) -> int:
                if name not in tasks:
                    tasks[name] = progress.add_task(name, total=total, info="")
                return tasks[name]

            def on_cache(name: str, done: int, total: int) -> None:
                progress.update(task(name, total), completed=done)

            def on_step(event) -> None:
                info = f"loss {event.loss:.4g} (epoch {event.epoch + 1}/{event.epochs})"
                progress.update(task(event.stage, event.total_steps), completed=event.step, info=info)

            outputs = train_goalflow(root, split_name, out, plan, stages, resume, maps_root, on_step,
                                     progress.console.print, on_cache)
        for name, result in outputs.results.items():
            last = result.history[-1]["loss"] if result.history else float("nan")
            resumed = f", resumed at step {result.resumed_from}" if result.resumed_from else ""
            typer.echo(f"{name}: {len(result.history)} steps, last loss {last:.4g}, {result.seconds:.0f} s{resumed}")
        if outputs.checkpoint is not None:
            typer.echo(f"checkpoint: {outputs.checkpoint}")
        if outputs.ego_mlp is not None:
            typer.echo(f"ego-status MLP: {outputs.ego_mlp}")
        typer.echo(f"loss curves: {outputs.log_png}")
