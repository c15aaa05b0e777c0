"""The triage store of an output folder: resumable, and never half-written.

Layout of OUT/:
    triage.json            the merged result of the last finished run (format below), written atomically
    triage.md, pdms_histogram.png   the report (triage.report), written atomically
    worst/<cause>/<token>.rrd       recordings of the worst scenes, when the caller makes them
    .triage_parts/part-<fingerprint>-<time_ns>-<pid>.jsonl
                           results as they come in: one JSON object a line, {"kind": "scene", "record": {...}} or
                           {"kind": "failed", "token": ..., "error": ...}; each part is written whole to a temp file
                           and renamed, so a killed run leaves complete parts or none (and temps that the next run
                           removes)

Resuming: the scenes already scored are the records of this run's fingerprint found in triage.json and in the
parts; they are skipped. A record of another fingerprint (another checkpoint, seed, parameter or scoring option) is
never reused. Failed scenes are tried again. `finish` merges triage.json and the parts of this fingerprint into a
new triage.json restricted to the run's tokens (ranked, worst first), then deletes the parts it merged and any
part of another fingerprint. A run killed after the merge and before the deletion leaves parts that repeat
triage.json; they are merged again as the same rows.

triage.json: {"format": "goalflow-triage", "version": 1, "fingerprint": str, "run": {...what ran...},
"scenes": [TriageRecord.to_dict(), ...] ranked, "failed": [{"token", "error"}, ...]}.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from goalflow_core.data.fileio import atomic_write_bytes, describe_write_error, remove_stale_temps
from goalflow_core.errors import CorruptLogError, MissingFileError, OutputError
from goalflow_core.triage.causes import FailureCause
from goalflow_core.triage.ranking import rank_records
from goalflow_core.triage.records import TriageRecord

TRIAGE_JSON = "triage.json"
PARTS_FOLDER = ".triage_parts"
FORMAT_NAME = "goalflow-triage"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class FailedScene:
    """A scene that could not be triaged (reported and skipped)."""

    token: str
    error: str


@dataclass(frozen=True)
class TriageResults:
    """A finished triage (what triage.json holds).

    Attributes:
        fingerprint: the run's fingerprint.
        run: what ran (split, checkpoints, plan parameters, scoring, backend, times), as the caller gave it.
        records: the triaged scenes, ranked (worst or most regressed first).
        failed: the scenes that failed, in token order.
    """

    fingerprint: str
    run: dict[str, Any]
    records: tuple[TriageRecord, ...]
    failed: tuple[FailedScene, ...] = ()

    @property
    def version(self) -> str:
        """The version plan A was scored under, which its causes speak (the records', else the run's "metrics"
        description, else v1.1)."""
        described = str(self.run.get("metrics", "v1.1")).split(",")[0].strip()
        fallback = "v2.2" if described in ("v2.2", "both") else "v1.1"
        return next((r.plan.version for r in self.records), fallback)

    @property
    def other_version(self) -> str | None:
        """A both-versions triage's second version (v1.1), else None."""
        return next((r.other_version.version for r in self.records if r.other_version is not None), None)

    @property
    def has_compare(self) -> bool:
        return bool(self.records) and all(r.compare is not None for r in self.records)

    def select(self, causes: Iterable[FailureCause | str] | None = None,
               commands: Iterable[str] | None = None) -> list[TriageRecord]:
        """The ranked records of the given causes and driving commands (None = all), e.g. for a viewer's filters."""
        wanted_causes = None if causes is None else {FailureCause(c) for c in causes}
        wanted_commands = None if commands is None else {c.upper() for c in commands}
        return [r for r in self.records
                if (wanted_causes is None or r.cause in wanted_causes)
                and (wanted_commands is None or r.command in wanted_commands)]

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "fingerprint": self.fingerprint, "run": self.run,
                "scenes": [r.to_dict() for r in self.records],
                "failed": [{"token": f.token, "error": f.error} for f in self.failed]}


