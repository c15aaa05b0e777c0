"""Plan one scene with a loaded planner, score its output on the one scoring path, and triage it.

The scoring context (NAVSIM's metric cache, PDM-Closed included) is built once per scene and shared by plan A,
plan B and the human trajectory, which are scored in one `score_plan` call (rows are independent, so each gets the
numbers it would get alone). A B that uses A's model reuses A's encoding: only `plan` runs again.

A both-versions triage builds a second context (the other version's metric cache) and scores the same plans
there: one plan, two scoring contexts. Under v2.2, EC compares each trajectory with the previous frame's plan of
the same name (metrics.previous_frame): the scene 0.5 s earlier in the same log is planned by the same planners
and parameters ("output" A, "compare" B, "human" its logged future). `PlanCache` keeps the last scenes' plans, so
a triage walking a log in order plans each frame once.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from goalflow_core.data.types import Scene
from goalflow_core.errors import GoalflowError
from goalflow_core.metrics.pdm import VERSION_V2_2, MetricsConfig
from goalflow_core.metrics.previous_frame import PreviousFrame, ScenesByToken, previous_frame_of
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import PlanParams, PlanResult, SceneEncoding
from goalflow_core.triage.causes import PROGRESS_FAILURE_EP
from goalflow_core.triage.records import TriageRecord, plan_outcome

HUMAN_POSES = 8  # the 4 s at 2 Hz that NAVSIM scores
PLAN_CACHE_SCENES = 8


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


@dataclass
class PlanCache:
    """The named trajectories of the last few scenes planned (token -> {"output", "compare", "human"}): the
    predecessor a v2.2 triage needs for EC is usually the scene triaged just before, planned by the same planners
    with the same parameters and seed, so its plan is taken from here instead of planned again."""

    size: int = PLAN_CACHE_SCENES
    _plans: OrderedDict[str, dict[str, np.ndarray]] = field(default_factory=OrderedDict)

    def get(self, token: str) -> dict[str, np.ndarray] | None:
        return self._plans.get(token)

    def put(self, token: str, named: dict[str, np.ndarray]) -> None:
        self._plans[token] = named
        self._plans.move_to_end(token)
        while len(self._plans) > self.size:
            self._plans.popitem(last=False)


def named_plans(scene: Scene, plan: PlanVariant, compare: PlanVariant | None = None
                ) -> tuple[dict[str, np.ndarray], PlanResult, PlanResult | None]:
    """Plan `scene` with A (and B): the named trajectories scored ("output", "compare", "human" where the scene
    has 4 s of future) and the plan results."""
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
    return named, result, result_b


def previous_frame(scenes: ScenesByToken, scene: Scene, plan: PlanVariant, compare: PlanVariant | None,
                   cache: PlanCache | None = None) -> tuple[PreviousFrame | None, str]:
    """The previous frame's plan of `scene` for EC (None when its log has no frame 0.5 s before it) and a note:
    "" or why the predecessor could not be planned (then None too: EC stays undefined for this scene)."""

    def plan_before(before: Scene) -> dict[str, np.ndarray]:
        cached = None if cache is None else cache.get(before.token)
        if cached is not None:
            return cached
        named = named_plans(before, plan, compare)[0]
        if cache is not None:
            cache.put(before.token, named)
        return named

    try:
        return previous_frame_of(scenes, scene, plan_before), ""
    except GoalflowError as exc:  # a predecessor with a broken sensor or map: this scene is still scored
        return None, f"previous frame not planned ({type(exc).__name__}: {exc})"


def plan_and_triage_scene(
    scene: Scene, plan: PlanVariant, compare: PlanVariant | None = None, metrics: MetricsConfig | None = None,
    fingerprint: str = "", progress_threshold: float = PROGRESS_FAILURE_EP,
    other_metrics: MetricsConfig | None = None, scenes: ScenesByToken | None = None, cache: PlanCache | None = None,
) -> TriageRecord:
    """Plan `scene` with A (and B), score the outputs (and the human trajectory) and return the triage record.

    Args:
        other_metrics: a both-versions triage's second scoring; plan A's output scored there too.
        scenes: the split, to plan the previous frame for v2.2's EC (None: EC undefined).
        cache: plans of the scenes triaged just before (the previous frame is usually among them).

    Raises MapError for a scene without a map (nothing can be scored) and whatever loading its sensors raises;
    a batch reports those per scene and goes on.
    """
    start = time.perf_counter()
    metrics = metrics or MetricsConfig()
    context = build_scoring_context(scene, metrics)  # first: a scene without a map fails before the model runs
    other_context = None if other_metrics is None else build_scoring_context(scene, other_metrics)
    named, result, result_b = named_plans(scene, plan, compare)
    if cache is not None:
        cache.put(scene.token, named)
    previous, note = None, ""
    if scenes is not None and VERSION_V2_2 in (metrics.version, getattr(other_metrics, "version", None)):
        previous, note = previous_frame(scenes, scene, plan, compare, cache)
    scores = score_plan(context, named, previous_frame=previous)

    def outcome(name: str, planned: PlanResult, scored=scores):
        return plan_outcome(scored.scores, scored.named[name], planned.goal_source.value, planned.used_shadow,
                            planned.output_reason, progress_threshold)

    other = None
    if other_context is not None:
        other = outcome("output", result, score_plan(other_context, {"output": named["output"]},
                                                     previous_frame=previous))
    return TriageRecord(
        token=scene.token,
        log_name=scene.metadata.log_name,
        command=scene.current_frame.ego.command.name,
        fingerprint=fingerprint,
        plan=outcome("output", result),
        compare=None if result_b is None else outcome("compare", result_b),
        human_pdms=float(scores.row("human")["pdms"]) if "human" in scores.named else None,
        seconds=time.perf_counter() - start,
        other_version=other,
        previous_token="" if previous is None else previous.token,
        previous_note=note,
    )
