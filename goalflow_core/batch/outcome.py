"""What a batch reports per item, and the wrapper every backend runs items through (so all backends fail alike)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

from goalflow_core.data.fileio import is_disk_full

# Run once per worker; returns the function that handles one item (a scene token). Must be picklable (a module-level
# function or a frozen dataclass with __call__) so that worker processes and Ray actors can receive it.
WorkerSetup = Callable[[], Callable[[str], Any]]

MAX_ATTEMPTS = 2  # a chunk whose worker died is retried once
WORKER_DIED = "worker died"


@dataclass(frozen=True)
class ItemOutcome:
    """One item of a batch: its value, or why there is none.

    Attributes:
        item: the item (a scene token).
        value: what the per-item function returned, None on error.
        error: "TypeName: first line of the message", None on success.
        seconds: wall time of the item in its worker (0 when it was not attempted).
        fatal: every later item would fail the same way (a full disk, a setup that failed); the batch stops.
        attempt: 1, or 2 when the item's chunk ran again after its worker died.
    """

    item: str
    value: Any
    error: str | None
    seconds: float
    fatal: bool = False
    attempt: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None


def describe_exception(exc: BaseException) -> str:
    """"TypeName: first line of the message" (one line, as a batch summary lists it)."""
    message = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__


def run_item(function: Callable[[str], Any], item: str) -> ItemOutcome:
    """Call `function(item)`; an exception becomes the outcome's error (fatal when the disk is full)."""
    start = time.perf_counter()
    try:
        value = function(item)
    except Exception as exc:  # one bad item must not abort the batch; report it instead
        return ItemOutcome(item, None, describe_exception(exc), time.perf_counter() - start, is_disk_full(exc))
    return ItemOutcome(item, value, None, time.perf_counter() - start)


def run_chunk(function: Callable[[str], Any], items: Sequence[str], attempt: int = 1) -> Iterator[ItemOutcome]:
    """Run `items` in order, stopping after a fatal outcome (the rest are left to the caller to report)."""
    for item in items:
        outcome = run_item(function, item)
        yield outcome if attempt == 1 else replace(outcome, attempt=attempt)
        if outcome.fatal:
            return


def setup_failed(items: Sequence[str], error: str, attempt: int = 1) -> list[ItemOutcome]:
    """Outcomes of a chunk whose worker could not start (its setup raised): fatal, as every worker would fail."""
    return [ItemOutcome(item, None, f"worker setup failed: {error}", 0.0, True, attempt) for item in items]


def not_attempted(items: Sequence[str], after: ItemOutcome) -> list[ItemOutcome]:
    """Outcomes of the items a stopped batch did not attempt."""
    return [ItemOutcome(item, None, f"not attempted: the batch stopped at {after.item} ({after.error})", 0.0)
            for item in items]


def worker_died(items: Sequence[str], detail: str) -> list[ItemOutcome]:
    """Outcomes of a chunk that lost its worker on both attempts."""
    return [ItemOutcome(item, None, f"{WORKER_DIED} twice running this chunk ({detail})", 0.0, False, MAX_ATTEMPTS)
            for item in items]


def default_chunk_size(num_items: int, workers: int) -> int:
    """About four chunks per worker, at most 16 items each: small enough to balance the load and to lose little
    when a worker dies, large enough that the per-chunk round trip stays small next to a scene (~1 s)."""
    if num_items <= 0:
        return 1
    return max(1, min(16, math.ceil(num_items / (4 * max(1, workers)))))


def split_chunks(items: Sequence[str], chunk_size: int) -> list[list[str]]:
    """Consecutive chunks of `chunk_size` items (the last may be shorter)."""
    size = max(1, int(chunk_size))
    return [list(items[i:i + size]) for i in range(0, len(items), size)]
