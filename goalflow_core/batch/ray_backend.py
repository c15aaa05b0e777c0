"""The Ray backend: one actor per worker runs the setup once (loads the model), chunks go out as actors free up,
and each chunk's outcomes come back to the driver as soon as it finishes (`ray.wait`).

Ray does the scheduling and the transport; this module only hands out chunks. An actor that dies (killed, out of
memory, a crash in native code) loses its chunk: the chunk runs again once on a fresh actor, and a second death
reports its items as lost. Ray is the optional `cluster` extra, imported only when this backend runs, so the rest of
goalflow_core works without it.

Addresses: "auto" connects to a running Ray on this machine or $RAY_ADDRESS when there is one and else starts a
local Ray (`ray.init()`); "local" always starts a fresh local Ray; anything else is a cluster address
("HOST:6379" or "ray://HOST:10001"). A Ray this process had already initialised is used as it is and left running.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from goalflow_core.batch.outcome import (
    MAX_ATTEMPTS,
    ItemOutcome,
    WorkerSetup,
    default_chunk_size,
    describe_exception,
    not_attempted,
    run_chunk,
    setup_failed,
    split_chunks,
    worker_died,
)
from goalflow_core.errors import GoalflowError, InvalidParameter

INSTALL_HINT = "pip install -e .[cluster]"
ADDRESS_AUTO = "auto"
ADDRESS_LOCAL = "local"
WAIT_S = 1.0  # ray.wait in slices, so Ctrl-C is seen promptly
# A local Ray we start carries only outcomes (recordings go to disk), so a small object store is plenty and leaves
# the machine's shared memory alone.
LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024


class RayNotInstalled(InvalidParameter):
    """--ray was asked for, but Ray is not installed."""


class RayConnectionError(GoalflowError):
    """Ray could not be started or reached."""

    exit_code = 2


def require_ray() -> ModuleType:
    """The `ray` module, or RayNotInstalled with the install command."""
    try:
        import ray
    except ImportError as exc:
        raise RayNotInstalled(f"--ray needs Ray, which is not installed; install it with `{INSTALL_HINT}`, or leave "
                              "out --ray to use the local process pool") from exc
    return ray


class ChunkRunner:
    """The body of one Ray actor: the setup once, then chunk after chunk (plain class; `ray.remote` wraps it)."""

    def __init__(self, setup: WorkerSetup) -> None:
        self._function = None
        self._setup_error: str | None = None
        try:
            self._function = setup()
        except Exception as exc:  # reported per item (fatal), so the driver stops with the real reason
            self._setup_error = describe_exception(exc)

    def run_chunk(self, items: Sequence[str], attempt: int) -> list[ItemOutcome]:
        if self._setup_error is not None:
            return setup_failed(items, self._setup_error, attempt)
        return list(run_chunk(self._function, items, attempt))

    def pid(self) -> int:
        return os.getpid()


@dataclass(frozen=True)
class _Chunk:
    items: tuple[str, ...]
    attempt: int = 1


@dataclass
class RayBackend:
    """Attributes:
    address: "auto", "local" or a cluster address (see the module docstring).
    workers: actors to start; None = the cluster's CPUs / cpus_per_worker.
    cpus_per_worker: CPUs Ray reserves per actor (torch in the actor should use as many threads).
    init_options: extra `ray.init` keyword arguments when this backend starts or joins Ray.
    """

    address: str = ADDRESS_AUTO
    workers: int | None = None
    cpus_per_worker: float = 1.0
    init_options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        count = "" if self.workers is None else f", {self.workers} workers"
        return f"Ray ({self.address}{count})"

    def run(self, setup: WorkerSetup, items: Sequence[str], chunk_size: int | None = None) -> Iterator[ItemOutcome]:
        """Yield one ItemOutcome per item as chunks finish (see goalflow_core.batch)."""
        items = list(items)
        if not items:
            return
        ray = require_ray()
        started = self._connect(ray)
        try:
            yield from self._run(ray, setup, items, chunk_size)
        finally:
            if started:
                ray.shutdown()

    def _connect(self, ray: ModuleType) -> bool:
        """Start or join Ray unless this process already has; True when this call did it (and so shuts it down)."""
        if ray.is_initialized():
            return False
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if self.address == ADDRESS_LOCAL:
            options.update(address="local", object_store_memory=LOCAL_OBJECT_STORE_BYTES)
        elif self.address != ADDRESS_AUTO:
            options.update(address=self.address)
        options.update(self.init_options)
        try:
            ray.init(**options)
        except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
            where = "a local Ray" if self.address in (ADDRESS_AUTO, ADDRESS_LOCAL) else f"Ray at {self.address}"
            raise RayConnectionError(f"cannot start or reach {where} ({describe_exception(exc)}); check the address "
                                     "(`ray status` on the head node), or use --ray local") from exc
        return True

    def _run(self, ray: ModuleType, setup: WorkerSetup, items: list[str],
             chunk_size: int | None) -> Iterator[ItemOutcome]:
        from ray.exceptions import RayError, RayTaskError

        workers = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1) // self.cpus_per_worker))
        size = chunk_size or default_chunk_size(len(items), workers)
        queue = deque(_Chunk(tuple(chunk)) for chunk in split_chunks(items, size))
        runner = ray.remote(num_cpus=self.cpus_per_worker, max_restarts=0, max_task_retries=0)(ChunkRunner)
        actors: list[Any] = []
        pending: dict[Any, tuple[Any, _Chunk]] = {}
        done: set[str] = set()

        def new_actor() -> Any:
            actor = runner.remote(setup)
            actors.append(actor)
            return actor

        def submit(actor: Any) -> None:
            chunk = queue.popleft()
            pending[actor.run_chunk.remote(list(chunk.items), chunk.attempt)] = (actor, chunk)

        try:
            for _ in range(min(workers, len(queue))):
                submit(new_actor())
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=WAIT_S)
                if not ready:
                    continue
                actor, chunk = pending.pop(ready[0])
                try:
                    outcomes = ray.get(ready[0])
                except RayTaskError as exc:  # the chunk ran but its result could not come back: not a dead worker
                    cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                    outcomes = [ItemOutcome(item, None, describe_exception(cause), 0.0, False, chunk.attempt)
                                for item in chunk.items]
                except RayError as exc:  # the actor died: only this chunk is lost
                    ray.kill(actor, no_restart=True)
                    actors.remove(actor)
                    actor = None
                    if chunk.attempt < MAX_ATTEMPTS:
                        queue.appendleft(_Chunk(chunk.items, chunk.attempt + 1))
                        outcomes = []
                    else:
                        outcomes = worker_died(chunk.items, describe_exception(exc))
                done.update(outcome.item for outcome in outcomes)
                yield from outcomes
                fatal = next((outcome for outcome in outcomes if outcome.fatal), None)
                if fatal is not None:
                    yield from not_attempted([item for item in items if item not in done], fatal)
                    return
                if queue:
                    submit(actor if actor is not None else new_actor())
        finally:  # normal end, Ctrl-C, a fatal outcome or a consumer that stopped early: no actor outlives us
            for actor in actors:
                ray.kill(actor, no_restart=True)
