"""One re-plan as one value: what every view of a plan draws, built once and handed to each of them.

A `Replan` is made by whoever planned (the interactive worker's handler, `scene`, `record`, a triage's worst-scene
recording) and given, unchanged, to every consumer: the Rerun orchestrator (`goalflow_viz.recording.log_replan`)
and each panel of the Viser page (`on_replan`). Nothing downstream recomputes a score, a label or a colour.

A batch recording (`RecordingKind.BATCH`) has one plan on the `frame` / `timestamp` timelines; an interactive one
(`RecordingKind.INTERACTIVE`) stamps each plan at its `index` on the `replan` timeline as well.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from goalflow_core.compute.thread_policy import ThreadChoice
from goalflow_core.data.types import Scene
from goalflow_core.edits.apply import EditedScene
from goalflow_core.edits.sensitivity import SensitivityReport
from goalflow_core.edits.types import SceneEdits
from goalflow_core.geometry import global_to_local, local_to_global
from goalflow_core.metrics.scoring import PlanScores
from goalflow_core.model.types import GoalSource, PlanParams, PlanResult
from goalflow_viz.planned_scene import PlannedScene, metric_rows, output_metrics, why_failed_line


class RecordingKind(StrEnum):
    """What kind of recording a re-plan is logged into."""

    BATCH = "batch"  # one plan of one scene (`scene --save`, `record`, triage's worst scenes)
    INTERACTIVE = "interactive"  # one of a page's re-plans, each at its own `replan` index


@dataclass(frozen=True)
class Reference:
    """The plan a re-plan is compared with: a pinned re-plan of the page, or plan B of an A/B recording.

    Attributes:
        result: its plan.
        label: how every view names it ("pinned #3", "B: demo sigma=0.2 ...").
        scores: its named trajectories' scores (output, chosen, shadow, human), or None without a map.
        index: the re-plan it was on the page; 0 for a plan made outside the page's re-plans (plan B).
        token: the scene it is a plan of.
        baseline: True (a pinned plan): the comparison is this plan minus the reference; False (plan B of an A/B
            recording, the variant): the reference minus this plan, B − A.
        edits: the what-if edits of the scene it was planned on (empty: the scene as logged); the comparison lists
            how they differ from the re-plan's.
        ego_pose_global: (x, y, heading), global, of the current ego frame its trajectories are in (an edit that
            moves the ego's start moves that frame); None: the re-plan's frame.
    """

    result: PlanResult
    label: str
    scores: PlanScores | None = None
    index: int = 0
    token: str = ""
    baseline: bool = True
    edits: SceneEdits = SceneEdits()
    ego_pose_global: tuple[float, float, float] | None = None

    @property
    def params(self) -> PlanParams:
        return self.result.params

    @property
    def output_row(self) -> dict[str, float] | None:
        """Its output trajectory's {nc, dac, ttc, ep, comfort, pdms}, or None."""
        return output_metrics(self.scores)

    def metric_rows(self) -> dict[str, dict[str, float]]:
        """Its named trajectories' {nc, dac, ttc, ep, comfort, pdms}; empty without scores."""
        return {} if self.scores is None else metric_rows(self.scores.scores, self.scores.named)


@dataclass
class ReplanLatency:
    """Milliseconds per stage of one re-plan, from the widget event on.

    The one mutable part of a `Replan`, and only by appending: each stage adds its own figure as it ends (queue,
    load, plan, selection, metrics, then each view of the page: viser, rerun); `total` is the last view's
    "widget event -> shown". A saved snapshot logs the figures as they are, so it holds what the page showed.

    Attributes:
        submitted_s: `time.perf_counter()` when the widget fired (0: not an interactive re-plan).
        stages_ms: stage name -> milliseconds, in the order the stages ran.
        threads: the intra-op threads it planned on and why (`ThreadPolicy`), None where nobody chose.
    """

    submitted_s: float = 0.0
    stages_ms: dict[str, float] = field(default_factory=dict)
    threads: ThreadChoice | None = None

    def add(self, stage: str, ms: float) -> None:
        self.stages_ms[stage] = self.stages_ms.get(stage, 0.0) + float(ms)

    def since_submitted_ms(self) -> float:
        return (time.perf_counter() - self.submitted_s) * 1e3


@dataclass(frozen=True)
class Replan:
    """One plan of one scene with everything its views show.

    Attributes:
        planned: the scene (sensors, map patch, encoding, planner) and the plan with its scores.
        kind: batch or interactive recording.
        index: the value on the `replan` timeline (1-based, per scene) of an interactive re-plan; 0 in a batch.
        reason: which widget or command asked ("sigma", "start", "pin", "record").
        latency: the stages' milliseconds (interactive only).
        reference: the plan it is compared with, or None.
        label: how the comparison names this plan (default "current #index"; "A: ..." in an A/B recording).
        command_line: what the summary names as the command.
        lidar_colour: how the LiDAR cloud is coloured, "height" or "intensity".
        heading: markdown put above the scene summary (why the recording was made, e.g. a triaged failure).
        properties: extra recording properties: property name -> (field, value) pairs (e.g. "triage").
        sensitivity: `scene --sensitivity`'s pass (goalflow_core.edits.sensitivity): the ranked what-if edits the
            summary lists and the agents' colours in the 3D view (`recording.sensitivity`); None: no pass.
    """

    planned: PlannedScene
    kind: RecordingKind = RecordingKind.BATCH
    index: int = 0
    reason: str = ""
    latency: ReplanLatency = field(default_factory=ReplanLatency)
    reference: Reference | None = None
    label: str = ""
    command_line: str = ""
    lidar_colour: str = "height"
    heading: str = ""
    properties: tuple[tuple[str, tuple[tuple[str, str | int | float | bool], ...]], ...] = ()
    sensitivity: SensitivityReport | None = None

    @property
    def scene(self) -> Scene:
        return self.planned.scene

    @property
    def token(self) -> str:
        """The scene token."""
        return self.planned.scene.token

    @property
    def result(self) -> PlanResult:
        return self.planned.result

    @property
    def params(self) -> PlanParams:
        """The parameters the plan was made with."""
        return self.planned.result.params

    @property
    def scores(self) -> PlanScores | None:
        """The named trajectories' scores (and every sample's in a batch recording), or None without a map."""
        return self.planned.scores

    @property
    def interactive(self) -> bool:
        return self.kind is RecordingKind.INTERACTIVE

    @property
    def edited(self) -> EditedScene | None:
        """The what-if edits of the scene this plan was made on and what they changed; None: the logged scene."""
        return self.planned.loaded.edited

    @property
    def edits(self) -> SceneEdits:
        """The what-if edits of this plan's scene (empty: the scene as logged)."""
        return self.planned.loaded.edits

    @property
    def provisional(self) -> bool:
        """An early stage of a progressive re-plan: its full plan follows at the same index."""
        return self.planned.result.provisional

    @property
    def own_label(self) -> str:
        return self.label or f"current #{self.index}"

    @property
    def output_row(self) -> dict[str, float] | None:
        """The output trajectory's {nc, dac, ttc, ep, comfort, pdms}, or None."""
        return output_metrics(self.planned.scores)

    def metric_rows(self, names: tuple[str, ...] | None = None) -> dict[str, dict[str, float]]:
        """Trajectory name -> {nc, dac, ttc, ep, comfort, pdms} of the named trajectories (only `names`, when
        given, those that exist); empty without scores."""
        scores = self.planned.scores
        if scores is None:
            return {}
        named = scores.named if names is None else {n: scores.named[n] for n in names if n in scores.named}
        return metric_rows(scores.scores, named)

    def why_failed(self) -> str | None:
        """The "why did it fail" line of the output (and of the chosen one when the shadow was output)."""
        scores = self.planned.scores
        return None if scores is None else why_failed_line(scores.scores, scores.named, self.result.used_shadow)

    def comparison(self) -> str:
        """The reference against this plan, as markdown: Δ PDMS, what changed, a metrics table with deltas; empty
        without a reference. A pinned reference is the base (this − it); plan B of an A/B recording is the
        variant (B − A)."""
        reference = self.reference
        if reference is None:
            return ""
        if reference.baseline:
            changes = edit_differences(reference.edits, self.edits) + param_differences(reference.params, self.params)
            return comparison_markdown(reference.label, reference.output_row, self.own_label, self.output_row,
                                       changes)
        changes = edit_differences(self.edits, reference.edits) + param_differences(self.params, reference.params)
        return comparison_markdown(self.own_label, self.output_row, reference.label, reference.output_row, changes)

    def reference_in_view(self) -> PlanResult | None:
        """The reference's plan with its output and chosen trajectories in this plan's current ego frame (an edit
        that moved the ego's start moved that frame); None without a reference."""
        reference = self.reference
        if reference is None:
            return None
        view = np.asarray(self.scene.current_frame.ego.pose_global, dtype=np.float64)
        if reference.ego_pose_global is None or np.allclose(reference.ego_pose_global, view, rtol=0.0, atol=1e-9):
            return reference.result
        origin = np.asarray(reference.ego_pose_global, dtype=np.float64)

        def moved(poses: np.ndarray) -> np.ndarray:
            return global_to_local(local_to_global(poses, origin), view).astype(np.asarray(poses).dtype)

        result = reference.result
        return dataclasses.replace(result, output=moved(result.output), chosen=moved(result.chosen))

    def as_reference(self, label: str) -> Reference:
        """This plan, kept as the reference of later ones (with the edits of its scene and its ego frame)."""
        x, y, heading = (float(v) for v in self.scene.current_frame.ego.pose_global)
        return Reference(self.result, label, self.scores, self.index, self.token, edits=self.edits,
                         ego_pose_global=(x, y, heading))


@dataclass(frozen=True)
class ReplanRecord:
    """What the page's history keeps of a finished re-plan: the plan and its figures, not the scene (a session
    walking many scenes must not keep every scene's sensors alive).

    Attributes:
        index / token / reason / params / result: as on the `Replan`.
        latency_ms: every stage's milliseconds, `total` = widget event -> page updated.
        output_row: the output trajectory's nc, dac, ttc, ep, comfort, pdms, or None without a map.
        threads: the intra-op threads it planned on (None where no policy chose).
    """

    index: int
    token: str
    reason: str
    params: PlanParams
    result: PlanResult
    latency_ms: dict[str, float]
    output_row: dict[str, float] | None = None
    threads: int | None = None

    @staticmethod
    def of(replan: Replan) -> ReplanRecord:
        threads = None if replan.latency.threads is None else replan.latency.threads.threads
        return ReplanRecord(replan.index, replan.token, replan.reason, replan.params, replan.result,
                            dict(replan.latency.stages_ms), replan.output_row, threads)


COMPARED_METRICS: tuple[tuple[str, str], ...] = (
    ("pdms", "PDMS"), ("nc", "NC"), ("dac", "DAC"), ("ttc", "TTC"), ("ep", "EP"), ("comfort", "C"),
)


def edit_differences(base: SceneEdits, other: SceneEdits) -> list[str]:
    """What-if edits `other` has and `base` lacks (each `describe()`d), then those `base` has and `other` lacks
    ("no longer: ..."); empty when both scenes carry the same edits."""
    added = [edit.describe() for edit in other if edit not in base.edits]
    dropped = [f"no longer: {edit.describe()}" for edit in base if edit not in other.edits]
    return added + dropped


def param_differences(base: PlanParams, other: PlanParams) -> list[str]:
    """One "field base -> other" line per PlanParams field that differs (what changed between two plans)."""
    def show(value: object) -> str:
        if isinstance(value, float):
            return f"{value:g}"
        return str(getattr(value, "value", value))

    def effective(params: PlanParams, name: str) -> object:
        # The page always holds an override point; it only steers the plan when the goal source is override.
        if name == "goal_override_xy" and params.goal_source is not GoalSource.OVERRIDE:
            return None
        return getattr(params, name)

    return [f"{f.name} {show(effective(base, f.name))} → {show(effective(other, f.name))}"
            for f in dataclasses.fields(PlanParams) if effective(base, f.name) != effective(other, f.name)]


def comparison_markdown(
    base_label: str, base: Mapping[str, float] | None, other_label: str, other: Mapping[str, float] | None,
    changes: list[str] | None = None,
) -> str:
    """Two plans' output metrics side by side with Δ = other - base, as markdown: a "Δ PDMS" headline, then one
    row per metric (COMPARED_METRICS). `base` / `other`: {nc, dac, ttc, ep, comfort, pdms} of the output
    trajectory, or None (no map). `changes`: the parameter differences to list (`param_differences`)."""
    lines = []
    if base is not None and other is not None:
        score = "epdms" if "epdms" in other else "pdms"  # v2.2 rows name their score EPDMS
        lines.append(f"**Δ {score.upper()} ({other_label} − {base_label}): {other[score] - base[score]:+.3f}**")
    else:
        lines.append("**Δ PDMS: n/a** (no metrics without a map)")
    if changes is not None:
        lines += ["", "changed: " + ("; ".join(changes) if changes else "nothing (same parameters)")]
    lines += ["", f"| metric | {base_label} | {other_label} | Δ |", "|---|---|---|---|"]
    for key, name in COMPARED_METRICS:
        a = None if base is None else base.get(key)
        b = None if other is None else other.get(key)
        delta = "-" if a is None or b is None else f"{b - a:+.3f}"
        lines.append(f"| {name} | {'-' if a is None else f'{a:.3f}'} | {'-' if b is None else f'{b:.3f}'} | "
                     f"{delta} |")
    return "\n".join(lines) + "\n"

