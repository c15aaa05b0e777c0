"""Write `.rrd` recordings: one scene atomically (temp file + rename), or many scenes with optional worker processes.

A bad scene in a batch is reported and skipped; the batch summary lists what failed and why.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from queue import Empty

import rerun as rr

from goalflow_core.model.types import PlanParams, PlanResult
from goalflow_viz import paths
from goalflow_viz.session import LoadedPlanner, SceneSession, load_planner, log_scene, open_scene_session


def temp_path_for(path: Path) -> Path:
    """A hidden sibling of `path` (same folder, so the final rename is atomic)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextmanager
def atomic_rrd(path: Path, recording_id: str | None = None) -> Iterator[rr.RecordingStream]:
    """A recording whose only sink is a temp file; on success the file is finalised and renamed to `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(path)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=recording_id)
    rec.set_sinks(rr.FileSink(str(tmp)))
    try:
        yield rec
        rec.flush()
        rec.disconnect()  # closes the file sink, which writes the footer
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_scene_recording(
    session: SceneSession, params: PlanParams, path: Path, command_line: str = "", with_metrics: bool = True,
    result: PlanResult | None = None, recording_id: str | None = None, lidar_colour: str = "height",
) -> Path:
    """Log one scene to `path` (temp file + rename) and return it; `result` reuses a plan already made."""
    with atomic_rrd(path, recording_id) as rec:
        log_scene(rec, session, params, command_line, with_metrics, result, lidar_colour)
    return Path(path)


@dataclass(frozen=True)
class RecordJob:
    """Everything a worker needs to record scenes (picklable for worker processes).

    Attributes:
        data_root / maps_root / split / filter_yaml: the data source (as the CLI flags give them).
        checkpoint / navi_checkpoint / vocabulary: the model (see session.load_planner).
        plan_changes: PlanParams fields to change from the model config's defaults.
        out_dir: where `<token>.rrd` files go.
        with_metrics: score trajectories when a map exists.
        torch_threads: intra-op threads per worker (None: torch's default).
        trust_checkpoint: allow pickled objects in official Lightning checkpoints.
    """

    data_root: Path | None
    maps_root: Path | None
    split: str | None
    filter_yaml: Path | None
    checkpoint: str
    navi_checkpoint: Path | None
    vocabulary: Path | None
    plan_changes: tuple[tuple[str, object], ...]
    out_dir: Path
    with_metrics: bool = True
    torch_threads: int | None = None
    trust_checkpoint: bool = False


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


def _open_dataset(job: RecordJob) -> object:
    from goalflow_viz.data_source import open_dataset

    return open_dataset(job.data_root, job.split, job.maps_root, job.filter_yaml)


def _record_one(dataset: object, model: LoadedPlanner, token: str, job: RecordJob) -> SceneOutcome:
    start = time.perf_counter()
    try:
        session = open_scene_session(dataset, token, model)
        params = session.default_params(**dict(job.plan_changes))
        path = write_scene_recording(session, params, job.out_dir / f"{token}.rrd", with_metrics=job.with_metrics)
        return SceneOutcome(token, path, None, time.perf_counter() - start, path.stat().st_size)
    except Exception as exc:  # one bad scene must not abort the batch; report it instead
        message = str(exc).splitlines()[0] if str(exc) else ""
        return SceneOutcome(token, None, f"{type(exc).__name__}: {message}", time.perf_counter() - start)


def _worker(job: RecordJob, tokens: Sequence[str], queue: mp.Queue) -> None:
    if job.torch_threads is not None:
        import torch

        torch.set_num_threads(job.torch_threads)
    try:
        dataset = _open_dataset(job)
        model = load_planner(job.checkpoint, job.navi_checkpoint, job.vocabulary, job.trust_checkpoint)
    except Exception as exc:
        for token in tokens:
            queue.put(SceneOutcome(token, None, f"{type(exc).__name__}: {exc}", 0.0))
        return
    for token in tokens:
        queue.put(_record_one(dataset, model, token, job))


def record_scenes(
    job: RecordJob, tokens: Sequence[str], workers: int = 1, on_done: Callable[[SceneOutcome], None] | None = None,
    dataset: object | None = None, model: LoadedPlanner | None = None,
) -> BatchSummary:
    """Record `tokens` into `job.out_dir`, in-process (workers=1) or in `workers` spawned processes.

    `on_done` is called in this process after each scene (progress bars). A dataset / model already open can be
    passed for the in-process path.
    """
    start = time.perf_counter()
    summary = BatchSummary()
    job.out_dir.mkdir(parents=True, exist_ok=True)
    if workers <= 1 or len(tokens) <= 1:
        dataset = dataset if dataset is not None else _open_dataset(job)
        if model is None:
            model = load_planner(job.checkpoint, job.navi_checkpoint, job.vocabulary, job.trust_checkpoint)
        for token in tokens:
            outcome = _record_one(dataset, model, token, job)
            summary.outcomes.append(outcome)
            if on_done is not None:
                on_done(outcome)
    else:
        context = mp.get_context("spawn")  # no forked torch/rerun thread state
        queue: mp.Queue = context.Queue()
        chunks = [list(tokens[i::workers]) for i in range(workers)]
        processes = [context.Process(target=_worker, args=(job, chunk, queue), daemon=True)
                     for chunk in chunks if chunk]
        for process in processes:
            process.start()
        pending = set(tokens)
        while pending:
            try:
                outcome = queue.get(timeout=1.0)
            except Empty:
                if any(p.is_alive() for p in processes):
                    continue
                # every worker exited without reporting these: a crash (e.g. out of memory), not a bad scene
                for token in sorted(pending):
                    summary.outcomes.append(SceneOutcome(token, None, "worker process died", 0.0))
                break
            pending.discard(outcome.token)
            summary.outcomes.append(outcome)
            if on_done is not None:
                on_done(outcome)
        for process in processes:
            process.join(timeout=10)
        order = {token: i for i, token in enumerate(tokens)}
        summary.outcomes.sort(key=lambda o: order.get(o.token, len(order)))
    summary.seconds = time.perf_counter() - start
    return summary
