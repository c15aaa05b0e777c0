"""One worker thread that runs re-plans, fed by a latest-wins single-slot queue.

Viser runs sync GUI callbacks on a 32-thread pool, and a dragged slider fires many updates. Callbacks therefore only
`submit` a request (the whole desired state, not a delta); a newer request replaces a pending one, so a drag never
queues a backlog. One-off `tasks` (save an .rrd, for instance) go through a FIFO on the same thread, so everything
that touches the planner and the Rerun recording is serialised without locks. Rerun's `set_time` is thread-local:
handlers that log must set their timeline here, on the worker thread.
"""

from __future__ import annotations

import functools
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

RequestT = TypeVar("RequestT")


class SlotClosedError(Exception):
    """Raised by `LatestWinsSlot.take` once the slot is closed and empty."""


class LatestWinsSlot(Generic[RequestT]):
    """A mailbox holding at most one item: `put` replaces whatever is pending, `take` blocks for the next one."""

    def __init__(self, cond: threading.Condition | None = None) -> None:
        # A caller may share its own (re-entrant) condition so slot state and its own state change atomically.
        self._cond = cond if cond is not None else threading.Condition()
        self._item: RequestT | None = None
        self._has_item = False
        self._closed = False

    def put(self, item: RequestT) -> bool:
        """Store `item`; return True when it replaced an item nobody had taken yet. Never blocks for long."""
        with self._cond:
            if self._closed:
                return False
            replaced = self._has_item
            self._item, self._has_item = item, True
            self._cond.notify_all()
            return replaced

    def take(self, timeout: float | None = None) -> RequestT | None:
        """The pending item (removing it), or None after `timeout`; raises SlotClosedError when closed and empty."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._has_item or self._closed, timeout=timeout):
                return None
            if not self._has_item:
                raise SlotClosedError
            item, self._item, self._has_item = self._item, None, False
            return item

    @property
    def pending(self) -> bool:
        with self._cond:
            return self._has_item

    @property
    def closed(self) -> bool:
        """`close` was called: nothing more is accepted."""
        with self._cond:
            return self._closed

    def close(self) -> None:
        """Wake every waiter; later `put`s are ignored, a pending item is dropped."""
        with self._cond:
            self._closed = True
            self._item, self._has_item = None, False
            self._cond.notify_all()


@dataclass(frozen=True)
class WorkerStats:
    """Counters since start. `coalesced` requests were replaced before the worker got to them."""

    submitted: int
    handled: int
    coalesced: int
    failed: int
    tasks_run: int
    last_error: str | None


class ReplanWorker(Generic[RequestT]):
    """Runs `handle(request)` for the latest submitted request, one at a time, on its own thread.

    Args:
        handle: called on the worker thread for each request that survives coalescing.
        on_error: called on the worker thread with (request or None, exception) when a handler or task raises;
            the worker keeps running. Default: print the traceback.
        name: the thread name.
        on_idle: called on the worker thread every `idle_interval_s` while nothing is pending (e.g. a
            `ThreadPolicy` taking a reading of the machine's load, so it knows it when the next request comes).
    """

    def __init__(
        self,
        handle: Callable[[RequestT], None],
        *,
        on_error: Callable[[RequestT | None, BaseException], None] | None = None,
        name: str = "goalflow-replan",
        on_idle: Callable[[], None] | None = None,
        idle_interval_s: float = 0.1,
    ) -> None:
        self._handle = handle
        self._on_error = on_error
        self._on_idle = on_idle
        self._idle_interval_s = idle_interval_s
        self._state = threading.Condition()  # guards everything below, shared with the slot
        self._slot: LatestWinsSlot[RequestT] = LatestWinsSlot(self._state)
        self._tasks: deque[Callable[[], None]] = deque()
        self._busy = False
        self._stopping = False
        self._submitted = self._handled = self._coalesced = self._failed = self._tasks_run = 0
        self._last_error: str | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> ReplanWorker[RequestT]:
        self._thread.start()
        return self

    # -- called from any thread (GUI callbacks) ------------------------------------------------------------------

    def submit(self, request: RequestT) -> None:
        """Make `request` the next one to run, replacing any pending one. Returns immediately."""
        with self._state:
            if self._stopping:
                return
            self._submitted += 1
            if self._slot.put(request):
                self._coalesced += 1

    def run_task(self, task: Callable[[], None]) -> None:
        """Run `task()` once on the worker thread, in FIFO order, before the next pending request."""
        with self._state:
            if self._stopping:
                return
            self._tasks.append(task)
            self._state.notify_all()

    @property
    def busy(self) -> bool:
        """A request or task is running now."""
        with self._state:
            return self._busy

    @property
    def pending(self) -> bool:
        with self._state:
            return self._slot.pending or bool(self._tasks)

    @property
    def newer_request_waiting(self) -> bool:
        """A request waits behind the running one (or the worker stops): a handler may drop the rest of its work
        (e.g. the full plan after a provisional one)."""
        with self._state:
            return self._slot.pending or self._stopping

    @property
    def stats(self) -> WorkerStats:
        with self._state:
            return WorkerStats(
                self._submitted, self._handled, self._coalesced, self._failed, self._tasks_run, self._last_error
            )

    @property
    def on_worker_thread(self) -> bool:
        return threading.current_thread() is self._thread

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until nothing is pending or running; False on timeout. For tests, benchmarks and shutdown."""
        deadline = time.monotonic() + timeout
        with self._state:
            while self._busy or self._slot.pending or self._tasks:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._state.wait(timeout=min(remaining, 0.05))
            return True

    def stop(self, timeout: float = 60.0) -> None:
        """Drop pending work, let a running handler finish, and join the thread.

        The wait is long enough for a first scene load on a busy machine: a worker still inside torch when the
        interpreter exits aborts the process ("terminate called without an active exception")."""
        with self._state:
            self._stopping = True
            self._tasks.clear()
        self._slot.close()
        if self._thread.is_alive() and not self.on_worker_thread:
            self._thread.join(timeout=timeout)

    def __enter__(self) -> ReplanWorker[RequestT]:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- worker thread ---------------------------------------------------------------------------------------------

    def _next_work(self) -> tuple[RequestT | None, Callable[[], None]] | None:
        """Wait for a task or request and mark the worker busy in the same critical section (no idle gap);
        `on_idle` runs between waits, outside the lock, so a callback never waits for it."""
        timeout = None if self._on_idle is None else self._idle_interval_s
        while True:
            with self._state:
                if self._state.wait_for(lambda: bool(self._tasks) or self._slot.pending or self._slot.closed,
                                        timeout=timeout):
                    if self._tasks:
                        self._busy = True
                        return None, self._tasks.popleft()
                    if not self._slot.pending:
                        return None  # closed and empty
                    request = self._slot.take(timeout=0)
                    self._busy = True
                    return request, functools.partial(self._handle, request)
            assert self._on_idle is not None
            try:
                self._on_idle()
            except Exception:  # a failed reading must not stop the worker
                traceback.print_exc()

    def _run(self) -> None:
        while (work := self._next_work()) is not None:
            self._execute(*work)

    def _execute(self, request: RequestT | None, work: Callable[[], None]) -> None:
        failed = False
        try:
            work()
        except Exception as exc:  # one bad re-plan must not kill the GUI's only worker
            failed = True
            self._last_error = f"{type(exc).__name__}: {exc}"
            if self._on_error is not None:
                try:
                    self._on_error(request, exc)
                except Exception:  # the error reporter itself failed
                    traceback.print_exc()
            else:
                traceback.print_exc()
        finally:
            with self._state:
                self._busy = False
                if request is None:
                    self._tasks_run += 1
                else:
                    self._handled += 1
                self._failed += int(failed)
                self._state.notify_all()
