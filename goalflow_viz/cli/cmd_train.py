"""`goalflow-viz train`: build the vocabulary, cache features and labels, and run GoalFlow's training stages.

Progress bars (rich) show each stage's loss and ETA; checkpoints and the loss log land in --out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from goalflow_core.errors import InvalidParameter
from goalflow_viz.cli.options import DataOptions, with_option_bundles

if TYPE_CHECKING:  # the training layer (torch) loads when the command runs
    from goalflow_core.training.train import TrainOutputs, TrainPlan

STAGE_CHOICES = ("all", "perception", "flow", "goal", "ego_mlp")
CONFIG_CHOICES = ("demo", "official")


@dataclass(frozen=True)
class TrainOptions:
    """The parsed command line of `train`.

    Attributes:
        out: the output folder (vocabulary, cache, states, checkpoint, log); data: the training split.
        stages: the --stage choices given (["all"] by default); epochs: for every selected stage.
        resume: continue from the training states in `out`; max_scenes: use at most this many scenes.
        config / vocabulary_size: the model configuration and its goal vocabulary size (None: the config's).
        threads: torch CPU threads; seed: initialisation / vocabulary / sampling seed.
    """

    out: Path
    data: DataOptions
    stages: tuple[str, ...] = ("all",)
    epochs: int | None = None
    resume: bool = False
    max_scenes: int | None = None
    config: str = "demo"
    threads: int | None = None
    seed: int = 0
    vocabulary_size: int | None = None


def selected_stages(options: TrainOptions) -> tuple[str, ...]:
    """The training stages to run, in training order (InvalidParameter for an unknown one or config)."""
    from goalflow_core.training.stages import STAGES

    bad = [s for s in options.stages if s not in STAGE_CHOICES]
    if bad:
        raise InvalidParameter(f"unknown --stage {bad[0]!r}; choose from {', '.join(STAGE_CHOICES)}")
    if options.config not in CONFIG_CHOICES:
        raise InvalidParameter(f"--config must be demo or official, got {options.config!r}")
    return STAGES if "all" in options.stages else tuple(s for s in STAGES if s in options.stages)


def train_plan(options: TrainOptions, stages: tuple[str, ...]) -> TrainPlan:
    """The model configuration (with --vocabulary-size), the seed in every stage and --epochs."""
    from goalflow_core.model.config import GoalFlowConfig
    from goalflow_core.training.stages import STAGES
    from goalflow_core.training.train import TrainPlan

    model_config = GoalFlowConfig.demo() if options.config == "demo" else GoalFlowConfig.official()
    size = options.vocabulary_size
    if size is not None:
        model_config = replace(model_config, goal=replace(model_config.goal, vocabulary_size=size),
                               plan=replace(model_config.plan, top_k=min(model_config.plan.top_k, size)))
    plan = TrainPlan(config=model_config, seed=options.seed, max_scenes=options.max_scenes)
    plan = replace(plan, **{s: replace(plan.settings(s), seed=options.seed) for s in STAGES})
    return plan if options.epochs is None else plan.with_epochs(stages, options.epochs)


def train_with_progress(options: TrainOptions, plan: TrainPlan, stages: tuple[str, ...]) -> TrainOutputs:
    """Cache features and labels, then train each stage, with a progress bar per stage (loss and ETA)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from goalflow_core.training.train import train_goalflow
    from goalflow_viz.data_source import resolve_root_or_demo, resolve_split

    root, _ = resolve_root_or_demo(options.data.data_root)
    split_name = resolve_split(root, options.data.split)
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

        return train_goalflow(root, split_name, options.out, plan, stages, options.resume, options.data.maps_root,
                              on_step, progress.console.print, on_cache)


def print_outputs(outputs: TrainOutputs) -> None:
    """Each stage's steps, last loss and time; where the checkpoint, the MLP and the loss curves are."""
    for name, result in outputs.results.items():
        last = result.history[-1]["loss"] if result.history else float("nan")
        resumed = f", resumed at step {result.resumed_from}" if result.resumed_from else ""
        typer.echo(f"{name}: {len(result.history)} steps, last loss {last:.4g}, {result.seconds:.0f} s{resumed}")
    if outputs.checkpoint is not None:
        typer.echo(f"checkpoint: {outputs.checkpoint}")
    if outputs.ego_mlp is not None:
        typer.echo(f"ego-status MLP: {outputs.ego_mlp}")
    typer.echo(f"loss curves: {outputs.log_png}")


def run_train(options: TrainOptions) -> None:
    """Check the stages and config, build the training plan, train, and say what was written."""
    import torch

    stages = selected_stages(options)
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    print_outputs(train_with_progress(options, train_plan(options, stages), stages))


@with_option_bundles
def train_command(
    *,
    out: Annotated[Path, typer.Option(help="Output folder (vocabulary, cache, states, checkpoint, log).")],
    data: DataOptions,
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
    run_train(TrainOptions(out, data, tuple(stage or ["all"]), epochs, resume, max_scenes, config, threads, seed,
                           vocabulary_size))


def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
