"""How many intra-op threads the next plan gets: the rule of `cpu_share`, applied to torch on the calling thread.

Shared by the interactive re-plan worker (`goalflow_viz.interactive`) and the batch workers (record, triage,
eval): each asks `ThreadPolicy.apply()` before a plan. The thread count never changes a plan: the denoiser's and
the scorer's ops give the same bits on one thread as on several (`tests/compute/test_thread_policy.py` checks a
plan both ways), so adapting is a matter of speed there. The encode is not bit-stable across thread counts
everywhere: on the demo config only the display-only BEV semantic logits move (by at most 3.8e-6 over six demo
scenes, no class flips), on the official config the perception trunks' convolutions too (~8e-6 on the agent
states): float rounding of a reduction split another way, which a plan then starts from.

`torch.set_num_threads` sets the OpenMP team size of the calling thread (libgomp keeps it per thread), so a
policy applied on a worker thread leaves the main thread's count alone.

numpy's BLAS is set to one thread, process-wide, the first time a policy applies: this project's numpy linear
algebra is on small matrices (the F_bev PCA, an SVD of 64 x 128; the scorer's LQR), where OpenBLAS's helper threads
only add hand-offs, and each hand-off waits for a time slice when torch's threads or another process hold the
cores: the PCA took ~100 ms instead of ~0.6 ms on a busy 2-core host. The numbers are the same either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from threadpoolctl import threadpool_limits

from goalflow_core.compute.cpu_share import Contention, CpuShareWindow, allowed_cpus, threads_for


@dataclass(frozen=True)
class ThreadChoice:
    """The threads one plan runs on, and why.

    Attributes:
        threads: the intra-op threads set for it.
        wanted: what the policy gives a quiet machine.
        contention: the readings it was chosen from; None when the policy does not adapt.
    """

    threads: int
    wanted: int
    contention: Contention | None

    @property
    def reduced(self) -> bool:
        return self.threads < self.wanted

    def describe(self) -> str:
        """One line for a status panel or a summary: "2 threads" or "1 of 2 threads (cores shared: ...)"."""
        plural = "s" if self.threads != 1 else ""
        if not self.reduced or self.contention is None:
            return f"{self.threads} thread{plural}"
        return f"{self.threads} of {self.wanted} threads (cores shared: {self.contention.describe()})"


class ThreadPolicy:
    """Chooses and sets the intra-op thread count of the thread that plans.

    Args:
        wanted: threads on a quiet machine (default: the CPUs this process may use).
        adaptive: False always sets `wanted` (a count the caller fixes, e.g. a benchmark's baseline).
        window: the readings to decide from (default: the last second's). A worker that waits calls `observe()`
            now and then, so the window is full when a request comes.

    Not thread-safe: one thread observes, chooses and plans.
    """

    def __init__(self, wanted: int | None = None, adaptive: bool = True, window: CpuShareWindow | None = None) -> None:
        self.wanted = max(1, wanted if wanted is not None else allowed_cpus())
        self.adaptive = adaptive
        self.window = window if window is not None else CpuShareWindow()
        self.last: ThreadChoice | None = None
        self._blas_limited = False

    @classmethod
    def fixed(cls, threads: int) -> ThreadPolicy:
        return cls(threads, adaptive=False)

    def observe(self) -> None:
        """Take one reading (cheap: tens of microseconds)."""
        if self.adaptive:
            self.window.sample()

    def choose(self) -> ThreadChoice:
        if not self.adaptive:
            return ThreadChoice(self.wanted, self.wanted, None)
        contention = self.window.contention()
        return ThreadChoice(threads_for(contention, self.wanted), self.wanted, contention)

    def apply(self) -> ThreadChoice:
        """Choose, and set torch's intra-op threads of the calling thread to the choice (and, once, numpy's BLAS to
        one thread)."""
        if not self._blas_limited:
            threadpool_limits(1, user_api="blas")  # process-wide and kept: see the module docstring
            self._blas_limited = True
        choice = self.choose()
        if torch.get_num_threads() != choice.threads:
            torch.set_num_threads(choice.threads)
        self.last = choice
        return choice
