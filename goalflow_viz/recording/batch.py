"""Write `.rrd` recordings of many scenes on a `goalflow_core.batch` backend (this process, local worker processes
or Ray actors); each one goes through `recording.sinks.write_replan` (built in memory, then temp file + rename).

A bad scene in a batch is reported and skipped; the batch summary lists what failed and why. A full disk stops the
batch (every later scene would fail the same way) and the scenes it did not attempt are listed. The backend owns the
workers: they ignore Ctrl-C (the driver stops them) and die with the driver, so a killed `record` leaves no orphans
recording on. Each recording is written by the worker that made it, straight into the output folder.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from goalflow_core.batch import Backend, ItemOutcome, LocalPool
from goalflow_core.compute.thread_policy import ThreadPolicy
from goalflow_core.data.fileio import describe_write_error, remove_stale_temps
from goalflow_core.errors import OutputError
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_viz.data_source import DataSpec, OpenedDataset, open_dataset
from goalflow_viz.model_source import LoadedPlanner, ModelSpec, load_planner
from goalflow_viz.planned_scene import PlannedScene, open_loaded_scene, plan_scene
from goalflow_viz.recording.sinks import write_replan
from goalflow_viz.replan import Replan

NOT_ATTEMPTED_PREFIX = "not attempted"  # how goalflow_core.batch reports the items a stopped batch left

PropertyValue = str | int | float | bool


@dataclass(frozen=True)
class RecordingNote:
    """Why a recording was made, stated in the recording itself (e.g. the triaged failure it shows).

    Attributes:
        heading: Markdown put above the scene summary.
        property_name: the recording property (beside `goalflow`) that holds `properties`.
        properties: name -> value, sent as `property_name`.
    """

    heading: str
    property_name: str
    properties: tuple[tuple[str, PropertyValue], ...] = ()


def batch_replan(planned: PlannedScene, command_line: str = "", note: RecordingNote | None = None,
                 lidar_colour: str = "height") -> Replan:
    """One plan as a batch recording's re-plan; `note` says why it was recorded."""
    if note is None:
        return Replan(planned, command_line=command_line, lidar_colour=lidar_colour)
    return Replan(planned, command_line=command_line, lidar_colour=lidar_colour, heading=note.heading,
                  properties=((note.property_name, note.properties),))


@dataclass(frozen=True)
class RecordTarget:
    """Where one scene's recording goes instead of `<out_dir>/<token>.rrd`, and what it says about itself."""

    path: Path
    note: RecordingNote | None = None


@dataclass(frozen=True)
class RecordJob:
    """Everything a worker needs to record scenes; picklable, and the batch's worker setup (`job()` opens the
    data and loads the model once, and returns the per-token function).

    Attributes:
        data / model: the data source and the model, as the flags give them.
        plan_changes: PlanParams fields to change from the model config's defaults.
        out_dir: where `<token>.rrd` files go.
        with_metrics: score trajectories when a map exists.
        torch_threads: intra-op threads per worker on a quiet machine (None: the CPUs it may use); each scene
            takes one fewer for every core other work keeps busy (`goalflow_core.compute.ThreadPolicy`).
        targets: token -> RecordTarget for tokens recorded elsewhere or with a note (e.g. triage's worst scenes).
        command_line: what the recordings' summaries name as the command.
        goal_scores_out: also write each scene's navi logits as the release's per-token goal-score files here
            (`--write-goal-scores`; a later run reads them with `--goal-scores`), or None.
        metrics_config: how the trajectories are scored (`--metrics-version`); None: the default (v1.1).
    """

    data: DataSpec
    model: ModelSpec
    plan_changes: tuple[tuple[str, object], ...]
    out_dir: Path
    with_metrics: bool = True
    torch_threads: int | None = None
    targets: Mapping[str, RecordTarget] = field(default_factory=dict)
    command_line: str = ""
    goal_scores_out: Path | None = None
    metrics_config: MetricsConfig | None = None

    def target(self, token: str) -> RecordTarget:
        return self.targets.get(token) or RecordTarget(self.out_dir / f"{token}.rrd")

    def __call__(self) -> RecordSceneFunction:
        return RecordSceneFunction(self, open_dataset(self.data), load_planner(self.model),
                                   ThreadPolicy(self.torch_threads))


