"""Write `.rrd` recordings: one scene atomically (built in memory, then temp file + rename), or many scenes with
optional worker processes.

A bad scene in a batch is reported and skipped; the batch summary lists what failed and why. A full disk stops the
batch (every later scene would fail the same way). Worker processes ignore Ctrl-C (the parent stops them) and die
with their parent, so a killed `record` leaves no orphans recording on.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from queue import Empty

import rerun as rr

from goalflow_core.data.fileio import atomic_write_bytes, describe_write_error, is_disk_full, remove_stale_temps
from goalflow_core.errors import OutputError
from goalflow_viz.data_source import DataSpec, OpenedDataset, open_dataset
from goalflow_viz.model_source import LoadedPlanner, ModelSpec, load_planner
from goalflow_viz.planned_scene import PlannedScene, open_scene_session, plan_scene
from goalflow_viz.recording import paths
from goalflow_viz.recording.scene_log import log_planned_scene

# Rerun's memory sink has no writer thread that can die, so this bounds only a stuck batcher, never a disk.
FLUSH_TIMEOUT_S = 300.0
WORKER_JOIN_TIMEOUT_S = 10.0
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def write_recording_bytes(path: Path, data: bytes) -> Path:
    """Write finished `.rrd` bytes to `path` atomically; any OS failure (full disk, read-only) is an OutputError.

    Temps that dead processes left for this name are removed first.
    """
    path = Path(path)
    remove_stale_temps(path.parent, path.name)
    try:
        return atomic_write_bytes(path, data, sync=True)
    except OSError as exc:
        raise OutputError(describe_write_error(path, exc)) from exc


@contextmanager
def atomic_rrd(path: Path, recording_id: str | None = None) -> Iterator[rr.RecordingStream]:
    """A recording kept in memory; on success its bytes are written to `path` (temp file + rename).

    Why not `rr.FileSink`: when its writer thread dies (disk full), Rerun 0.41's `flush` waits for ever. Owning the
    bytes turns a full disk into an ordinary OSError from our own write. Nothing reaches the disk if logging fails.
    """
    path = Path(path)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=recording_id)
    stream = rec.binary_stream()
    try:
        yield rec
        try:
            data = stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # Rerun's flush timeout; no disk is involved yet
            raise OutputError(f"Rerun did not finish encoding the recording for {path} within {FLUSH_TIMEOUT_S:.0f} s "
                              f"({exc}); nothing was written, try again") from exc
    finally:
        rec.disconnect()
        stream.read(flush=False)  # drop what an interrupted or failed recording left: unread bytes make Rerun warn
    if not data:
        raise OutputError(f"the recording for {path} came out empty (Rerun produced no bytes); nothing was written")
    write_recording_bytes(path, data)


def write_scene_recording(
    planned: PlannedScene, path: Path, command_line: str = "", recording_id: str | None = None,
    lidar_colour: str = "height",
) -> Path:
    """Log one planned scene to `path` (temp file + rename) and return it."""
    with atomic_rrd(path, recording_id) as rec:
        log_planned_scene(rec, planned, command_line=command_line, lidar_colour=lidar_colour)
    return Path(path)


@dataclass(frozen=True)
class RecordJob:
    """Everything a worker needs to record scenes (picklable for worker processes).

    Attributes:
        data / model: the data source and the model, as the flags give them.
        plan_changes: PlanParams fields to change from the model config's defaults.
        out_dir: where `<token>.rrd` files go.
        with_metrics: score trajectories when a map exists.
        torch_threads: intra-op threads per worker (None: torch's default).
    """

    data: DataSpec
    model: ModelSpec
    plan_changes: tuple[tuple[str, object], ...]
    out_dir: Path
    with_metrics: bool = True
    torch_threads: int | None = None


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


def _record_one(
    opened: OpenedDataset, model: LoadedPlanner, token: str, job: RecordJob
) -> tuple[SceneOutcome, bool]:
    """Record one scene; (its outcome, whether the disk is full so that the batch should stop)."""
    start = time.perf_counter()
    try:
        session = open_scene_session(opened, token, model)
        planned = plan_scene(session, session.default_params(**dict(job.plan_changes)), with_metrics=job.with_metrics)
        path = write_scene_recording(planned, job.out_dir / f"{token}.rrd")
        return SceneOutcome(token, path, None, time.perf_counter() - start, path.stat().st_size), False
    except Exception as exc:  # one bad scene must not abort the batch; report it instead
        message = str(exc).splitlines()[0] if str(exc) else ""
        return SceneOutcome(token, None, f"{type(exc).__name__}: {message}", time.perf_counter() - start), \
            is_disk_full(exc)


def _not_attempted(tokens: Sequence[str], after: SceneOutcome) -> list[SceneOutcome]:
    return [SceneOutcome(token, None, f"not recorded: the disk is full (see {after.token})", 0.0) for token in tokens]


def _record_many(opened: OpenedDataset, model: LoadedPlanner, tokens: Sequence[str], job: RecordJob,
                 report: Callable[[SceneOutcome], None]) -> None:
    for i, token in enumerate(tokens):
        outcome, disk_full = _record_one(opened, model, token, job)
        report(outcome)
        if disk_full:
            for skipped in _not_attempted(tokens[i + 1:], outcome):
                report(skipped)
            return


def _die_with_parent(parent_pid: int) -> None:
    """Make this worker end when the process that started it ends, however it ends (kill -9 included).

    Linux: the kernel sends SIGTERM on the parent's death (prctl PR_SET_PDEATHSIG). Elsewhere: a thread polls the
    parent id. The check after prctl closes the race of a parent that died before the call.
    """
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent_pid:
        os._exit(1)
    if armed:
        return

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _worker(job: RecordJob, tokens: Sequence[str], queue: mp.Queue, parent_pid: int) -> None:
    def on_term(signum: int, frame: object) -> None:
        # Unwind normally so that a half-written temp file is removed; the parent may be gone, so do not wait for
        # queued outcomes to reach it.
        queue.cancel_join_thread()
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group; the parent stops us
    _die_with_parent(parent_pid)
    if job.torch_threads is not None:
        import torch

        torch.set_num_threads(job.torch_threads)
    try:
        opened = open_dataset(job.data)
        model = load_planner(job.model)
    except Exception as exc:
        for token in tokens:
            queue.put(SceneOutcome(token, None, f"{type(exc).__name__}: {exc}", 0.0))
        return
    _record_many(opened, model, tokens, job, queue.put)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while starting workers: an ignored signal stays ignored across exec, so a Ctrl-C during a
    worker's start-up cannot print its traceback (the worker itself keeps ignoring it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _stop(processes: Sequence[mp.process.BaseProcess]) -> None:
    started = [process for process in processes if process.pid is not None]
    for process in started:
        if process.is_alive():
            process.terminate()  # SIGTERM: the worker unwinds and removes its temp file
    for process in started:
        process.join(timeout=WORKER_JOIN_TIMEOUT_S)
        if process.is_alive():
            process.kill()
            process.join(timeout=WORKER_JOIN_TIMEOUT_S)


def record_scenes(
    job: RecordJob, tokens: Sequence[str], workers: int = 1, on_done: Callable[[SceneOutcome], None] | None = None,
    opened: OpenedDataset | None = None, model: LoadedPlanner | None = None,
) -> BatchSummary:
    """Record `tokens` into `job.out_dir`, in-process (workers=1) or in `workers` spawned processes.

    `on_done` is called in this process after each scene (progress bars). A dataset / model already open can be
    passed for the in-process path. Temps that dead processes left in `job.out_dir` are removed first.
    """
    start = time.perf_counter()
    summary = BatchSummary()
    try:
        job.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(describe_write_error(job.out_dir, exc)) from exc
    remove_stale_temps(job.out_dir, "*.rrd")

    def report(outcome: SceneOutcome) -> None:
        summary.outcomes.append(outcome)
        if on_done is not None:
            on_done(outcome)

    if workers <= 1 or len(tokens) <= 1:
        opened = opened if opened is not None else open_dataset(job.data)
        _record_many(opened, model if model is not None else load_planner(job.model), list(tokens), job, report)
    else:
        context = mp.get_context("spawn")  # no forked torch/rerun thread state
        queue: mp.Queue = context.Queue()
        chunks = [list(tokens[i::workers]) for i in range(workers)]
        processes = [context.Process(target=_worker, args=(job, chunk, queue, os.getpid()), daemon=True)
                     for chunk in chunks if chunk]
        try:
            with _sigint_ignored():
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
                report(outcome)
            for process in processes:  # every outcome is in: let the workers exit on their own
                process.join(timeout=WORKER_JOIN_TIMEOUT_S)
        finally:  # normal end, Ctrl-C or an error here: no worker outlives the batch
            _stop(processes)
        order = {token: i for i, token in enumerate(tokens)}
        summary.outcomes.sort(key=lambda o: order.get(o.token, len(order)))
    summary.seconds = time.perf_counter() - start
    return summary
