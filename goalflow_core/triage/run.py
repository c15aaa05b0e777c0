"""Triage a split: skip what the output folder already holds, run the rest on a batch backend, store results as
they stream in, then merge them and write the report.

The driver (this function) alone writes: workers only return records. Results are written as a part every
`flush_every` scenes or `flush_interval_s` seconds, and once more when the run stops for any reason (Ctrl-C
included), so a killed run loses at most the scenes since the last part and a rerun resumes from there.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from goalflow_core.batch.backends import Backend
from goalflow_core.batch.local import LocalPool
from goalflow_core.batch.outcome import ItemOutcome
from goalflow_core.data.fileio import check_output_folder
from goalflow_core.triage.job import TriageJob
from goalflow_core.triage.records import TriageRecord
from goalflow_core.triage.report import DEFAULT_WORST, write_report
from goalflow_core.triage.store import FailedScene, TriageResults, TriageStore

FLUSH_EVERY = 32
FLUSH_INTERVAL_S = 30.0


@dataclass
class TriageSummary:
    """What a triage run did.

    Attributes:
        results: the merged results (what triage.json now holds).
        scored: scenes triaged by this run.
        reused: scenes taken from earlier runs of the same fingerprint.
        failed: scenes that failed in this run (reported and skipped).
        stopped_by: the fatal outcome that stopped the batch (a full disk, a worker that could not load the
            model), else None.
        seconds: wall time of the run.
        report: (triage.md, pdms_histogram.png).
    """

    results: TriageResults
    scored: int
    reused: int
    failed: list[FailedScene] = field(default_factory=list)
    stopped_by: ItemOutcome | None = None
    seconds: float = 0.0
    report: tuple[Path, Path] | None = None


def run_triage(
    job: TriageJob,
    tokens: Sequence[str],
    out_dir: str | Path,
    backend: Backend | None = None,
    run_info: Mapping[str, Any] | None = None,
    on_progress: Callable[[ItemOutcome, int, int], None] | None = None,
    worst: int = DEFAULT_WORST,
    chunk_size: int | None = None,
    flush_every: int = FLUSH_EVERY,
    flush_interval_s: float = FLUSH_INTERVAL_S,
) -> TriageSummary:
    """Triage `tokens` of `job` into `out_dir` (triage.json, triage.md, pdms_histogram.png).

    Args:
        backend: LocalPool(1) (this process) when None.
        run_info: what ran, for the report and triage.json's "run" (split, checkpoint names, label_a, label_b, ...).
        on_progress: called in this process after each scene as (outcome, done, total) over the scenes this run
            triages (reused ones excluded), e.g. for a progress bar with an ETA.
        worst: scenes per cause listed in the report.
    """
    start = time.perf_counter()
    out_dir = Path(out_dir)
    check_output_folder(out_dir, "--out")
    backend = backend if backend is not None else LocalPool(1)
    fingerprint = job.fingerprint()
    store = TriageStore(out_dir, fingerprint)
    store.prepare()
    tokens = list(dict.fromkeys(tokens))
    already = store.scored()
    todo = [token for token in tokens if token not in already]
    pending_records: list[TriageRecord] = []
    pending_failed: list[FailedScene] = []
    failed: list[FailedScene] = []
    stopped_by: ItemOutcome | None = None
    scored = 0
    last_flush = time.monotonic()

    def flush() -> None:
        nonlocal last_flush
        store.append(pending_records, pending_failed)
        pending_records.clear()
        pending_failed.clear()
        last_flush = time.monotonic()

    try:
        for done, outcome in enumerate(backend.run(job, todo, chunk_size), 1):
            if outcome.ok:
                pending_records.append(replace(outcome.value, fingerprint=fingerprint))
                scored += 1
            else:
                failure = FailedScene(outcome.item, outcome.error or "")
                pending_failed.append(failure)
                failed.append(failure)
                if outcome.fatal and stopped_by is None:
                    stopped_by = outcome
            if on_progress is not None:
                on_progress(outcome, done, len(todo))
            if len(pending_records) + len(pending_failed) >= flush_every or \
                    time.monotonic() - last_flush >= flush_interval_s:
                flush()
    finally:  # Ctrl-C or an error: keep every finished scene for the next run
        flush()
    info = {"scenes_requested": len(tokens), "backend": backend.name, **dict(run_info or {})}
    results = store.finish(tokens, info)
    report = write_report(out_dir, results, worst)
    return TriageSummary(results, scored, len(tokens) - len(todo), failed, stopped_by, time.perf_counter() - start,
                         report)
