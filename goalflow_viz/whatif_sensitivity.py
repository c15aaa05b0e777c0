"""The sensitivity pass: plan and score the logged scene and each candidate what-if edit of it, and rank the edits by
how much they change the plan (`goalflow_core.edits.sensitivity` holds the candidates, the record and the order).

Each edit is one `LoadedScene.with_edits` copy (its sensors re-made, its own encoding and scoring context) planned
with the logged plan's parameters and scored on the one scoring path (`LoadedScene.score`), its named trajectories
only: a row's numbers do not depend on what is scored with it, so the output's are those `plan_scene` gives. A
scene that is already a what-if copy keeps its edits: each candidate is added after them. The demo world's renderer
draws only the cameras the model reads during the pass (`STRIP_CAMERAS`; the copies are never shown), so an edit
costs less. A light edit changes no input of the model (it reads the cameras, the LiDAR and the ego status; the demo
world draws no lights and a real log's cameras are not edited), so its plan is the logged one, scored again in the
edited scene (its lights reach PDM-Closed and TLC): the same numbers as planning it again, without the encode and plan.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

from goalflow_core.edits.demo_world import DemoWorldSensors
from goalflow_core.edits.sensitivity import (
    PLANNING_RANGE_M,
    Candidate,
    EditOutcome,
    PlanSummary,
    SensitivityReport,
    candidate_edits,
    edit_outcome,
    failed_outcome,
    plan_summary,
    rank_outcomes,
    score_name,
)
from goalflow_core.edits.types import SetLight
from goalflow_core.errors import GoalflowError
from goalflow_core.metrics.v2.inputs import route_lane_polygons
from goalflow_core.model.features import STRIP_CAMERAS
from goalflow_core.model.types import PlanParams
from goalflow_viz.planned_scene import LoadedScene, PlannedScene, plan_scene

SensitivityProgress = Callable[[int, int], None]  # (edits done, edits in all)


def summary_of(planned: PlannedScene) -> PlanSummary:
    """The output, goal and scores of one plan (`sensitivity.plan_summary`)."""
    scores = planned.scores
    if scores is None:
        return plan_summary(planned.result, None, None)
    return plan_summary(planned.result, scores.scores, scores.named["output"])


def route_connectors(loaded: LoadedScene) -> frozenset[str] | None:
    """The lanes and connectors of the current frame's route roadblocks on the scene's map patch (what v2.2's TLC
    takes as on-route); None without a map."""
    patch = loaded.map_patch
    if patch is None:
        return None
    return frozenset(route_lane_polygons(patch, loaded.scene.current_frame.roadblock_ids))


def pass_sensor_note(loaded: LoadedScene) -> str:
    """How the pass's copies get their sensors: the demo world draws the model's cameras only."""
    editor, note = loaded.sensor_editor()
    if not isinstance(editor, DemoWorldSensors) or editor.cameras is not None:
        return note
    return f"{note.removeprefix('demo world: ')} (only {', '.join(STRIP_CAMERAS)}, the cameras the model reads)"


def plan_edit(loaded: LoadedScene, params: PlanParams, candidate: Candidate, baseline: PlannedScene
              ) -> EditOutcome:
    """One candidate applied after the scene's own edits, planned (a light edit: the logged plan, see the module
    docstring) and scored; an edit that does not fit or cannot be planned is an outcome with its error."""
    start = time.perf_counter()
    try:
        copy = loaded.with_edits(loaded.edits.plus(candidate.edit), cameras=STRIP_CAMERAS)
        if isinstance(candidate.edit, SetLight) and dataclasses.replace(baseline.params,
                                                                        keep_denoise_steps=False) == params:
            copy.__dict__["encoding"] = baseline.encoding  # the model's inputs are the logged ones
            result = baseline.result
        else:
            result = copy.plan(params)
        planned = PlannedScene(copy, result, copy.score(result, with_samples=False))
    except GoalflowError as exc:
        return failed_outcome(candidate, f"{type(exc).__name__}: {exc}", time.perf_counter() - start)
    return edit_outcome(candidate, summary_of(baseline), summary_of(planned), time.perf_counter() - start)


def run_sensitivity(loaded: LoadedScene, params: PlanParams, progress: SensitivityProgress | None = None, *,
                    baseline: PlannedScene | None = None, range_m: float = PLANNING_RANGE_M,
                    candidates: Sequence[Candidate] | None = None) -> SensitivityReport:
    """Plan and score `loaded` (unless `baseline` is its plan already) and each candidate edit of it with `params`,
    and rank the edits. `progress(done, total)` is called before the first edit and after each.

    `range_m`: the planning range agents are tried within (`sensitivity.candidate_edits`); `candidates`: these
    edits instead of the scene's candidates."""
    start = time.perf_counter()
    params = dataclasses.replace(params, keep_denoise_steps=False)  # the copies are never scrubbed
    baseline_seconds = 0.0
    if baseline is None:
        baseline = plan_scene(loaded, params)
        baseline_seconds = time.perf_counter() - start
    reference = summary_of(baseline)
    route = route_connectors(loaded)
    if candidates is None:
        candidates = candidate_edits(loaded.scene, route, reference.output, range_m)
    outcomes = []
    if progress is not None:
        progress(0, len(candidates))
    for i, candidate in enumerate(candidates, 1):
        outcomes.append(plan_edit(loaded, params, candidate, baseline))
        if progress is not None:
            progress(i, len(candidates))
    note = pass_sensor_note(loaded)
    version = loaded.scoring_config.version
    return SensitivityReport(loaded.scene.token, version, score_name(version), reference,
                             tuple(rank_outcomes(outcomes)), time.perf_counter() - start, baseline_seconds,
                             route is not None, note, tuple(loaded.edits.texts()), range_m)
