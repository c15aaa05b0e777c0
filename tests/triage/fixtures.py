"""A small triage split and job (4 scenes of 2 real-format logs, few samples, one Euler step) and hand-built
triage records for the pure parts."""

from __future__ import annotations

from pathlib import Path

from goalflow_core.triage import DataSpec, FailureCause, PlannerSpec, PlanOutcome, TriageJob, TriageRecord
from tests.data_fixtures import build_small_split

FAST_PLAN = (("samples", 8), ("steps", 1))


def build_triage_split(root: Path) -> DataSpec:
    """2 logs x 28 frames: two scenes per log, four in all."""
    info = build_small_split(root, num_logs=2, frames_per_log=28)
    return DataSpec(info.data_root, info.split, info.maps_root)


def fast_job(data: DataSpec, compare: bool = False, seed: int = 0, torch_threads: int | None = None) -> TriageJob:
    changes = (*FAST_PLAN, ("seed", seed))
    b = PlannerSpec(plan_changes=(*changes, ("goal_source", "ground_truth")), label="B") if compare else None
    return TriageJob(data, PlannerSpec(plan_changes=changes), b, torch_threads=torch_threads)


def outcome(pdms: float, cause: FailureCause = FailureCause.NONE, first: str | None = None, step: int = -1,
            **scores: float) -> PlanOutcome:
    values = {"nc": 1.0, "dac": 1.0, "ddc": 1.0, "ttc": 1.0, "ep": 1.0, "comfort": 1.0, **scores}
    return PlanOutcome(**values, pdms=pdms, first_failure=first, first_failure_step=step,
                       failing=() if first is None else (first,), cause=cause, why_failed=f"{cause.value} at {step}",
                       goal_source="predicted", used_shadow=False, output_reason="", version="v1.1",
                       state_mode="lqr_bicycle")


def record(token: str, plan: PlanOutcome, command: str = "STRAIGHT", compare: PlanOutcome | None = None
           ) -> TriageRecord:
    return TriageRecord(token, "log-a", command, "f" * 16, plan, compare)
