"""Who else wants this machine's CPUs: readings of the kernel's run queue and steal time, and the thread rule.

Why it matters: torch's CPU ops run on a GNU OpenMP team, and every parallel op ends at a barrier. When another
process keeps one of two cores busy, the scheduler deschedules one team thread for a whole time slice now and then,
and the other waits at the barrier: a σ re-plan that takes 100 ms alone took 625 ms beside one busy Python loop. A
team the size of the cores that are free does not stall, so the planner asks `threads_for` before each plan.

The signals (Linux `/proc`; elsewhere none, and the rule keeps the wanted count):
- the run queue: `procs_running` of `/proc/stat` counts the runnable tasks of the whole machine at the moment of
  reading; this process's own running threads (`/proc/self/task/*/stat`, state R) are taken off, so an OpenMP team
  still spinning after the last plan does not count as a neighbour. Where `/proc/stat` lists more CPUs than this
  process may use (a container pinned to some of a host's cores), the count is the host's and is not used;
- steal time: the share of CPU time a hypervisor gave to other guests between two readings (a busy host
  deschedules a vCPU just as a busy neighbour does).

Pure parts (`contention_of`, `threads_for`) take readings and return numbers; `read_cpu_share` is the only I/O.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

PROC_STAT = Path("/proc/stat")
OWN_TASKS = Path("/proc/self/task")
# A core counts as taken when other tasks kept it runnable this share of the window or more. Below it the team's
# stalls cost less than giving up a thread does (measured: benchmarks/bench_replan.py --neighbour).
TAKEN_SHARE = 0.3
WINDOW_S = 1.0  # how far back `CpuShareWindow` looks


@dataclass(frozen=True)
class CpuShareSample:
    """One reading of the machine's CPU demand.

    Attributes:
        taken_at_s: `time.monotonic()` of the reading.
        cpus: the CPUs this process may run on (its affinity mask).
        others_running: runnable tasks of other processes at that moment, or None where the run queue is not this
            process's to read (no /proc, or /proc/stat covers more CPUs than `cpus`).
        steal_jiffies / total_jiffies: the cumulative /proc/stat counters of all CPUs (0 where unknown).
    """

    taken_at_s: float
    cpus: int
    others_running: int | None
    steal_jiffies: int
    total_jiffies: int


@dataclass(frozen=True)
class Contention:
    """What other work took of the CPUs over a window of readings.

    Attributes:
        cpus: the CPUs this process may run on.
        others_mean: mean runnable tasks of other processes over the readings (NaN when the run queue was unread).
        steal_share: share of all CPU time stolen by the hypervisor between the first and last reading (0 if one).
        samples: how many readings it summarises.
    """

    cpus: int
    others_mean: float
    steal_share: float
    samples: int

    @property
    def busy_cpus(self) -> float:
        """CPUs' worth of demand from outside this process: other runnable tasks plus stolen time."""
        others = 0.0 if math.isnan(self.others_mean) else self.others_mean
        return others + self.steal_share * self.cpus

    def describe(self) -> str:
        others = "unknown" if math.isnan(self.others_mean) else f"{self.others_mean:.2f}"
        readings = "reading" if self.samples == 1 else "readings"
        return (f"{self.cpus} CPUs, other runnable tasks {others} on average, steal {100 * self.steal_share:.0f} % "
                f"({self.samples} {readings})")


def threads_for(contention: Contention, wanted: int) -> int:
    """Intra-op threads for the next plan: `wanted`, less one for every core that outside demand takes (a core is
    taken at `TAKEN_SHARE` of a CPU's worth), never below one."""
    taken = math.floor(contention.busy_cpus + (1.0 - TAKEN_SHARE))
    return max(1, min(wanted, contention.cpus - taken))


def contention_of(samples: list[CpuShareSample] | tuple[CpuShareSample, ...]) -> Contention:
    """The `Contention` of a run of readings (oldest first); an empty run reads as a quiet machine."""
    if not samples:
        cpus = allowed_cpus()
        return Contention(cpus, float("nan"), 0.0, 0)
    counts = [s.others_running for s in samples if s.others_running is not None]
    others = sum(counts) / len(counts) if counts else float("nan")
    first, last = samples[0], samples[-1]
    total = last.total_jiffies - first.total_jiffies
    steal = (last.steal_jiffies - first.steal_jiffies) / total if total > 0 else 0.0
    return Contention(last.cpus, others, max(0.0, min(1.0, steal)), len(samples))


def allowed_cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _own_running_threads() -> int:
    """This process's threads in state R (running or runnable), the reading thread included."""
    running = 0
    try:
        entries = list(os.scandir(OWN_TASKS))
    except OSError:
        return 1
    for entry in entries:
        try:
            with open(os.path.join(entry.path, "stat"), "rb") as stat:
                text = stat.read()
        except OSError:  # the thread ended between the listing and the read
            continue
        state_at = text.rfind(b")") + 2  # the command name may hold spaces and parentheses
        running += text[state_at:state_at + 1] == b"R"
    return max(running, 1)


def read_cpu_share() -> CpuShareSample:
    """One reading of the run queue and the steal counters (about 30 µs on Linux)."""
    now, cpus = time.monotonic(), allowed_cpus()
    try:
        lines = PROC_STAT.read_bytes().splitlines()
    except OSError:
        return CpuShareSample(now, cpus, None, 0, 0)
    steal = total = 0
    running: int | None = None
    listed_cpus = 0
    for line in lines:
        if line.startswith(b"cpu "):
            fields = [int(v) for v in line.split()[1:9]]
            total = sum(fields)
            steal = fields[7] if len(fields) > 7 else 0
        elif line.startswith(b"cpu"):
            listed_cpus += 1
        elif line.startswith(b"procs_running"):
            running = int(line.split()[1])
    others = None
    if running is not None and listed_cpus <= cpus:
        others = max(0, running - _own_running_threads())
    return CpuShareSample(now, cpus, others, steal, total)


class CpuShareWindow:
    """The readings of the last `window_s` seconds, for a caller that reads now and then (a worker while idle).

    Not thread-safe: one thread reads and asks.
    """

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self._samples: deque[CpuShareSample] = deque()

    def sample(self) -> CpuShareSample:
        reading = read_cpu_share()
        self._samples.append(reading)
        while self._samples and reading.taken_at_s - self._samples[0].taken_at_s > self.window_s:
            self._samples.popleft()
        return reading

    def contention(self) -> Contention:
        """The window's contention, with a fresh reading added (so it never describes only the past)."""
        self.sample()
        return contention_of(tuple(self._samples))
