"""Record the worst scenes of a triage, per failure cause, as `.rrd` files next to its report.

Each recording is made on the one logging path (`batch.RecordJob` -> `sinks.write_replan` -> `log_replan`) with the
plan parameters the triage used, so it shows the failure the triage scored; the failure is named in the recording's
summary (a heading above the scene summary) and in its `triage` property. Files go to
`<out>/worst/<cause>/<token>.rrd` (`goalflow_core.triage.worst_recording_path`, where the report links them).

A rerun over the same folder records only what is missing: `worst/recorded.json` names the triage fingerprint each
file was made for, and recordings of scenes no longer among the worst are removed.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from goalflow_core.batch import Backend
from goalflow_core.data.fileio import atomic_write_bytes, describe_write_error
from goalflow_core.errors import OutputError
from goalflow_core.triage import TriageResults, worst_per_cause, worst_recording_path
from goalflow_core.triage.causes import FailureCause
from goalflow_core.triage.records import TriageRecord, score_label
from goalflow_core.triage.report import WORST_FOLDER
from goalflow_viz.recording.batch import (
    BatchSummary,
    RecordingNote,
    RecordJob,
    RecordTarget,
    SceneOutcome,
    record_scenes,
)

MANIFEST = "recorded.json"
PROPERTY_NAME = "triage"


@dataclass(frozen=True)
class WorstScene:
    """One scene to record: its record, its cause and its rank among the scenes of that cause (1 = worst)."""

    record: TriageRecord
    cause: FailureCause
    rank: int


def worst_scenes(results: TriageResults, limit: int) -> list[WorstScene]:
    """The `limit` worst scenes of every failure cause, in report order."""
    return [WorstScene(record, cause, rank) for cause, chosen in worst_per_cause(results.records, limit).items()
            for rank, record in enumerate(chosen, 1)]


def failure_note(scene: WorstScene, results: TriageResults) -> RecordingNote:
    """The failure named for the recording: a summary heading and the `triage` property."""
    plan = scene.record.plan
    first = "none" if plan.first_failure is None else (f"{score_label(plan.first_failure, plan.version)} at step "
                                                        f"{plan.first_failure_step} ({plan.first_failure_s:.1f} s)")
    overall = next(i for i, r in enumerate(results.records, 1) if r.token == scene.record.token)
    scores = ", ".join(f"{score_label(name, plan.version)} {plan.score(name):.3f}" for name in plan.score_names)
    lines = [f"## Triage: {scene.cause.label} (metrics {plan.version})", "",
             f"- worst {scene.rank} of the **{scene.cause.label}** scenes, {overall} of {len(results.records)} "
             "overall",
             f"- first failure: {first}; {plan.why_failed}",
             f"- output scores: {scores}; command {scene.record.command}",
             f"- triage run `{results.fingerprint}`"]
    if scene.record.compare is not None:
        compare = scene.record.compare
        lines.append(f"- B: {score_label('pdms', compare.version)} {compare.pdms:.3f} ({compare.cause.label})")
    properties = (("cause", scene.cause.value), ("cause_label", scene.cause.label), ("rank", scene.rank),
                  ("rank_overall", overall), ("output_pdms", plan.pdms),
                  ("first_failure", plan.first_failure or "none"),
                  ("first_failure_step", plan.first_failure_step), ("why_failed", plan.why_failed),
                  ("fingerprint", results.fingerprint))
    return RecordingNote("\n".join(lines), PROPERTY_NAME, properties)


def record_worst_scenes(
    results: TriageResults, out_dir: Path, limit: int, job: RecordJob, backend: Backend | None = None,
    on_start: Callable[[int, int], None] | None = None, on_done: Callable[[SceneOutcome], None] | None = None,
) -> tuple[BatchSummary, int]:
    """Record the worst `limit` scenes per cause into `out_dir/worst/` with `job`'s data, model and plan changes.

    Returns (what was recorded now, how many recordings were kept from an earlier run). `on_start(todo, kept)` is
    called before the batch starts.
    """
    out_dir = Path(out_dir)
    chosen = worst_scenes(results, limit)
    manifest_path = out_dir / WORST_FOLDER / MANIFEST
    made_for = _read_manifest(manifest_path)
    # manifest keys: paths relative to out_dir, so a moved folder keeps its recordings
    wanted = {worst_recording_path(out_dir, s.cause, s.record.token).relative_to(out_dir).as_posix(): s
              for s in chosen}
    _remove_unwanted(out_dir, set(wanted))
    todo = {rel: s for rel, s in wanted.items()
            if made_for.get(rel) != results.fingerprint or not (out_dir / rel).is_file()}
    kept = len(wanted) - len(todo)
    if on_start is not None:
        on_start(len(todo), kept)
    if not todo:
        return BatchSummary(), kept
    targets = {s.record.token: RecordTarget(out_dir / rel, failure_note(s, results)) for rel, s in todo.items()}
    # a token is one scene, so one cause: every token of `todo` is recorded once
    summary = record_scenes(RecordJob(job.data, job.model, job.plan_changes, out_dir / WORST_FOLDER,
                                      job.with_metrics, job.torch_threads, targets, job.command_line),
                            list(targets), backend, on_done)
    written = {Path(o.path) for o in summary.written if o.path is not None}
    recorded = {rel: fp for rel, fp in made_for.items() if rel in wanted and rel not in todo}
    recorded |= {rel: results.fingerprint for rel in todo if out_dir / rel in written}
    _write_manifest(manifest_path, recorded)
    return summary, kept


def _read_manifest(path: Path) -> dict[str, str]:
    try:
        data = json.loads(path.read_text())
        return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}  # no manifest, or an unreadable one: everything is recorded again


def _write_manifest(path: Path, recorded: dict[str, str]) -> None:
    try:
        atomic_write_bytes(path, json.dumps(recorded, indent=1, sort_keys=True).encode(), sync=True)
    except OSError as exc:
        raise OutputError(describe_write_error(path, exc)) from exc


def _remove_unwanted(out_dir: Path, wanted: set[str]) -> None:
    """Recordings under worst/ of scenes that are no longer among the worst (the report would not link them)."""
    folder = out_dir / WORST_FOLDER
    if not folder.is_dir():
        return
    for path in folder.glob("*/*.rrd"):
        if path.relative_to(out_dir).as_posix() not in wanted:
            path.unlink(missing_ok=True)
