"""Keep an interactive process's multi-threaded torch work on one thread: the re-plan worker.

Torch's CPU ops run on GNU OpenMP. Every thread that runs a parallel op gets its own OpenMP team, and the team lives
as long as that thread. When more threads belong to teams than there are cores, libgomp shortens its idle spin to
about a hundred iterations, so each of the ~80 parallel ops of a denoiser pass has to wake its helper threads from a
futex. An interactive process whose main thread loaded the checkpoint with 2 threads, and whose worker thread then
re-plans with 2 threads, has four such threads on two cores; its re-plans ran 10-30 % slower
(`benchmarks/bench_replan.py --main-thread-team` reproduces it). The interactive commands therefore do their
main-thread torch work inside `single_threaded_torch()`, which creates no team, and leave the worker the only thread
with one.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def single_threaded_torch() -> Iterator[None]:
    """Run the block's torch ops on the calling thread alone (no OpenMP team), then restore the thread count.

    Threads that start torch work later (the re-plan worker) use the restored count.
    """
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