@dataclass(frozen=True)
class RecordSceneFunction:
    """token -> (path written, size in bytes), with the split open and the model loaded (what a worker holds)."""

    job: RecordJob
    opened: OpenedDataset
    model: LoadedPlanner
    threads: ThreadPolicy = field(default_factory=ThreadPolicy)

    def __call__(self, token: str) -> tuple[Path, int]:
        self.threads.apply()
        session = open_loaded_scene(self.opened, token, self.model, self.job.metrics_config)
        params = session.default_params(**dict(self.job.plan_changes))
        planned = plan_scene(session, params, with_metrics=self.job.with_metrics)
        if self.job.goal_scores_out is not None:
            from goalflow_core.model.goal_score_files import write_encoding_goal_scores

            write_encoding_goal_scores(self.job.goal_scores_out, session.encoding)
        target = self.job.target(token)
        path = write_replan(batch_replan(planned, self.job.command_line, target.note), target.path)
        return path, path.stat().st_size


@dataclass(frozen=True)
class _Loaded:
    """A worker setup that hands over a split and a model this process already holds (the in-process path)."""

    job: RecordJob
    opened: OpenedDataset | None
    model: LoadedPlanner | None

    def __call__(self) -> RecordSceneFunction:
        opened = self.opened if self.opened is not None else open_dataset(self.job.data)
        model = self.model if self.model is not None else load_planner(self.job.model)
        return RecordSceneFunction(self.job, opened, model, ThreadPolicy(self.job.torch_threads))


@dataclass(frozen=True)
class SceneOutcome:
    """One scene of a batch: the file written, or why it failed."""

    token: str
    path: Path | None
    error: str | None
    seconds: float
    size_bytes: int = 0


@dataclass
class BatchSummary:
    """What a batch did."""

    outcomes: list[SceneOutcome] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def written(self) -> list[SceneOutcome]:
        return [o for o in self.outcomes if o.error is None]

    @property
    def failed(self) -> list[SceneOutcome]:
        return [o for o in self.outcomes if o.error is not None]

    def text(self) -> str:
        total_mb = sum(o.size_bytes for o in self.written) / 1e6
        lines = [f"wrote {len(self.written)}/{len(self.outcomes)} recordings ({total_mb:.1f} MB) in "
                 f"{self.seconds:.1f} s"]
        if self.failed:
            lines.append(f"{len(self.failed)} failed:")
            lines += [f"  {o.token}: {o.error}" for o in self.failed]
        return "\n".join(lines)


def _scene_outcome(outcome: ItemOutcome, stopped_by: ItemOutcome | None) -> SceneOutcome:
    if outcome.ok:
        path, size = outcome.value
        return SceneOutcome(outcome.item, Path(path), None, outcome.seconds, size)
    error = outcome.error or "failed"
    if stopped_by is not None and error.startswith(NOT_ATTEMPTED_PREFIX):
        setup = (stopped_by.error or "").startswith("worker setup failed")
        reason = "the workers could not start" if setup else "the disk is full"
        error = f"not recorded: {reason} (see {stopped_by.item})"
    return SceneOutcome(outcome.item, None, error, outcome.seconds)


def record_scenes(
    job: RecordJob, tokens: Sequence[str], backend: Backend | None = None,
    on_done: Callable[[SceneOutcome], None] | None = None, opened: OpenedDataset | None = None,
    model: LoadedPlanner | None = None,
) -> BatchSummary:
    """Record `tokens` on `backend` (None: this process). A split and a model already open (`opened`, `model`) are
    used when the scenes run in this process.

    `on_done` is called in this process after each scene (progress bars). Temps that dead processes left in the
    output folders are removed first.
    """
    start = time.perf_counter()
    summary = BatchSummary()
    backend = backend if backend is not None else LocalPool(1)
    folders = {job.out_dir} | {job.target(token).path.parent for token in tokens}
    for folder in sorted(folders):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(describe_write_error(folder, exc)) from exc
        remove_stale_temps(folder, "*.rrd")
    in_process = isinstance(backend, LocalPool) and (backend.workers <= 1 or len(tokens) <= 1)
    setup = _Loaded(job, opened, model) if in_process else job
    stopped_by: ItemOutcome | None = None
    for item in backend.run(setup, list(tokens)):
        outcome = _scene_outcome(item, stopped_by)
        if item.fatal and stopped_by is None:
            stopped_by = item
        summary.outcomes.append(outcome)
        if on_done is not None:
            on_done(outcome)
    order = {token: i for i, token in enumerate(tokens)}
    summary.outcomes.sort(key=lambda o: order.get(o.token, len(order)))
    summary.seconds = time.perf_counter() - start
    return summary
