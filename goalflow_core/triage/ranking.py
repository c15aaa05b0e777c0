"""Pure summaries of triage records: rank order, counts per cause and command, the PDMS histogram, the worst scenes
per cause and the A/B regression ranking. No I/O."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from goalflow_core.data.types import DrivingCommand
from goalflow_core.triage.causes import CAUSE_ORDER, FAILURE_CAUSES, FailureCause
from goalflow_core.triage.records import SCORE_NAMES, TriageRecord

HISTOGRAM_BINS = 10
COMMANDS: tuple[str, ...] = tuple(c.name for c in DrivingCommand)


def severity_key(record: TriageRecord) -> tuple:
    """Worst first: lowest PDMS, then the earlier first failure (a failure at 0.3 s is worse than one at 3.5 s,
    and any failure than none), then the token (a stable order)."""
    step = record.plan.first_failure_step
    return record.plan.pdms, step if step >= 0 else 10**6, record.token


def regression_key(record: TriageRecord) -> tuple:
    """Largest PDMS regression of B against A first, then B's lower PDMS, then the token."""
    drop = record.regression("pdms")
    return -(drop if drop is not None else 0.0), record.compare.pdms if record.compare else 0.0, record.token


def rank_records(records: Iterable[TriageRecord]) -> list[TriageRecord]:
    """The order a reviewer walks the scenes: by regression for A/B, by severity otherwise."""
    records = list(records)
    if records and all(r.compare is not None for r in records):
        return sorted(records, key=regression_key)
    return sorted(records, key=severity_key)


def cause_counts(records: Iterable[TriageRecord]) -> dict[FailureCause, int]:
    """Scenes per cause, every cause present (zeros included), in report order."""
    counts = dict.fromkeys(CAUSE_ORDER, 0)
    for record in records:
        counts[record.cause] += 1
    return counts


def command_cause_counts(records: Iterable[TriageRecord]) -> dict[str, dict[FailureCause, int]]:
    """Driving command -> scenes per cause, for the commands that occur (in LEFT, STRAIGHT, RIGHT, UNKNOWN order)."""
    records = list(records)
    out: dict[str, dict[FailureCause, int]] = {}
    for command in COMMANDS:
        chosen = [r for r in records if r.command == command]
        if chosen:
            out[command] = cause_counts(chosen)
    return out


def pdms_histogram(values: Sequence[float], bins: int = HISTOGRAM_BINS) -> np.ndarray:
    """(bins,) int64 counts of PDMS in [0, 1] split into equal bins; 1.0 falls in the last bin."""
    values = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    counts, _ = np.histogram(values, bins=bins, range=(0.0, 1.0))
    return counts.astype(np.int64)


def worst_per_cause(records: Iterable[TriageRecord], limit: int) -> dict[FailureCause, list[TriageRecord]]:
    """The `limit` worst scenes of every failure cause that occurs (severity order), passes left out."""
    ranked = sorted(records, key=severity_key)
    out: dict[FailureCause, list[TriageRecord]] = {}
    for cause in FAILURE_CAUSES:
        chosen = [r for r in ranked if r.cause is cause][: max(0, limit)]
        if chosen:
            out[cause] = chosen
    return out


@dataclass(frozen=True)
class Regression:
    """One scene where B scored worse than A.

    Attributes:
        record: the scene's record.
        drops: sub-score name -> A - B (> 0: B is worse), for every name in SCORE_NAMES.
    """

    record: TriageRecord
    drops: dict[str, float]

    @property
    def pdms_drop(self) -> float:
        return self.drops["pdms"]


def regressions(records: Iterable[TriageRecord]) -> list[Regression]:
    """Scenes where B's PDMS is below A's, largest drop first (A/B records only)."""
    found = []
    for record in records:
        if record.compare is None:
            continue
        drops = {name: record.plan.score(name) - record.compare.score(name) for name in SCORE_NAMES}
        if drops["pdms"] > 0.0:
            found.append(Regression(record, drops))
    found.sort(key=lambda r: regression_key(r.record))
    return found


def sub_metric_regressions(records: Iterable[TriageRecord]) -> dict[str, tuple[int, int]]:
    """Sub-score name -> (scenes where B is worse, scenes where B is better) over the A/B records."""
    out = {name: (0, 0) for name in SCORE_NAMES}
    for record in records:
        if record.compare is None:
            continue
        for name in SCORE_NAMES:
            drop = record.plan.score(name) - record.compare.score(name)
            worse, better = out[name]
            out[name] = (worse + (drop > 0), better + (drop < 0))
    return out
