"""`eval` on a batch backend: each worker evaluates single scenes (`evaluate_planner` over one token) and the driver
joins the per-scene reports into the report one process would have made.

Every row of an EvalReport holds one value per scene (`MethodScores.values[column]` lists, the goal errors and the
other per-scene lists), so joining the scene reports in token order gives the same lists, and so the same means,
as one call over every token. v2.2's EC plans each scene's predecessor with the worker's own planner (a worker keeps
the trajectories of the scenes it evaluated last, so a contiguous chunk plans each frame once).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from goalflow_core.compute.thread_policy import ThreadPolicy
from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.training.evaluate import (
    EvalReport,
    EvalSettings,
    MethodScores,
    SceneTrajectoryCache,
    evaluate_planner,
)


@dataclass(frozen=True)
class EvalJob:
    """What a worker needs to evaluate scenes; picklable, and the batch's worker setup.

    Attributes:
        checkpoint: one of our checkpoint files.
        data_root / split / maps_root: the held-out split.
        ego_mlp: the ego-status MLP file, or None (its row is left out).
        settings: the evaluation settings.
        torch_threads: intra-op threads per worker on a quiet machine (None: the CPUs it may use); each scene
            takes one fewer for every core other work keeps busy (`goalflow_core.compute.ThreadPolicy`).
    """

    checkpoint: Path
    data_root: Path
    split: str
    maps_root: Path | None = None
    ego_mlp: Path | None = None
    settings: EvalSettings = field(default_factory=EvalSettings)
    torch_threads: int | None = None

    def __call__(self) -> EvalSceneFunction:
        from goalflow_core.model.planner import GoalFlowPlanner
        from goalflow_core.training.train import load_ego_mlp

        dataset = NavsimDataset(self.data_root, self.split, self.maps_root, SceneFilter())
        mlp = None if self.ego_mlp is None else load_ego_mlp(self.ego_mlp)
        return EvalSceneFunction(GoalFlowPlanner.from_checkpoint(self.checkpoint), dataset, mlp, self.settings,
                                 threads=ThreadPolicy(self.torch_threads))


@dataclass(frozen=True)
class EvalSceneFunction:
    """token -> the EvalReport of that one scene (what a worker holds: the planner, the split, the MLP)."""

    planner: object
    dataset: NavsimDataset
    ego_mlp: object
    settings: EvalSettings
    cache: SceneTrajectoryCache = field(default_factory=SceneTrajectoryCache)
    threads: ThreadPolicy = field(default_factory=ThreadPolicy)

    def __call__(self, token: str) -> EvalReport:
        self.threads.apply()
        return evaluate_planner(self.planner, self.dataset, [token], self.ego_mlp, self.settings, cache=self.cache)


def join_reports(reports: Sequence[EvalReport]) -> EvalReport:
    """One report from per-scene reports (in the order given): every per-scene list concatenated, row by row."""
    if not reports:
        raise ValueError("no scene reports to join")
    first = reports[0]
    tables: dict[str, list[MethodScores]] = {}
    for title, rows in first.tables.items():
        joined = []
        for i, row in enumerate(rows):
            parts = [report.tables[title][i] for report in reports]
            joined.append(MethodScores(row.name, {c: [v for p in parts for v in p.values[c]] for c in row.values},
                                       [t for p in parts for t in p.times_ms]))
        tables[title] = joined
    lists = {f.name: [v for report in reports for v in getattr(report, f.name)]
             for f in dataclasses.fields(EvalReport) if isinstance(getattr(first, f.name), list)}
    return dataclasses.replace(first, tables=tables, **lists)
