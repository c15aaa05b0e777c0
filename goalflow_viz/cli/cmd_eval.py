"""`goalflow-viz eval`: score held-out scenes and print the paper-shaped tables (Markdown): NAVSIM v1.1's PDMS
columns by default, v2.2's EPDMS columns with `--metrics-version v2.2` (EC against the previous frame's plans unless
`--no-extended-comfort`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from goalflow_core.data.fileio import atomic_write_bytes, check_output_file, describe_write_error
from goalflow_core.errors import InvalidParameter, OutputError
from goalflow_viz.cli.options import (
    CacheDirOption,
    DataOptions,
    ExtendedComfortOption,
    ModelOptions,
    NoCacheOption,
    ScoringOptions,
    WorkerOptions,
    WriteGoalScoresOption,
    check_output_folders,
    plan_flag_check,
    with_option_bundles,
)

if TYPE_CHECKING:  # the training layer loads when the command runs
    from goalflow_core.batch import Backend
    from goalflow_core.data.openscene import NavsimDataset
    from goalflow_core.training.evaluate import EvalReport, EvalSettings
    from goalflow_viz.model_source import LoadedPlanner


@dataclass(frozen=True)
class EvalOptions:
    """The parsed command line of `eval`.

    Attributes:
        data / max_scenes: the held-out split and how many of its scenes.
        model: the checkpoint ('demo' or one of our files) and its vocabulary-decoder cache.
        ego_mlp: the ego-status MLP file (None: ego_mlp.pt next to the checkpoint).
        samples / seed / scoring: how plans are sampled and scored; extended_comfort: v2.2's EC against each
            scene's previous frame (planned too).
        output: also write the tables there; threads: torch CPU threads.
        workers: where scenes run; write_goal_scores: also write each scene's navi logits there.
    """

    data: DataOptions
    model: ModelOptions
    ego_mlp: Path | None = None
    max_scenes: int | None = None
    samples: int = 128
    seed: int = 0
    scoring: ScoringOptions = ScoringOptions()
    output: Path | None = None
    threads: int | None = None
    workers: WorkerOptions = WorkerOptions()
    write_goal_scores: Path | None = None
    extended_comfort: bool = True


def eval_backend(options: EvalOptions) -> Backend | None:
    """The backend of --workers / --ray (None: every scene in this process), the outputs checked before loading."""
    backend = options.workers.backend() if options.workers.parallel else None
    if options.write_goal_scores is not None and backend is not None:
        raise InvalidParameter("--write-goal-scores writes from this process; drop --workers / --ray (or write "
                               "the files with `record` or `triage`)")
    check_output_folders(("--write-goal-scores", options.write_goal_scores))
    if options.output is not None:
        check_output_file(options.output, "--output")
    return backend


@dataclass(frozen=True)
class EvalInputs:
    """What an evaluation runs on: the planner, the ego-status MLP (and its file), the scenes and the settings."""

    loaded: LoadedPlanner
    mlp: object | None
    mlp_path: Path | None
    dataset: NavsimDataset
    tokens: list[str]
    settings: EvalSettings


def ego_mlp_path(options: EvalOptions) -> Path | None:
    """--ego-mlp, else ego_mlp.pt (or ego_mlp_baseline.pt) next to the checkpoint."""
    from goalflow_viz.model_source import DEMO_CHECKPOINT, demo_checkpoint_path

    if options.ego_mlp is not None:
        return options.ego_mlp
    checkpoint = options.model.checkpoint
    ckpt_path = demo_checkpoint_path() if checkpoint == DEMO_CHECKPOINT else Path(checkpoint)
    if ckpt_path is None:
        return None
    candidates = (ckpt_path.parent / "ego_mlp.pt", ckpt_path.parent / "ego_mlp_baseline.pt")
    return next((candidate for candidate in candidates if candidate.is_file()), None)


def eval_inputs(options: EvalOptions) -> EvalInputs:
    """Load the planner and the ego-status MLP (each missing one said), open the split (at most --max-scenes)."""
    from goalflow_core.training.evaluate import EvalSettings
    from goalflow_core.training.train import load_ego_mlp
    from goalflow_viz.data_source import open_dataset
    from goalflow_viz.model_source import load_planner

    loaded = load_planner(options.model.spec())
    if loaded.random_weights:
        typer.echo("warning: no shipped demo checkpoint; evaluating random weights", err=True)
    mlp_path = ego_mlp_path(options)
    mlp = load_ego_mlp(mlp_path) if mlp_path is not None else None
    if mlp is None:
        typer.echo("warning: no ego-status MLP file; its row is left out (pass --ego-mlp)", err=True)
    dataset = open_dataset(options.data.spec(max_scenes=options.max_scenes)).dataset
    tokens = dataset.tokens()
    if not tokens:
        raise InvalidParameter(f"split {dataset.split!r} has no scenes with 10 future frames to evaluate")
    settings = EvalSettings(samples=options.samples, seed=options.seed, metrics=options.scoring.config(),
                            extended_comfort=options.extended_comfort)
    return EvalInputs(loaded, mlp, mlp_path if mlp else None, dataset, tokens, settings)


def evaluate_on_workers(inputs: EvalInputs, backend: Backend, threads: int | None, progress, task) -> EvalReport:
    """One scene per item on `backend`; the per-scene reports joined here, in token order."""
    from goalflow_core.training.eval_job import EvalJob, join_reports

    if inputs.loaded.random_weights:
        raise InvalidParameter("--workers / --ray need a checkpoint file (no demo checkpoint is installed)")
    dataset = inputs.dataset
    job = EvalJob(Path(inputs.loaded.checkpoint), dataset.data_root, dataset.split, dataset.maps_root,
                  inputs.mlp_path, inputs.settings, torch_threads=threads or 1)
    reports = {}
    for outcome in backend.run(job, inputs.tokens):
        if outcome.ok:
            reports[outcome.item] = outcome.value
        else:
            progress.console.print(f"skipped {outcome.item}: {outcome.error}")
        progress.advance(task)
    if not reports:
        raise InvalidParameter(f"no scene of split {dataset.split!r} could be evaluated")
    return join_reports([reports[t] for t in inputs.tokens if t in reports])


def evaluate_with_progress(options: EvalOptions, backend: Backend | None, inputs: EvalInputs) -> EvalReport:
    """Every baseline and ablation on the held-out scenes, in this process or on the workers, with a progress bar."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from goalflow_core.training.evaluate import evaluate_planner
    from goalflow_viz.model_source import GoalScoreWritingPlanner

    columns = (TextColumn("eval"), BarColumn(), TextColumn("{task.completed}/{task.total} scenes"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, transient=True) as progress:
        task = progress.add_task("eval", total=len(inputs.tokens))
        if backend is not None:
            return evaluate_on_workers(inputs, backend, options.threads, progress, task)
        planner = inputs.loaded.planner if options.write_goal_scores is None else \
            GoalScoreWritingPlanner(inputs.loaded.planner, options.write_goal_scores)
        return evaluate_planner(planner, inputs.dataset, inputs.tokens, inputs.mlp, inputs.settings,
                                lambda done, _total: progress.update(task, completed=done))


def write_tables(path: Path, text: str) -> None:
    """`text` into `path`, whole or not at all; a failed write is one line (OutputError)."""
    try:
        atomic_write_bytes(path, text.encode())
    except OSError as exc:
        raise OutputError(describe_write_error(path, exc)) from exc


def run_eval(options: EvalOptions) -> None:
    """Check the flags and the outputs, load the planner and the scenes, evaluate, print the tables (and write
    them)."""
    import torch

    backend = eval_backend(options)
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    inputs = eval_inputs(options)
    report = evaluate_with_progress(options, backend, inputs)
    text = f"Checkpoint: {inputs.loaded.checkpoint}; split {inputs.dataset.split!r}\n\n" + report.to_markdown()
    typer.echo(text)
    if options.output is not None:
        write_tables(options.output, text + "\n")


@with_option_bundles
def eval_command(
    *,
    data: DataOptions,
    checkpoint: Annotated[str, typer.Option(help="'demo' (shipped) or one of our checkpoint files.")] = "demo",
    ego_mlp: Annotated[Path | None, typer.Option(
        help="Ego-status MLP file; default ego_mlp.pt next to the checkpoint (the shipped baseline for demo).")]
    = None,
    max_scenes: Annotated[int | None, typer.Option(min=1, help="Evaluate at most N scenes.")] = None,
    samples: Annotated[int, typer.Option(help="Trajectories per plan (paper 128).",
                                         callback=plan_flag_check("samples", "--samples"))] = 128,
    seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
    scoring: ScoringOptions,
    extended_comfort: ExtendedComfortOption = True,
    output: Annotated[Path | None, typer.Option(help="Also write the Markdown tables to this file.")] = None,
    threads: Annotated[int | None, typer.Option(min=1, help="torch CPU threads.")] = None,
    workers: WorkerOptions,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
    write_goal_scores: WriteGoalScoresOption = None,
) -> None:
    """Evaluate constant velocity, the ego-status MLP, GoalFlow (+ GT goal) and the human; ablations T and sigma."""
    model = ModelOptions(checkpoint, cache_dir=cache_dir, no_cache=no_cache)  # eval takes our checkpoint files only
    run_eval(EvalOptions(data, model, ego_mlp, max_scenes, samples, seed, scoring, output, threads, workers,
                         write_goal_scores, extended_comfort))


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
