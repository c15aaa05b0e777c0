"""Two independent CPU computations at once, as two single-threaded tasks: one on the calling thread, one on a
helper thread.

Why not one two-thread OpenMP team: a re-plan's two flows (conditioned and goal-free) are independent, and a team
ends each of its ~80 parallel ops per denoiser pass at a barrier. Beside another busy process the scheduler
deschedules one team thread for a time slice now and then and the other waits; two single-threaded tasks share the
cores with the neighbour without waiting for each other (measured: `benchmarks/bench_replan.py --neighbour`). Each
task gives the same bits as it would alone: no op of the planner depends on the thread count.

The helper thread is made on first use and lives as long as the runner; `close()` ends it.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

import torch

FirstT = TypeVar("FirstT")
SecondT = TypeVar("SecondT")


def _one_thread() -> None:
    # torch keeps a thread's OpenMP team size per thread but fills it in lazily from a process-wide value on the
    # thread's first parallel op; asking first makes that happen now, so the 1 set next stays this thread's
    torch.get_num_threads()
    torch.set_num_threads(1)


def _single_threaded(task: Callable[[], SecondT]) -> SecondT:
    _one_thread()
    return task()


class PairRunner:
    """Runs `first` on the calling thread and `second` on its helper thread, each with one intra-op thread."""

    def __init__(self, name: str = "goalflow-flow") -> None:
        self._name = name
        self._pool: ThreadPoolExecutor | None = None

    def run_pair(self, first: Callable[[], FirstT], second: Callable[[], SecondT]) -> tuple[FirstT, SecondT]:
        """(first(), second()), computed at once. A task that raises raises here, after both have ended."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix=self._name)
        previous = torch.get_num_threads()
        torch.set_num_threads(1)
        future: Future[SecondT] = self._pool.submit(_single_threaded, second)
        try:
            result = first()
        except BaseException:
            future.exception()  # wait for the helper: nothing may run on past this call
            raise
        else:
            second_result = future.result()
        finally:
            torch.set_num_threads(previous)  # after the helper ended (see `_one_thread`)
        return result, second_result

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
