"""One scene in memory and one plan of it: what the batch recording, the interactive page and the scores share.

`LoadedScene` holds a scene, its sensors, its map patch and its encoding (each computed once, on first use) and
plans on request: a slider move re-enters at `plan`, never at the reader. `PlannedScene` is one plan of that scene
with NAVSIM's scores of it (`goalflow_core.metrics.scoring.score_plan`). A `goalflow_viz.replan.Replan` carries it
to the viewers (`goalflow_viz.recording.log_replan`, the Viser page), which draw what it holds and compute nothing
of their own.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Scene
from goalflow_core.edits.apply import EditedScene, SensorEditor, apply_edits
from goalflow_core.edits.demo_world import sensor_editor_for
from goalflow_core.edits.lidar import LoggedSensorEditor
from goalflow_core.edits.types import SceneEdits
from goalflow_core.errors import GoalflowError, InvalidParameter, SceneNotFound
from goalflow_core.metrics.pdm import VERSION_V2_2, MetricsConfig, TrajectoryMetrics
from goalflow_core.metrics.previous_frame import PreviousFrame, ScenesByToken, previous_frame_from
from goalflow_core.metrics.scoring import PlanScores, ScoringContext, build_scoring_context, score_plan
from goalflow_core.model.features import STRIP_CAMERAS
from goalflow_core.model.types import EncodeProgressCallback, PlanParams, PlanResult, SceneEncoding
from goalflow_viz.camera_images import read_display_images
from goalflow_viz.data_source import OpenedDataset
from goalflow_viz.encode_progress import accepts_progress
from goalflow_viz.model_source import LoadedPlanner
from goalflow_viz.warnings_out import warn

TRAJECTORY_METRIC_NAMES: tuple[str, ...] = ("nc", "dac", "ttc", "ep", "comfort", "pdms")
SAMPLE_METRIC_NAMES: tuple[str, ...] = (
    "pdms", "nc", "dac", "ttc", "ep", "comfort", "nc_step", "dac_step", "ttc_step", "comfort_step",
)  # attached to every sample strip; steps index the 41 scored states (0.1 s), -1 = never failed
TRAJECTORY_METRIC_NAMES_V2_2: tuple[str, ...] = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms")
SAMPLE_METRIC_NAMES_V2_2: tuple[str, ...] = (
    "epdms", "nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec",
    "nc_step", "dac_step", "ddc_step", "tlc_step", "ttc_step", "lk_step", "hc_step",
)  # EC is NaN without a previous plan: left out where it is (`metric_rows`, `sample_metrics`)
HUMAN_POSES = 8  # 4 s at 2 Hz, the poses every trajectory is scored on
MAP_RADIUS_M = 64.0  # NAVSIM's BEV plots and GoalFlow's map queries use +-32..64 m around the ego
NO_METRICS_NOTE = "turned off (--no-metrics)"


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


@dataclass
class SceneSensors:
    """The current frame's sensors as stored.

    Attributes:
        jpegs: camera name -> encoded image bytes, JPEG (or PNG) as stored; cameras without a readable file are absent.
        lidar: (N, 6) float32 [x, y, z, intensity, ring, lidar_id] in the ego frame, or None.
        warnings: one line per camera left out (already printed on stderr).
    """

    jpegs: dict[str, bytes]
    lidar: np.ndarray | None
    warnings: tuple[str, ...] = ()


@dataclass
class LoadedScene:
    """One scene and a planner. Encodes once (cached); `plan` re-enters at the planner only.

    Attributes:
        scene: the loaded scene.
        model: the planner and what it is.
        data_description: where the scene came from (data root / split, or the demo world).
        timings_ms: stage -> milliseconds, filled as stages run.
        goal_scores_dir: the release's per-token goal_point_scores (im/, dac/) to use instead of the navi model.
        encode_progress: called as each stage of `encode` starts (`goalflow_viz.encode_progress`), when the
            planner's `encode` takes a progress callback.
        metrics_config: how trajectories are scored (`--metrics-version`, `--interpolated-states`); None: the
            default (`MetricsConfig()`, v1.1). Assigning another config re-scores without re-planning: each
            config's scoring context is built once.
        split: the scene's split (`load_previous_scene`), for v2.2's extended comfort: the scene 0.5 s
            earlier is encoded once and planned with each plan's parameters (`previous_frame`); None: EC is NaN.
        edited: on a what-if copy (`with_edits`): the edits and how its sensors were made; None: the scene as
            logged.
        base: on a what-if copy, the scene as logged (its plan is the what-if's reference).
    """

    scene: Scene
    model: LoadedPlanner
    data_description: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    goal_scores_dir: Path | None = None
    encode_progress: EncodeProgressCallback | None = None
    metrics_config: MetricsConfig | None = None
    split: ScenesByToken | None = None
    edited: EditedScene | None = None
    base: LoadedScene | None = None
    _contexts: dict[MetricsConfig, ScoringContext | None] = field(default_factory=dict, repr=False)
    _last_previous: tuple[PlanParams, PreviousFrame | None] | None = field(default=None, repr=False)
    _sensor_editor: tuple[SensorEditor, str] | None = field(default=None, repr=False)

    @property
    def edits(self) -> SceneEdits:
        """The what-if edits of this copy (empty for the scene as logged)."""
        return SceneEdits() if self.edited is None else self.edited.edits

    def sensor_editor(self) -> tuple[SensorEditor, str]:
        """Who re-makes an edited frame's sensors (the demo world's renderer for a demo log it can recover, else
        LiDAR edits of the logged cloud), and one line saying which; found once per scene."""
        if self.base is not None:
            return self.base.sensor_editor()
        if self._sensor_editor is None:
            start = time.perf_counter()
            data_root, split = getattr(self.split, "data_root", None), getattr(self.split, "split", None)
            if data_root is None or split is None:
                self._sensor_editor = (LoggedSensorEditor(), "cameras not edited, LiDAR edited (no data root)")
            else:
                self._sensor_editor = sensor_editor_for(Path(data_root), str(split), self.scene)
            self.timings_ms["recover_world"] = _ms(start)
        return self._sensor_editor

    def with_edits(self, edits: SceneEdits, cameras: tuple[str, ...] | None = None) -> LoadedScene:
        """A what-if copy: this scene with `edits` applied (EditError, exit 9, when one does not fit), its sensors
        re-made (`sensor_editor`), encoded, planned and scored on its own. The logged scene stays as it is; the
        copy shares its planner and its previous frame (v2.2's EC compares with the logged previous frame's plan).
        The edits always apply to the logged scene: on a copy they replace its own (add to them with
        `copy.edits.plus(edit)`). `cameras`: draw only these cameras again (a copy that is never shown needs only
        the model's); None: every camera that sees a change. No edits: the logged scene itself."""
        base = self.base if self.base is not None else self
        if not edits:
            return base
        if base.goal_scores_dir is not None:
            raise InvalidParameter("what-if edits need the goal model: the release's goal_point_scores files score "
                                   "the logged scene only; drop --goal-scores and pass --navi-checkpoint")
        editor, _ = base.sensor_editor()
        if cameras is not None:
            editor = editor.only_cameras(cameras)
        start = time.perf_counter()
        edited = apply_edits(base.scene, edits, editor)
        copy = LoadedScene(edited.scene, base.model, base.data_description, metrics_config=base.metrics_config,
                           split=base.split, edited=edited, base=base)
        copy.timings_ms["edit"] = _ms(start)
        copy.__dict__["previous_scene"] = base.previous_scene
        if not edited.change.ego_moved:
            copy.__dict__["map_patch"] = base.map_patch
        return copy

    @property
    def scoring_config(self) -> MetricsConfig:
        """The config that scores this scene's trajectories."""
        return self.metrics_config if self.metrics_config is not None else MetricsConfig()

    @cached_property
    def sensors(self) -> SceneSensors:
        start = time.perf_counter()
        frame = self.scene.current_frame
        jpegs, warnings = read_display_images(frame.cameras, required=STRIP_CAMERAS)
        for line in warnings:
            warn(line)
        lidar = frame.lidar.load() if frame.lidar is not None and frame.lidar.has_points else None
        self.timings_ms["sensors"] = _ms(start)
        return SceneSensors(jpegs, lidar, tuple(warnings))

    @cached_property
    def map_patch(self) -> MapPatch | None:
        if self.scene.map is None:
            return None
        start = time.perf_counter()
        frame = self.scene.current_frame
        patch = self.scene.map.query(frame.ego.pose_global, MAP_RADIUS_M, frame.roadblock_ids)
        self.timings_ms["map_query"] = _ms(start)
        return patch

    @cached_property
    def encoding(self) -> SceneEncoding:
        start = time.perf_counter()
        # keep the plain `encode(scene)` protocol for planners that take neither score files nor a progress callback
        extra: dict[str, object] = {}
        if self.goal_scores_dir is not None:
            extra["goal_scores_dir"] = self.goal_scores_dir
        if self.encode_progress is not None and accepts_progress(self.model.planner.encode):
            extra["progress"] = self.encode_progress
        encoding = self.model.planner.encode(self.scene, **extra)
        self.timings_ms["encode"] = _ms(start)
        return encoding

    @cached_property
    def lidar_histogram(self) -> np.ndarray | None:
        """(1, 256, 256) the LiDAR input the model saw (same function and config as `encode`)."""
        from goalflow_core.model.features import lidar_histogram

        if self.sensors.lidar is None:
            return None
        return lidar_histogram(self.sensors.lidar, self.model.planner.config.features)

    def default_params(self, **changes: object) -> PlanParams:
        """The model config's PlanParams with `changes` applied."""
        return self.model.planner.with_defaults(**changes)

    def plan(self, params: PlanParams) -> PlanResult:
        start = time.perf_counter()
        result = self.model.planner.plan(self.encoding, params)
        self.timings_ms["plan"] = _ms(start)
        return result

    @property
    def scoring_context(self) -> ScoringContext | None:
        """NAVSIM's metric cache for this scene under `scoring_config` (PDM-Closed run once per config), or None
        without a map."""
        config = self.scoring_config
        if config in self._contexts:
            return self._contexts[config]
        if self.scene.map is None:
            return None
        start = time.perf_counter()
        self._contexts[config] = build_scoring_context(self.scene, config)
        self.timings_ms["scoring_context"] = _ms(start)
        return self._contexts[config]

    def use_scoring_context(self, context: ScoringContext, select: bool = True) -> None:
        """Score with `context` whenever its config is the scoring config (from now on when `select`): a context
        built from a map patch the scene's own map would not give (`metrics.scoring.scoring_context_from_patches`)."""
        if select:
            self.metrics_config = context.config
        self._contexts[context.config] = context

    @cached_property
    def previous_scene(self) -> LoadedScene | None:
        """The scene 0.5 s earlier in the same log with this scene's planner (its encoding cached), or None."""
        before = None if self.split is None else self.split.load_previous_scene(self.scene.token)
        if before is None:
            return None
        return LoadedScene(before, self.model, self.data_description, goal_scores_dir=self.goal_scores_dir)

    def previous_frame(self, params: PlanParams) -> PreviousFrame | None:
        """v2.2's EC input: the previous scene planned with `params` (None under v1.x or without one); the last
        one is kept, so scoring and drawing one plan plan its previous frame once."""
        if self.scoring_config.version != VERSION_V2_2 or self.previous_scene is None:
            return None
        if self._last_previous is not None and self._last_previous[0] == params:
            return self._last_previous[1]
        start = time.perf_counter()
        before = self.previous_scene
        result = before.model.planner.plan(before.encoding, params)
        frame = previous_frame_from(self.scene, before.scene, plan_trajectories(result, before.scene))
        self.timings_ms["previous_frame"] = _ms(start)
        self._last_previous = (params, frame)
        return frame

    def score(self, result: PlanResult, with_samples: bool = True) -> PlanScores | None:
        """NAVSIM scores (`scoring_config`) of the output, chosen, shadow and human trajectories (and of every
        sample), or None without a map. Each row is scored beside PDM-Closed only, so the numbers do not depend on
        what else is scored with it."""
        context = self.scoring_context
        if context is None:
            return None
        previous = self.previous_frame(result.params)
        start = time.perf_counter()
        scores = score_plan(context, plan_trajectories(result, self.scene),
                            result.samples if with_samples else None, previous_frame=previous)
        self.timings_ms["metrics"] = _ms(start)
        return scores


@dataclass(frozen=True)
class PlannedScene:
    """One plan of a scene and its scores: everything a view draws.

    Attributes:
        loaded: the scene, its sensors, map patch and encoding, and the planner that made the plan.
        result: the plan (its `params` are the parameters it was made with).
        scores: NAVSIM's scores of the named trajectories (and of every sample when `scores.num_samples`), or None.
        scores_note: why there are no scores when that is worth saying ("turned off (--no-metrics)",
            "metrics failed: ..."); None: no map, or nothing to say.
    """

    loaded: LoadedScene
    result: PlanResult
    scores: PlanScores | None = None
    scores_note: str | None = None

    @property
    def scene(self) -> Scene:
        return self.loaded.scene

    @property
    def encoding(self) -> SceneEncoding:
        return self.loaded.encoding

    @property
    def params(self) -> PlanParams:
        return self.result.params


def plan_scene(session: LoadedScene, params: PlanParams, *, with_metrics: bool = True) -> PlannedScene:
    """Plan `session` with `params` and score the plan and every sample.

    A scene whose map cannot be scored (e.g. a map without lanes) is still planned; its `scores_note` says why.
    """
    session.sensors  # noqa: B018 - read first: a camera fault is reported before the encoder runs
    result = session.plan(params)
    if not with_metrics:
        return PlannedScene(session, result, None, NO_METRICS_NOTE if session.map_patch is not None else None)
    try:
        return PlannedScene(session, result, session.score(result))
    except GoalflowError as exc:
        first_line = str(exc).splitlines()[0] if str(exc) else ""
        return PlannedScene(session, result, None, f"metrics failed: {type(exc).__name__}: {first_line}")


def named_scores(session: LoadedScene, result: PlanResult) -> PlanScores | None:
    """The output, chosen, shadow and human rows of `score_plan`, without the samples (a row's numbers are the same
    either way). None without a map, or where the map cannot be scored."""
    try:
        return session.score(result, with_samples=False)
    except GoalflowError:
        return None


def open_loaded_scene(opened: OpenedDataset, token: str | None, model: LoadedPlanner,
                      metrics_config: MetricsConfig | None = None) -> LoadedScene:
    """Load `token` (None: the split's first scene) from an open dataset into a session scored by
    `metrics_config` (None: the default)."""
    dataset = opened.dataset
    if token is None:
        tokens = dataset.tokens()
        if not tokens:
            raise SceneNotFound(f"split {dataset.split!r} at {dataset.data_root} has no scenes; check --data-root")
        token = tokens[0]
    start = time.perf_counter()
    scene = dataset.load_scene(token)
    if not scene.has_map:
        warn(f"scene {token} has no map ({scene.map_missing_reason}); it loads without map layers and metrics")
    session = LoadedScene(scene, model, opened.description, metrics_config=metrics_config, split=dataset)
    session.timings_ms["load_scene"] = _ms(start)
    return session


def plan_trajectories(result: PlanResult, scene: Scene) -> dict[str, np.ndarray]:
    """The named trajectories every view scores: output, chosen, shadow (if any), human (with 4 s of future)."""
    named: dict[str, np.ndarray] = {"output": result.output, "chosen": result.chosen}
    if result.shadow is not None:
        named["shadow"] = result.shadow
    if scene.metadata.num_future_frames >= HUMAN_POSES:
        named["human"] = scene.future_trajectory(HUMAN_POSES).astype(np.float32)  # as NAVSIM's Trajectory holds it
    return named


def trajectory_metric_names(version: str) -> tuple[str, ...]:
    """The rows a named trajectory's metrics hold under `version` (v1.x: TRAJECTORY_METRIC_NAMES)."""
    return TRAJECTORY_METRIC_NAMES_V2_2 if version == VERSION_V2_2 else TRAJECTORY_METRIC_NAMES


def metric_rows(scores: TrajectoryMetrics, named: Mapping[str, int]) -> dict[str, dict[str, float]]:
    """Trajectory name -> {nc, dac, ttc, ep, comfort, pdms} (v2.2: nc, dac, ddc, tlc, ep, ttc, lk, hc, ec,
    epdms; EC only where it is not NaN) of the named rows of a TrajectoryMetrics."""
    names = trajectory_metric_names(scores.version)
    rows = {name: {m: float(getattr(scores, m)[i]) for m in names} for name, i in named.items()}
    return {name: {m: v for m, v in row.items() if not (m == "ec" and math.isnan(v))} for name, row in rows.items()}


def sample_metrics(scores: TrajectoryMetrics, count: int) -> dict[str, np.ndarray]:
    """The first `count` rows' per-sample values every sample strip carries (SAMPLE_METRIC_NAMES; v2.2:
    SAMPLE_METRIC_NAMES_V2_2, EC left out when no sample has one)."""
    names = SAMPLE_METRIC_NAMES_V2_2 if scores.version == VERSION_V2_2 else SAMPLE_METRIC_NAMES
    values = {name: np.asarray(getattr(scores, name)[:count]) for name in names}
    if "ec" in values and np.isnan(values["ec"].astype(np.float64)).all():
        del values["ec"]
    return values


def output_metrics(scores: PlanScores | None) -> dict[str, float] | None:
    """The output trajectory's {nc, dac, ttc, ep, comfort, pdms} (v2.2: `metric_rows`' v2.2 rows), or None."""
    return None if scores is None else metric_rows(scores.scores, {"output": scores.named["output"]})["output"]


def why_failed_line(scores: TrajectoryMetrics, named: Mapping[str, int], used_shadow: bool) -> str:
    """The scene's "why did it fail" line: the output trajectory's first failing sub-metric and its time step
    (and the scorer's chosen trajectory's, when the shadow was output instead)."""
    which = "shadow" if used_shadow else "chosen"
    line = f"Why (output = {which}): {scores.why_failed(named['output'])}"
    if used_shadow and "chosen" in named:
        line += f" | chosen: {scores.why_failed(named['chosen'])}"
    return line
