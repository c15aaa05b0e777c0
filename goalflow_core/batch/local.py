"""The local backend: the items in this process (one worker), or chunks handed to spawned worker processes.

Workers ignore Ctrl-C (the whole process group receives it; the driver stops them), unwind on SIGTERM so that a
half-written temp file is removed, and die with the driver however it ends (kill -9 included), without a word on
the terminal they share with it. A worker that dies loses only its chunk: the items it had not reported run again
once, on a fresh worker.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait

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

WORKER_JOIN_TIMEOUT_S = 10.0
UNWIND_LIMIT_S = 10  # a worker still unwinding this long after a SIGTERM is ended by the kernel
POLL_S = 0.5
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent_pid: int) -> None:
    """Make this process end when the process that started it ends, however it ends (kill -9 included).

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


@dataclass(frozen=True)
class _Chunk:
    id: int
    items: tuple[str, ...]
    attempt: int = 1


def _ignore_signal(signum: int, frame: object) -> None:
    """A Python-level no-op (SIG_IGN instead would make a signal already caught but not yet handled print "Signal
    15 ignored due to race condition")."""


def _unwind_on_term(signum: int, frame: object) -> None:
    """The first SIGTERM unwinds the worker normally, so that a half-written temp file is removed; later ones
    (Linux sends the parent-death signal again each time another thread of a killed driver exits) must not break
    into that unwinding. An unwinding that hangs is cut short by the kernel (SIGALRM's default action), as nobody
    may be left to kill the worker."""
    signal.signal(signal.SIGTERM, _ignore_signal)
    if hasattr(signal, "alarm"):
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(UNWIND_LIMIT_S)
    raise SystemExit(128 + signum)


def _exit_at_once(signum: int, frame: object) -> None:
    """SIGTERM once the worker has stopped serving: nothing is half-written any more, so end without a word
    (a SystemExit raised in an atexit hook, Rerun's for one, would print "Exception ignored in atexit callback")."""
    os._exit(128 + signum)


def _exit_quietly(code: int) -> None:
    """End now, skipping atexit hooks and finalizers: for a worker that was stopped or whose driver is gone."""
    signal.signal(signal.SIGTERM, _ignore_signal)
    for stream in (sys.stdout, sys.stderr):
        with suppress(Exception):
            if stream is not None:
                stream.flush()
    os._exit(code)


