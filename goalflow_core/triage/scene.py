"""Plan one scene with a loaded planner, score its output on the one scoring path, and triage it.

The scoring context (NAVSIM's metric cache, PDM-Closed included) is built once per scene and shared by plan A,
plan B and the human trajectory, which are scored in one `score_plan` call (rows are independent, so each gets the
numbers it would get alone). A B that uses A's model reuses A's encoding: only `plan` runs again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from goalflow_core.data.types import Scene
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import PlanParams, PlanResult, SceneEncoding
from goalflow_core.triage.causes import PROGRESS_FAILURE_EP
from goalflow_core.triage.records import TriageRecord, plan_outcome

HUMAN_POSES = 8  # the 4 s at 2 Hz that NAVSIM scores


@dataclass(frozen=True)
class PlanVariant:
    """A loaded planner and the parameters of its plan (A, or B of an A/B triage).

    Attributes:
        planner: the planner.
        params: its PlanParams (`planner.with_defaults(...)`).
        goal_scores_dir: the release's per-token goal logits instead of the navi model, or None.
        write_goal_scores_dir: write each scene's navi logits there as goal-score files (a later run reads them
            as `goal_scores_dir`), or None.
    """

    planner: GoalFlowPlanner
    params: PlanParams
    goal_scores_dir: Path | None = None
    write_goal_scores_dir: Path | None = None

    def encode(self, scene: Scene) -> SceneEncoding:
        if self.goal_scores_dir is not None:
            return self.planner.encode(scene, goal_scores_dir=self.goal_scores_dir)
        encoding = self.planner.encode(scene)
        if self.write_goal_scores_dir is not None:
            from goalflow_core.model.goal_score_files import write_encoding_goal_scores

            write_encoding_goal_scores(self.write_goal_scores_dir, encoding)
        return encoding

    def shares_encoding_with(self, other: PlanVariant) -> bool:
        return self.planner is other.planner and self.goal_scores_dir == other.goal_scores_dir


def plan_and_triage_scene(
    scene: Scene, plan: PlanVariant, compare: PlanVariant | None = None, metrics: MetricsConfig | None = None,
    fingerprint: str = "", progress_threshold: float = PROGRESS_FAILURE_EP,
) -> TriageRecord:
    """Plan `scene` with A (and B), score the outputs (and the human trajectory) and return the triage record.

    Raises MapError for a scene without a map (nothing can be scored) and whatever loading its sensors raises;
    a batch reports those per scene and goes on.
    """
    start = time.perf_counter()
    context = build_scoring_context(scene, metrics)  # first: a scene without a map fails before the model runs
    encoding = plan.encode(scene)
    result = plan.planner.plan(encoding, plan.params)
    named: dict[str, np.ndarray] = {"output": result.output}
    result_b: PlanResult | None = None
    if compare is not None:
        encoding_b = encoding if compare.shares_encoding_with(plan) else compare.encode(scene)
        result_b = compare.planner.plan(encoding_b, compare.params)
        named["compare"] = result_b.output
    if scene.metadata.num_future_frames >= HUMAN_POSES:
        named["human"] = scene.future_trajectory(HUMAN_POSES).astype(np.float32)  # as NAVSIM's Trajectory holds it
    scores = score_plan(context, named)

    def outcome(name: str, planned: PlanResult):
        return plan_outcome(scores.scores, scores.named[name], planned.goal_source.value, planned.used_shadow,
                            planned.output_reason, progress_threshold)

    return TriageRecord(
        token=scene.token,
        log_name=scene.metadata.log_name,
        command=scene.current_frame.ego.command.name,
        fingerprint=fingerprint,
        plan=outcome("output", result),
        compare=None if result_b is None else outcome("compare", result_b),
        human_pdms=float(scores.row("human")["pdms"]) if "human" in scores.named else None,
        seconds=time.perf_counter() - start,
    )