def load_triage(out_dir: str | Path) -> TriageResults:
    """Read OUT/triage.json (what `serve --triage` walks). One-line errors for a missing or foreign file."""
    path = Path(out_dir) / TRIAGE_JSON
    if not path.is_file():
        raise MissingFileError(f"{path} does not exist; run `goalflow-viz triage --out {Path(out_dir)}` first")
    try:
        data = json.loads(path.read_text())
        if data.get("format") != FORMAT_NAME:
            raise ValueError(f"format {data.get('format')!r}")
        if data.get("version") != FORMAT_VERSION:
            raise ValueError(f"version {data.get('version')!r}, this code reads {FORMAT_VERSION}")
        records = tuple(TriageRecord.from_dict(r) for r in data["scenes"])
        failed = tuple(FailedScene(str(f["token"]), str(f["error"])) for f in data.get("failed", ()))
        return TriageResults(str(data["fingerprint"]), dict(data.get("run", {})), records, failed)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise CorruptLogError(f"{path} is not a triage result this version reads ({exc}); run triage again into "
                              "an empty folder") from None


@dataclass
class TriageStore:
    """The results of one fingerprint in an output folder (see the module docstring)."""

    out_dir: Path
    fingerprint: str

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)

    @property
    def parts_dir(self) -> Path:
        return self.out_dir / PARTS_FOLDER

    def prepare(self) -> None:
        """Create the folders and remove temps that killed runs left (never those of a live process)."""
        try:
            self.parts_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(describe_write_error(self.parts_dir, exc)) from exc
        remove_stale_temps(self.parts_dir)
        remove_stale_temps(self.out_dir)

    def scored(self) -> dict[str, TriageRecord]:
        """token -> record of this fingerprint already stored (triage.json, then the parts, later wins)."""
        records: dict[str, TriageRecord] = {}
        path = self.out_dir / TRIAGE_JSON
        if path.is_file():
            try:
                previous = load_triage(self.out_dir)
            except CorruptLogError:
                previous = None  # rescored and replaced at the end
            if previous is not None and previous.fingerprint == self.fingerprint:
                records.update((r.token, r) for r in previous.records if r.fingerprint == self.fingerprint)
        for part in self._parts(self.fingerprint):
            for row in _read_part(part):
                if row.get("kind") == "scene":
                    record = TriageRecord.from_dict(row["record"])
                    if record.fingerprint == self.fingerprint:
                        records[record.token] = record
        return records

    def append(self, records: Sequence[TriageRecord], failed: Sequence[FailedScene] = ()) -> Path | None:
        """Write one part holding these results (atomically); None when there is nothing to write."""
        if not records and not failed:
            return None
        lines = [json.dumps({"kind": "scene", "record": r.to_dict()}) for r in records]
        lines += [json.dumps({"kind": "failed", "token": f.token, "error": f.error}) for f in failed]
        path = self.parts_dir / f"part-{self.fingerprint}-{time.time_ns()}-{os.getpid()}.jsonl"
        try:
            return atomic_write_bytes(path, ("\n".join(lines) + "\n").encode(), sync=True)
        except OSError as exc:
            raise OutputError(describe_write_error(path, exc)) from exc

    def finish(self, tokens: Sequence[str], run: Mapping[str, Any]) -> TriageResults:
        """Merge everything of this fingerprint for `tokens` into triage.json (ranked), then drop the parts."""
        parts = self._parts(None)
        scored = self.scored()
        failures: dict[str, str] = {}
        for part in self._parts(self.fingerprint):
            for row in _read_part(part):
                if row.get("kind") == "failed":
                    failures[str(row["token"])] = str(row["error"])
        wanted = list(dict.fromkeys(tokens))
        records = rank_records(scored[t] for t in wanted if t in scored)
        failed = tuple(FailedScene(t, failures[t]) for t in sorted(failures) if t in set(wanted) and t not in scored)
        results = TriageResults(self.fingerprint, dict(run), tuple(records), failed)
        path = self.out_dir / TRIAGE_JSON
        try:
            atomic_write_bytes(path, json.dumps(results.to_json(), indent=1).encode(), sync=True)
        except OSError as exc:
            raise OutputError(describe_write_error(path, exc)) from exc
        for part in parts:
            part.unlink(missing_ok=True)
        return results

    def _parts(self, fingerprint: str | None) -> list[Path]:
        pattern = "part-*.jsonl" if fingerprint is None else f"part-{fingerprint}-*.jsonl"
        try:
            return sorted(self.parts_dir.glob(pattern))
        except OSError:
            return []


def _read_part(path: Path) -> list[dict[str, Any]]:
    """The rows of one part; a part that cannot be read counts as absent (its scenes are scored again)."""
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError):
        return []