# Each worker has its own pipes, so a worker that dies mid-message can only break its own channel (a queue shared by
# all workers has one write lock, which a worker killed while holding it would keep for ever). Messages to the
# driver: ("outcome", chunk id, ItemOutcome) | ("done", chunk id, None); to the worker: a _Chunk, or None to stop.
def _worker_main(setup: WorkerSetup, tasks: Connection, results: Connection, parent_pid: int) -> None:
    """Serve chunks until the driver says stop, then exit normally (atexit hooks run; a SIGTERM meanwhile ends the
    worker at once). Stopped by SIGTERM, or left by its driver (kill -9 included), the worker ends silently: the
    SIGTERM unwinds it (temp files removed), then it exits without running atexit hooks, which a further SIGTERM
    could break into."""
    signal.signal(signal.SIGTERM, _unwind_on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group; the driver stops us
    try:
        die_with_parent(parent_pid)
        stopped = _serve(setup, tasks, results)
    except SystemExit as exc:  # SIGTERM: the driver stops us, or it died
        _exit_quietly(exc.code if isinstance(exc.code, int) else 1)
    except (EOFError, OSError):  # a pipe to the driver broke: it is gone (the item's own errors are outcomes)
        _exit_quietly(1)
    except BaseException:
        if os.getppid() != parent_pid:  # whatever the driver's death broke, nobody is left to read about it
            _exit_quietly(1)
        raise
    signal.signal(signal.SIGTERM, _exit_at_once)
    if not stopped:  # the driver is gone
        _exit_quietly(1)


def _serve(setup: WorkerSetup, tasks: Connection, results: Connection) -> bool:
    """Run the chunks the driver sends; True once it sends None (stop), False when its end of the pipe is gone."""
    function = None
    setup_error = None
    try:
        function = setup()
    except Exception as exc:  # reported per item of the first chunk; the driver stops the batch
        setup_error = describe_exception(exc)
    while True:
        try:
            chunk: _Chunk | None = tasks.recv()
        except EOFError:  # the driver is gone
            return False
        if chunk is None:
            return True
        if setup_error is not None:
            for outcome in setup_failed(chunk.items, setup_error, chunk.attempt):
                results.send(("outcome", chunk.id, outcome))
        else:
            for outcome in run_chunk(function, chunk.items, chunk.attempt):
                results.send(("outcome", chunk.id, outcome))
        results.send(("done", chunk.id, None))


@contextmanager
def sigint_ignored() -> Iterator[None]:
    """Keep SIGINT from a worker's start-up: an ignored disposition survives exec, and a spawned interpreter keeps
    an ignored SIGINT ignored, so a Ctrl-C while a worker starts or imports cannot make it print a fatal error or a
    traceback (the worker then ignores it for good). A signal mask alone is not enough: the worker inherits the
    pending signal with it. The driver also blocks SIGINT (POSIX) for the same few milliseconds; a Ctrl-C in that
    window is dropped, and the next one stops the batch."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if hasattr(signal, "pthread_sigmask") \
        else None
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if blocked is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def stop_processes(processes: Sequence[mp.process.BaseProcess]) -> None:
    """SIGTERM (the worker unwinds and removes its temp file), then SIGKILL whatever is still alive."""
    started = [process for process in processes if process.pid is not None]
    for process in started:
        if process.is_alive():
            process.terminate()
    for process in started:
        process.join(timeout=WORKER_JOIN_TIMEOUT_S)
        if process.is_alive():
            process.kill()
            process.join(timeout=WORKER_JOIN_TIMEOUT_S)


@dataclass
class _Slot:
    """One worker process and the chunk it holds."""

    process: mp.process.BaseProcess
    tasks: Connection  # the driver's sending end
    results: Connection  # the driver's receiving end
    chunk: _Chunk | None = None
    closed: bool = False


@dataclass
class LocalPool:
    """The local backend.

    Attributes:
        workers: 1 runs every item in this process (the setup runs here once); N > 1 spawns N worker processes.
        start_method: multiprocessing start method of the workers ("spawn": no forked torch / thread state).
    """

    workers: int = 1
    start_method: str = "spawn"

    @property
    def name(self) -> str:
        return "in-process" if self.workers <= 1 else f"local pool ({self.workers} workers)"

    def run(self, setup: WorkerSetup, items: Sequence[str], chunk_size: int | None = None) -> Iterator[ItemOutcome]:
        """Yield one ItemOutcome per item as the items finish (see goalflow_core.batch)."""
        items = list(items)
        if not items:
            return
        if self.workers <= 1 or len(items) == 1:
            yield from self._run_here(setup, items)
            return
        size = chunk_size or default_chunk_size(len(items), self.workers)
        yield from self._run_pool(setup, items, size)

    @staticmethod
    def _run_here(setup: WorkerSetup, items: list[str]) -> Iterator[ItemOutcome]:
        try:
            function = setup()
        except Exception as exc:
            yield from setup_failed(items, describe_exception(exc))
            return
        for i, item in enumerate(items):
            (outcome,) = run_chunk(function, [item])
            yield outcome
            if outcome.fatal:
                yield from not_attempted(items[i + 1:], outcome)
                return

    def _run_pool(self, setup: WorkerSetup, items: list[str], chunk_size: int) -> Iterator[ItemOutcome]:
        context = mp.get_context(self.start_method)
        queue = deque(_Chunk(i, tuple(chunk)) for i, chunk in enumerate(split_chunks(items, chunk_size)))
        done: set[str] = set()
        slots: list[_Slot] = []

        def start_worker() -> _Slot:
            task_recv, task_send = context.Pipe(duplex=False)
            result_recv, result_send = context.Pipe(duplex=False)
            process = context.Process(target=_worker_main, args=(setup, task_recv, result_send, os.getpid()),
                                      daemon=True)
            with sigint_ignored():
                process.start()
            task_recv.close()  # the worker's ends live in the worker now: EOF tells each side the other is gone
            result_send.close()
            slot = _Slot(process, task_send, result_recv)
            slots.append(slot)
            return slot

        def hand_out(slot: _Slot) -> None:
            slot.chunk = queue.popleft() if queue else None
            with suppress(OSError):  # it died meanwhile: the death check retries the chunk
                slot.tasks.send(slot.chunk)  # None: nothing left, the worker exits

        def read(slot: _Slot) -> list[ItemOutcome]:
            """Every message the worker has sent so far."""
            ready: list[ItemOutcome] = []
            while not slot.closed and slot.results.poll():
                try:
                    kind, chunk_id, outcome = slot.results.recv()
                except (EOFError, OSError):
                    slot.closed = True
                    break
                if slot.chunk is None or slot.chunk.id != chunk_id:
                    continue
                if kind == "done":
                    hand_out(slot)
                elif outcome.item not in done:
                    done.add(outcome.item)
                    ready.append(outcome)
            return ready

        def replace_if_dead(slot: _Slot) -> list[ItemOutcome]:
            """A worker that died holding a chunk: the items it had not reported run again once, first in the
            queue, on a fresh worker; after a second death they are reported as lost."""
            if slot.chunk is None or slot.process.is_alive():
                return []
            chunk, slot.chunk = slot.chunk, None
            rest = tuple(item for item in chunk.items if item not in done)
            lost: list[ItemOutcome] = []
            if rest and chunk.attempt < MAX_ATTEMPTS:
                queue.appendleft(_Chunk(chunk.id, rest, chunk.attempt + 1))
            elif rest:
                lost = worker_died(rest, f"exit code {slot.process.exitcode}")
                done.update(rest)
            if queue:
                hand_out(start_worker())
            return lost

        try:
            for _ in range(min(self.workers, len(queue))):
                hand_out(start_worker())
            while any(slot.chunk is not None for slot in slots):
                busy = [slot for slot in slots if slot.chunk is not None]
                wait([slot.results for slot in busy if not slot.closed] + [slot.process.sentinel for slot in busy],
                     timeout=POLL_S)
                ready: list[ItemOutcome] = []
                for slot in busy:
                    ready += read(slot)  # what a dying worker sent counts before deciding what it lost
                    ready += replace_if_dead(slot)
                yield from ready
                fatal = next((outcome for outcome in ready if outcome.fatal), None)
                if fatal is not None:
                    yield from not_attempted([item for item in items if item not in done], fatal)
                    return
        finally:  # normal end, Ctrl-C, a fatal outcome or a consumer that stopped early: no worker outlives us
            stop_processes([slot.process for slot in slots])
            for slot in slots:
                slot.tasks.close()
                slot.results.close()
