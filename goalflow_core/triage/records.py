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

from goalflow_core.metrics.pdm import VERSION_V2_2, TrajectoryMetrics
from goalflow_core.triage.causes import PROGRESS_FAILURE_EP, FailureCause, classify_failure

SCORE_NAMES: tuple[str, ...] = ("nc", "dac", "ddc", "ttc", "ep", "comfort", "pdms")  # v1.x's (pdms = the PDMS)
V22_SCORE_NAMES: tuple[str, ...] = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "pdms")  # pdms = EPDMS
V22_ONLY_NAMES: tuple[str, ...] = ("tlc", "lk", "hc", "ec")
STEP_S = 0.1  # the scored states are 0.1 s apart (41 states over 4 s)


def score_names(version: str) -> tuple[str, ...]:
    """The sub-scores (and the final score, "pdms") a plan scored under `version` has."""
    return V22_SCORE_NAMES if version == VERSION_V2_2 else SCORE_NAMES


def score_label(name: str, version: str) -> str:
    """How tables name a sub-score: "NC", ..., "C" (v1.x comfort), "PDMS", or "EPDMS" for v2.2's final score."""
    if name == "pdms":
        return "EPDMS" if version == VERSION_V2_2 else "PDMS"
    return "C" if name == "comfort" else name.upper()


@dataclass(frozen=True)
class PlanOutcome:
    """One plan's output trajectory of one scene, scored (NAVSIM v1.1 unless `version` says otherwise).

    Attributes:
        nc, dac, ddc, ttc, ep, comfort, pdms: the sub-scores and the PDM score (DDC is computed in every version;
            v1.0 and v2.2 multiply it into the score). Under v2.2 they hold v2.2's values and `pdms` is the EPDMS
            (comfort stays v1.1's, for reference: the EPDMS does not use it).
        tlc, lk, hc, ec: v2.2's traffic-light compliance, lane keeping, history and extended comfort (NaN under
            v1.x; EC is NaN without the previous frame's plan).
        first_failure: the earliest failing sub-metric ("nc", "dac", "ddc", "ttc", "comfort"; v2.2: "nc", "dac",
            "ddc", "tlc", "ttc", "lk", "hc", "ec"), None if none.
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
    tlc: float = math.nan
    lk: float = math.nan
    hc: float = math.nan
    ec: float = math.nan

    @property
    def score_names(self) -> tuple[str, ...]:
        return score_names(self.version)

    @property
    def passed(self) -> bool:
        return self.cause is FailureCause.NONE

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
    v22 = {name: float(values[name]) for name in V22_ONLY_NAMES} if scores.version == VERSION_V2_2 else {}
    return PlanOutcome(
        nc=float(values["nc"]), dac=float(values["dac"]), ddc=float(values["ddc"]), ttc=float(values["ttc"]),
        ep=float(values["ep"]), comfort=float(values["comfort"]), pdms=float(values["pdms"]),
        first_failure=failing[0][1] if failing else None,
        first_failure_step=int(failing[0][0]) if failing else -1,
        failing=metrics,
        cause=classify_failure(metrics, float(values["ep"]), progress_threshold),
        why_failed=scores.why_failed(row),
        goal_source=str(goal_source), used_shadow=bool(used_shadow), output_reason=output_reason,
        version=scores.version, state_mode=scores.state_mode, **v22,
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
        human_pdms: the human trajectory's PDMS (EPDMS under v2.2) under the same scoring, None without 4 s of
            future.
        seconds: wall time to plan and score the scene (not part of equality).
        other_version: a both-versions triage: plan A's same output scored under the other version (v1.1 when
            `plan` is v2.2's), else None.
        previous_token: v2.2 with extended comfort: the scene 0.5 s earlier whose plan EC compared with ("" when
            none was planned: no frame 0.5 s earlier in the log, or EC off).
        previous_note: why the predecessor could not be planned ("" when it was, or when there is none).
    """

    token: str
    log_name: str
    command: str
    fingerprint: str
    plan: PlanOutcome
    compare: PlanOutcome | None = None
    human_pdms: float | None = None
    seconds: float = 0.0
    other_version: PlanOutcome | None = None
    previous_token: str = ""
    previous_note: str = ""

    @property
    def cause(self) -> FailureCause:
        return self.plan.cause

    @property
    def version(self) -> str:
        return self.plan.version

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
            other_version=None if data.get("other_version") is None else _outcome_from_dict(data["other_version"]),
            previous_token=str(data.get("previous_token", "")),
            previous_note=str(data.get("previous_note", "")),
        )


def _without_seconds(record: TriageRecord) -> dict[str, Any]:
    out = record.to_dict()
    out.pop("seconds")
    return out


def _outcome_from_dict(data: dict[str, Any]) -> PlanOutcome:
    values = dict(data)
    values["failing"] = tuple(values.get("failing", ()))
    values["cause"] = FailureCause(values["cause"])
    for name in (*SCORE_NAMES, *V22_ONLY_NAMES):  # JSON holds NaN as null; v1.x records have no v2.2 names
        values[name] = float("nan") if values.get(name) is None else float(values[name])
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
