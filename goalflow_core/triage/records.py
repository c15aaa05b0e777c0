"""The per-scene triage record: what one plan's output scored, why it failed, and (A/B) what a second plan scored.

Built from the one scoring path's output (`metrics.scoring.PlanScores`); the first failing sub-metric is
`TrajectoryMetrics.failing_metrics`' first entry, the one `why_failed` names, and the cause is
`causes.classify_failure` of the same list. Records are plain values, so they pickle (worker processes, Ray) and
round-trip through JSON (`to_dict` / `from_dict`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from goalflow_core.metrics.pdm import TrajectoryMetrics
from goalflow_core.triage.causes import PROGRESS_FAILURE_EP, FailureCause, classify_failure

SCORE_NAMES: tuple[str, ...] = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")
STEP_S = 0.1  # the scored states are 0.1 s apart (41 states over 4 s)


@dataclass(frozen=True)
class PlanOutcome:
    """One plan's output trajectory of one scene, scored (NAVSIM v1.1 unless `version` says otherwise).

    Attributes:
        nc, dac, ddc, ttc, ep, comfort, pdms: the sub-scores and the PDM score (DDC is computed in both versions;
            only v1.0 multiplies it into the PDMS).
        first_failure: the earliest failing sub-metric ("nc", "dac", "ddc", "ttc", "comfort"), None if none.
        first_failure_step: its step in the 41 scored states (0.1 s apart), -1 if none.
        failing: every failing sub-metric, earliest first.
        cause: the scene's failure cause (causes.classify_failure).
        why_failed: the one-line explanation (TrajectoryMetrics.why_failed).
        goal_source: where the conditioning goal came from ("predicted", "ground_truth", "override", "none").
        used_shadow: whether the planner output its goal-free shadow trajectory.
        output_reason: the planner's one line on why the output is what it is.
        version / state_mode: how it was scored.
    """

    nc: float
    dac: float
    ddc: float
    ttc: float
    ep: float
    comfort: float
    pdms: float
    first_failure: str | None
    first_failure_step: int
    failing: tuple[str, ...]
    cause: FailureCause
    why_failed: str
    goal_source: str
    used_shadow: bool
    output_reason: str
    version: str
    state_mode: str

    @property
    def first_failure_s(self) -> float | None:
        """Time of the first failure in seconds from the current frame, None if nothing failed."""
        return None if self.first_failure_step < 0 else self.first_failure_step * STEP_S

    def score(self, name: str) -> float:
        return float(getattr(self, name))


def plan_outcome(scores: TrajectoryMetrics, row: int, goal_source: str, used_shadow: bool, output_reason: str = "",
                 progress_threshold: float = PROGRESS_FAILURE_EP) -> PlanOutcome:
    """The outcome of row `row` of scored trajectories (the output row of `score_plan`)."""
    failing = scores.failing_metrics(row)
    values = scores.row(row)
    metrics = tuple(metric for _, metric, _ in failing)
    return PlanOutcome(
        nc=float(values["nc"]), dac=float(values["dac"]), ddc=float(values["ddc"]), ttc=float(values["ttc"]),
        ep=float(values["ep"]), comfort=float(values["comfort"]), pdms=float(values["pdms"]),
        first_failure=failing[0][1] if failing else None,
        first_failure_step=int(failing[0][0]) if failing else -1,
        failing=metrics,
        cause=classify_failure(metrics, float(values["ep"]), progress_threshold),
        why_failed=scores.why_failed(row),
        goal_source=str(goal_source), used_shadow=bool(used_shadow), output_reason=output_reason,
        version=scores.version, state_mode=scores.state_mode,
    )


@dataclass(frozen=True)
class TriageRecord:
    """One triaged scene.

    Attributes:
        token: the scene token (its current frame's).
        log_name: the log it was cut from.
        command: the driving command of the current frame ("LEFT", "STRAIGHT", "RIGHT", "UNKNOWN").
        fingerprint: the run it belongs to (triage.fingerprint): model files, plan parameters, scoring options.
        plan: the output of plan A (the checkpoint triaged).
        compare: the output of plan B (A/B: a second checkpoint or parameter set), else None.
        human_pdms: the human trajectory's PDMS under the same scoring, None without 4 s of future.
        seconds: wall time to plan and score the scene (not part of equality).
    """

    token: str
    log_name: str
    command: str
    fingerprint: str
    plan: PlanOutcome
    compare: PlanOutcome | None = None
    human_pdms: float | None = None
    seconds: float = 0.0

    @property
    def cause(self) -> FailureCause:
        return self.plan.cause

    def regression(self, name: str = "pdms") -> float | None:
        """How much worse B is than A on a sub-score (A - B; > 0 means B regressed), None without B."""
        if self.compare is None:
            return None
        return self.plan.score(name) - self.compare.score(name)

    def same_result(self, other: TriageRecord) -> bool:
        """Equal apart from the timing."""
        return _without_seconds(self) == _without_seconds(other)

    def to_dict(self) -> dict[str, Any]:
        return _plain(asdict(self))

    @staticmethod
    def from_dict(data: dict[str, Any]) -> TriageRecord:
        return TriageRecord(
            token=str(data["token"]), log_name=str(data["log_name"]), command=str(data["command"]),
            fingerprint=str(data["fingerprint"]), plan=_outcome_from_dict(data["plan"]),
            compare=None if data.get("compare") is None else _outcome_from_dict(data["compare"]),
            human_pdms=None if data.get("human_pdms") is None else float(data["human_pdms"]),
            seconds=float(data.get("seconds", 0.0)),
        )


def _without_seconds(record: TriageRecord) -> dict[str, Any]:
    out = record.to_dict()
    out.pop("seconds")
    return out


def _outcome_from_dict(data: dict[str, Any]) -> PlanOutcome:
    values = dict(data)
    values["failing"] = tuple(values.get("failing", ()))
    values["cause"] = FailureCause(values["cause"])
    for name in SCORE_NAMES:
        values[name] = float("nan") if values[name] is None else float(values[name])
    values["first_failure_step"] = int(values["first_failure_step"])
    return PlanOutcome(**values)


def _plain(value: Any) -> Any:
    """JSON-ready: enums as their values, tuples as lists, non-finite floats as None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, FailureCause):
        return value.value
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
