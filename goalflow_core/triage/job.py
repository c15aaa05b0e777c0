"""A triage job: what to triage, as a picklable value that is also the batch's worker setup.

`TriageJob()` called in a worker (a process of the local pool, a Ray actor, or this process) opens the split,
loads the planner(s) once and returns the per-token function; `goalflow_core.batch` backends run it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from goalflow_core.compute.thread_policy import ThreadPolicy
from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.metrics.pdm import VERSION_V2_2, MetricsConfig
from goalflow_core.triage.causes import PROGRESS_FAILURE_EP
from goalflow_core.triage.planners import PlannerSpec, load_planner, plan_params, run_fingerprint
from goalflow_core.triage.records import TriageRecord
from goalflow_core.triage.scene import PlanCache, PlanVariant, plan_and_triage_scene


@dataclass(frozen=True)
class DataSpec:
    """A split as the data flags give it, resolved (no environment or demo fallback here: the CLI resolves those).

    Attributes:
        data_root: holds navsim_logs/ and sensor_blobs/.
        split: the split name.
        maps_root: the nuPlan maps root, None = <data_root>/maps (or $NUPLAN_MAPS_ROOT).
        filter_yaml: a NAVSIM scene-filter YAML, None = NAVSIM's default windows.
    """

    data_root: Path
    split: str
    maps_root: Path | None = None
    filter_yaml: Path | None = None

    def scene_filter(self) -> SceneFilter:
        return SceneFilter.from_yaml(self.filter_yaml) if self.filter_yaml is not None else SceneFilter()

    def open(self) -> NavsimDataset:
        return NavsimDataset(self.data_root, self.split, self.maps_root, self.scene_filter())


@dataclass(frozen=True)
class TriageJob:
    """Everything a worker needs to triage scenes.

    Attributes:
        data: the split.
        plan: plan A (the checkpoint triaged).
        compare: plan B for an A/B triage (another checkpoint or parameter set), else None.
        metrics: the scoring options (NAVSIM v1.1 defaults): the version causes and ranking speak.
        other_metrics: a both-versions triage: the second scoring (v1.1 beside a v2.2 `metrics`), every scene's
            same plan scored under it too (records' `other_version`); None for one version.
        extended_comfort: v2.2's EC from the previous frame's plan: each scene's predecessor (0.5 s earlier in
            the same log) planned by the same planner and parameters, which roughly doubles the planning cost;
            False (or a v1.x-only triage) leaves EC undefined (NaN, EPDMS / 14).
        progress_threshold: EP below which a scene with nothing else failing is a progress failure.
        torch_threads: intra-op threads a worker plans a scene on when the machine is quiet (None: the CPUs it may
            use; with N local workers on C cores, C // N avoids oversubscription); each scene takes one fewer for
            every core other work keeps busy (`goalflow_core.compute.ThreadPolicy`, as the interactive page).
    """

    data: DataSpec
    plan: PlannerSpec = field(default_factory=PlannerSpec)
    compare: PlannerSpec | None = None
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    progress_threshold: float = PROGRESS_FAILURE_EP
    torch_threads: int | None = None
    other_metrics: MetricsConfig | None = None
    extended_comfort: bool = True

    @property
    def versions(self) -> tuple[str, ...]:
        """The scoring versions of the run: plan A's first."""
        return (self.metrics.version,) + (() if self.other_metrics is None else (self.other_metrics.version,))

    @property
    def uses_previous_frame(self) -> bool:
        """Whether each scene's predecessor is planned too (EC of a v2.2 scoring)."""
        return self.extended_comfort and VERSION_V2_2 in self.versions

    def fingerprint(self) -> str:
        """The run's fingerprint (planners.run_fingerprint); reads the model files."""
        return run_fingerprint(self.plan, self.compare, self.metrics, self.data.scene_filter(),
                               self.progress_threshold, self.other_metrics, self.uses_previous_frame)

    def __call__(self) -> TriageSceneFunction:
        """The worker setup: open the split and load the planner(s) once."""
        dataset = self.data.open()
        plan = _variant(self.plan, load_planner(self.plan))
        compare = None
        if self.compare is not None:
            planner = plan.planner if self.compare.same_model(self.plan) else load_planner(self.compare)
            compare = _variant(self.compare, planner)
        return TriageSceneFunction(dataset, plan, compare, self.metrics, self.progress_threshold,
                                   self.other_metrics, self.uses_previous_frame,
                                   threads=ThreadPolicy(self.torch_threads))


def _variant(spec: PlannerSpec, planner) -> PlanVariant:
    goal_scores = None if spec.goal_scores_dir is None else Path(spec.goal_scores_dir)
    write_to = None if spec.write_goal_scores_dir is None else Path(spec.write_goal_scores_dir)
    return PlanVariant(planner, plan_params(planner, spec), goal_scores, write_to)


@dataclass(frozen=True)
class TriageSceneFunction:
    """token -> TriageRecord, with the split open and the planner(s) loaded (what a worker holds)."""

    dataset: NavsimDataset
    plan: PlanVariant
    compare: PlanVariant | None
    metrics: MetricsConfig
    progress_threshold: float
    other_metrics: MetricsConfig | None = None
    previous_frame: bool = False
    cache: PlanCache = field(default_factory=PlanCache)
    threads: ThreadPolicy = field(default_factory=ThreadPolicy)

    def __call__(self, token: str) -> TriageRecord:
        self.threads.apply()
        scene = self.dataset.load_scene(token)
        return plan_and_triage_scene(scene, self.plan, self.compare, self.metrics,
                                     progress_threshold=self.progress_threshold, other_metrics=self.other_metrics,
                                     scenes=self.dataset if self.previous_frame else None, cache=self.cache)
