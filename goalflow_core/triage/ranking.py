"""Pure summaries of triage records: rank order, counts per cause and command, the PDMS histogram, the worst scenes
per cause and the A/B regression ranking. No I/O."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from goalflow_core.data.types import DrivingCommand
from goalflow_core.triage.causes import FAILURE_CAUSES, FailureCause, cause_order
from goalflow_core.triage.records import TriageRecord, score_names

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


def records_version(records: Iterable[TriageRecord], default: str = "v1.1") -> str:
    """The scoring version of a triage's records (plan A's; `default` when there are none)."""
    return next((r.plan.version for r in records), default)


def cause_counts(records: Iterable[TriageRecord], version: str | None = None) -> dict[FailureCause, int]:
    """Scenes per cause, every cause of the version present (zeros included), in report order. `version`: the
    records' own when None (v1.x causes, or v2.2's)."""
    records = list(records)
    counts = dict.fromkeys(cause_order(version or records_version(records)), 0)
    for record in records:
        counts[record.cause] = counts.get(record.cause, 0) + 1
    return counts


def command_cause_counts(records: Iterable[TriageRecord], version: str | None = None
                         ) -> dict[str, dict[FailureCause, int]]:
    """Driving command -> scenes per cause, for the commands that occur (in LEFT, STRAIGHT, RIGHT, UNKNOWN order)."""
    records = list(records)
    version = version or records_version(records)
    out: dict[str, dict[FailureCause, int]] = {}
    for command in COMMANDS:
        chosen = [r for r in records if r.command == command]
        if chosen:
            out[command] = cause_counts(chosen, version)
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
        drops: sub-score name -> A - B (> 0: B is worse), for every name of the version (records.score_names).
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
        drops = {name: _drop(record, name) for name in record.plan.score_names}
        if drops["pdms"] > 0.0:
            found.append(Regression(record, drops))
    found.sort(key=lambda r: regression_key(r.record))
    return found


def sub_metric_regressions(records: Iterable[TriageRecord]) -> dict[str, tuple[int, int]]:
    """Sub-score name -> (scenes where B is worse, scenes where B is better) over the A/B records."""
    records = list(records)
    out = {name: (0, 0) for name in score_names(records_version(records))}
    for record in records:
        if record.compare is None:
            continue
        for name in out:
            drop = _drop(record, name)
            worse, better = out[name]
            out[name] = (worse + (drop > 0), better + (drop < 0))
    return out


def _drop(record: TriageRecord, name: str) -> float:
    """A - B on one sub-score; 0 where either is NaN (v2.2's EC without a previous frame)."""
    drop = record.plan.score(name) - record.compare.score(name)
    return 0.0 if np.isnan(drop) else float(drop)


@dataclass(frozen=True)
class VerdictChange:
    """One scene of a both-versions triage whose verdict differs between the versions.

    Attributes:
        record: the scene's record (`plan` under v2.2, `other_version` under v1.1).
        kind: "pass -> fail" (passes v1.1, fails v2.2), "fail -> pass" or "cause changed".
        metric: the v2.2 sub-metric responsible: the one behind v2.2's cause where v2.2 fails, else the v2.2
            counterpart of v1.1's cause that now passes (v1.1's comfort: HC).
    """

    record: TriageRecord
    kind: str
    metric: str


_V22_COUNTERPART = {"comfort": "hc"}  # v1.1's comfort has no v2.2 column; history comfort is the nearest


def verdict_changes(records: Iterable[TriageRecord]) -> list[VerdictChange]:
    """The scenes of a both-versions triage whose verdict changes between v1.1 and v2.2 (pass -> fail, fail ->
    pass, or another cause), worst under v2.2 first. Records without `other_version` are skipped."""
    found = []
    for record in sorted(records, key=severity_key):
        other = record.other_version
        if other is None or other.cause is record.plan.cause:
            continue
        v1, v2 = (other, record.plan) if record.plan.version == "v2.2" else (record.plan, other)
        if v1.passed:
            kind = "pass -> fail"
        elif v2.passed:
            kind = "fail -> pass"
        else:
            kind = "cause changed"
        metric = v2.cause.metric if not v2.passed else v1.cause.metric
        found.append(VerdictChange(record, kind, _V22_COUNTERPART.get(metric, metric)))
    return found
