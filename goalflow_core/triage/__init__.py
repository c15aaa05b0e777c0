"""Failure triage over a split: plan and score every scene, name why each failed, rank, report, resume.

Modules (each one job):
- `causes`: the failure causes and the one rule that names a scene's cause;
- `records`: the per-scene record (TriageRecord, PlanOutcome) built from the one scoring path's output;
- `planners`: picklable planner specs, their loading, and the run fingerprint;
- `scene`: `plan_and_triage_scene`, one scene planned (A, and B for A/B) and scored;
- `job`: TriageJob, the picklable job that is also the batch's worker setup;
- `ranking`: pure summaries (rank order, counts, histogram, worst per cause, regressions);
- `store`: triage.json and the resumable, atomically written parts; `load_triage` reads a finished triage;
- `report`: triage.md and the PDMS histogram picture;
- `run`: `run_triage`, the driver that ties them together on a goalflow_core.batch backend.
"""

from goalflow_core.triage.causes import PROGRESS_FAILURE_EP, FailureCause, classify_failure
from goalflow_core.triage.job import DataSpec, TriageJob
from goalflow_core.triage.planners import PlannerSpec, load_planner, plan_params
from goalflow_core.triage.ranking import rank_records, regressions, worst_per_cause
from goalflow_core.triage.records import PlanOutcome, TriageRecord
from goalflow_core.triage.report import worst_recording_path, write_report
from goalflow_core.triage.run import TriageSummary, run_triage
from goalflow_core.triage.scene import PlanVariant, plan_and_triage_scene
from goalflow_core.triage.store import FailedScene, TriageResults, TriageStore, load_triage

__all__ = [
    "PROGRESS_FAILURE_EP", "DataSpec", "FailedScene", "FailureCause", "PlanOutcome", "PlanVariant", "PlannerSpec",
    "TriageJob", "TriageRecord", "TriageResults", "TriageStore", "TriageSummary", "classify_failure",
    "load_planner", "load_triage", "plan_and_triage_scene", "plan_params", "rank_records", "regressions",
    "run_triage", "worst_per_cause", "worst_recording_path", "write_report",
]
