"""Evaluate GoalFlow on held-out scenes with the per-trajectory PDM metrics; tables shaped like the paper's.

Rows (every number is the mean over scenes x 100, as the paper prints them):
- Table 1 (main): constant velocity; ego-status MLP; GoalFlow (release inference: predicted goal = top-k mean of
  0.1 log softmax(im) + theta log sigmoid(dac) + 0.5 minmax(||g||), trajectory scorer, shadow); GoalFlow with the
  ground-truth goal (dagger); the human trajectory.
- Table 2 (components): M0 no goal token, output = mean of the samples; M1 goal from the distance score only
  (theta = 0, no progress bonus), output = mean of the goal-conditioned samples (the release's use_nearest=False);
  M2 + DAC score (the released goal score, theta 4.5 and the progress bonus), mean of samples; M3 + trajectory
  scorer and shadow trajectory (= GoalFlow).
- Table 3: Euler steps T in {1, 5, 10, 20}, with the median wall time of one `plan` call per scene (CPU, this run).
- Table 4: start-noise scale sigma in {0.05, 0.1, 0.2, 0.3}.
- Goal accuracy: ||selected goal - human 4-s endpoint|| (xy, m), median and 90th percentile.
- Sample smoothness: the mean absolute second difference of the single samples of the main plan (release
  settings, sigma 0.1) next to the human trajectory's (see `mean_abs_second_difference`).
Columns: NC, DAC, TTC, C (comfort), EP, PDMS under v1.x; under NAVSIM v2.2 (EvalSettings.metrics.version)
NC, DAC, DDC, TLC, EP, TTC, LK, HC, EC, EPDMS. Every trajectory goes through `metrics.scoring.score_plan`, the one
scoring path of the viewer too: NAVSIM v1.1's PDM score with LQR-simulated states and EP normalised by PDM-Closed's
progress (computed once per scene), unless EvalSettings.metrics names a deviation or another version. A scene's
rows are scored in one `score_plan` call (rows are independent: each gets the numbers it would get alone).

v2.2's EC compares each row's trajectory with the same row's trajectory of the previous frame (the log's frame
0.5 s earlier, cut as a scene: `OpenSceneDataset.load_previous_scene`, `metrics.previous_frame`), planned by the
same planner with the same parameters, so every plan is made twice (EvalSettings.extended_comfort; where the
predecessor is the scene evaluated just before, its plans are reused). Without a predecessor (a log's first
frames, a time gap) EC is NaN and the EPDMS divides by 14, as NAVSIM does; the means skip NaN, and the report
says in how many scenes EC was defined.
All sampling uses a fixed seed, so a re-run reproduces every figure except the times.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import Scene
from goalflow_core.metrics.pdm import VERSION_V2_2, MetricsConfig
from goalflow_core.metrics.previous_frame import OUTPUT, previous_frame_of
from goalflow_core.metrics.scoring import ScoringContext, build_scoring_context, score_plan
from goalflow_core.model.features import build_model_inputs
from goalflow_core.model.flow.normalization import GOAL_POSE_INDEX, NUM_OUTPUT_POSES
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import GoalSource, PlanParams, PlanResult
from goalflow_core.training.baselines import EgoStatusMLP, constant_velocity_trajectory

METRIC_COLUMNS = ("NC", "DAC", "TTC", "C", "EP", "PDMS")  # v1.x
V22_METRIC_COLUMNS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC", "EPDMS")  # NAVSIM v2.2
_V1_KEYS = {"NC": "nc", "DAC": "dac", "TTC": "ttc", "C": "comfort", "EP": "ep", "PDMS": "pdms"}
_V22_KEYS = {"NC": "nc", "DAC": "dac", "DDC": "ddc", "TLC": "tlc", "EP": "ep", "TTC": "ttc", "LK": "lk", "HC": "hc",
             "EC": "ec", "EPDMS": "epdms"}
PLAN_CACHE_SCENES = 4


def metric_columns(version: str) -> tuple[str, ...]:
    """The table columns of a metrics version (the last one is the final score: PDMS or EPDMS)."""
    return V22_METRIC_COLUMNS if version == VERSION_V2_2 else METRIC_COLUMNS


@dataclass(frozen=True)
class EvalSettings:
    """Attributes:
    samples: M trajectories per plan (paper 128).
    seed: the sampling seed of every plan.
    steps_grid / sigma_grid: Tables 3 and 4.
    metrics: the metrics configuration (its version picks the columns).
    sigma_smoothness: the start-noise scale of the sample-smoothness line.
    extended_comfort: v2.2: score EC against the previous frame's plans (each scene with a predecessor in the
        split is planned twice); False leaves EC NaN.
    """

    samples: int = 128
    seed: int = 0
    steps_grid: tuple[int, ...] = (1, 5, 10, 20)
    sigma_grid: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    sigma_smoothness: float = 0.1
    extended_comfort: bool = True

    @property
    def columns(self) -> tuple[str, ...]:
        return metric_columns(self.metrics.version)


@dataclass
class MethodScores:
    """Per-scene metric values of one row. `values[column]` is a list over scenes (NaN where undefined: v2.2's EC
    without a previous frame); `times_ms` optional. The columns are `values`' keys (METRIC_COLUMNS by default)."""

    name: str
    values: dict[str, list[float]] = field(default_factory=lambda: {c: [] for c in METRIC_COLUMNS})
    times_ms: list[float] = field(default_factory=list)

    @staticmethod
    def of(name: str, columns: Sequence[str]) -> MethodScores:
        return MethodScores(name, {c: [] for c in columns})

    def add(self, metrics: Mapping[str, float], time_ms: float | None = None) -> None:
        for column in self.values:
            self.values[column].append(metrics[column])
        if time_ms is not None:
            self.times_ms.append(time_ms)

    def mean(self, column: str) -> float:
        """The mean over the scenes where the value is defined, x 100 (NaN when it is nowhere)."""
        values = np.asarray(self.values[column], dtype=np.float64)
        values = values[~np.isnan(values)]
        return 100.0 * float(values.mean()) if len(values) else float("nan")


@dataclass
class EvalReport:
    """Attributes: tables title -> rows; goal_errors_m per scene; tokens evaluated; settings."""

    tables: dict[str, list[MethodScores]]
    goal_errors_m: list[float]
    tokens: list[str]
    settings: EvalSettings
    sample_second_diff_m: list[float] = field(default_factory=list)
    human_second_diff_m: list[float] = field(default_factory=list)
    previous_tokens: list[str] = field(default_factory=list)  # per scene: the predecessor EC used, "" if none

    def row(self, table: str, name: str) -> MethodScores:
        return next(r for r in self.tables[table] if r.name == name)

    def goal_accuracy(self) -> tuple[float, float]:
        """(median, p90) of the goal error in metres."""
        errors = np.asarray(self.goal_errors_m)
        return float(np.median(errors)), float(np.percentile(errors, 90))

    def to_markdown(self) -> str:
        version = self.settings.metrics.version
        columns = self.settings.columns
        score = "NAVSIM v2.2 EPDMS" if version == VERSION_V2_2 else f"NAVSIM {version} PDMS"
        lines = [f"Held-out scenes: {len(self.tokens)}; {self.settings.samples} samples, seed {self.settings.seed}, "
                 f"metrics {version} ({score}, {self.settings.metrics.state_mode} states)."]
        if version == VERSION_V2_2:
            paired = sum(bool(t) for t in self.previous_tokens)
            how = "against the previous frame's plans (same planner and parameters)" \
                if self.settings.extended_comfort else "off"
            lines += ["", f"EC {how}: defined in {paired} of {len(self.tokens)} scenes (those with a frame 0.5 s "
                          "earlier in their log); elsewhere EC is n/a and the EPDMS divides by 14. Means skip n/a."]
        for title, rows in self.tables.items():
            timed = any(r.times_ms for r in rows)
            header = ["Method", *columns] + (["time/scene (ms)"] if timed else [])
            lines += ["", f"**{title}** ({version})", "", "| " + " | ".join(header) + " |",
                      "|" + "---|" * len(header)]
            for r in rows:
                cells = [r.name, *(_cell(r.mean(c)) for c in columns)]
                if timed:
                    cells.append(f"{np.median(r.times_ms):.0f}" if r.times_ms else "")
                lines.append("| " + " | ".join(cells) + " |")
        median, p90 = self.goal_accuracy()
        lines += ["", f"**Goal accuracy** (selected goal vs human 4-s endpoint): median {median:.2f} m, "
                      f"p90 {p90:.2f} m"]
        if self.sample_second_diff_m:
            samples, human = np.mean(self.sample_second_diff_m), np.mean(self.human_second_diff_m)
            lines += ["", f"**Sample smoothness** (mean absolute second difference of the xy poses, origin "
                          f"included, σ = {self.settings.sigma_smoothness:g}): single samples {samples:.3f} m, "
                          f"human {human:.3f} m"]
        return "\n".join(lines)


def mean_abs_second_difference(poses: np.ndarray) -> float:
    """Mean over trajectories and poses of ||p[k+1] - 2 p[k] + p[k-1]|| (m) for (..., P, 3) ego-frame poses at
    0.5 s, with the origin (the current rear axle) prepended as p[0]: how much a trajectory zig-zags."""
    xy = np.asarray(poses, dtype=np.float64)[..., :2]
    path = np.concatenate((np.zeros_like(xy[..., :1, :]), xy), axis=-2)
    second = path[..., 2:, :] - 2.0 * path[..., 1:-1, :] + path[..., :-2, :]
    return float(np.linalg.norm(second, axis=-1).mean())


def _cell(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{value:.1f}"


def columns_of_row(row: Mapping[str, float | int | str], version: str) -> dict[str, float]:
    """A `TrajectoryMetrics.row` as the table columns of `version`."""
    keys = _V22_KEYS if version == VERSION_V2_2 else _V1_KEYS
    return {column: float(row[key]) for column, key in keys.items()}


def metric_values(trajectory: np.ndarray, context: ScoringContext) -> dict[str, float]:
    """The table columns of one (8, 3) trajectory (score_plan: beside PDM-Closed, as NAVSIM scores it): NC, DAC,
    TTC, C, EP, PDMS (v1.x) or NC ... EPDMS (v2.2, EC NaN: no previous frame)."""
    row = score_plan(context, {"trajectory": trajectory}).row("trajectory")
    return columns_of_row(row, context.config.version)


def mean_of_samples(result: PlanResult) -> np.ndarray:
    """(8, 3) mean over the samples (the output without the trajectory scorer)."""
    return result.samples.mean(0)


def table_names() -> dict[str, list[str]]:
    return {
        "Table 1: main": ["Constant velocity", "Ego-status MLP", "GoalFlow", "GoalFlow (GT goal) †", "Human"],
        "Table 2: components": ["M0 no goal (mean of samples)", "M1 + distance score", "M2 + DAC score",
                                "M3 + trajectory scorer & shadow"],
    }


def evaluate_planner(
    planner: GoalFlowPlanner,
    dataset: NavsimDataset,
    tokens: Sequence[str],
    ego_mlp: EgoStatusMLP | None = None,
    settings: EvalSettings | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    cache: SceneTrajectoryCache | None = None,
) -> EvalReport:
    """Score every table's rows on `tokens` (scenes need >= 8 future frames and a map). `cache`: the trajectories
    of scenes evaluated before (a v2.2 EC's previous frame is usually among them); a new one when None."""
    settings = EvalSettings() if settings is None else settings
    cache = SceneTrajectoryCache() if cache is None else cache
    names = table_names()
    columns = settings.columns
    rows: dict[str, dict[str, MethodScores]] = {t: {n: MethodScores.of(n, columns) for n in ns}
                                                for t, ns in names.items()}
    t3 = {f"T = {s}": MethodScores.of(f"T = {s}", columns) for s in settings.steps_grid}
    t4 = {f"σ = {s:g}": MethodScores.of(f"σ = {s:g}", columns) for s in settings.sigma_grid}
    rows["Table 3: denoising steps"], rows["Table 4: start-noise scale"] = t3, t4
    goal_errors: list[float] = []
    smoothness: list[tuple[float, float]] = []
    previous_tokens: list[str] = []
    plan_defaults = planner.config.plan
    base: PlanParams = replace(plan_defaults, samples=settings.samples, seed=settings.seed,
                               top_k=min(plan_defaults.top_k, len(planner.vocabulary)))
    for i, token in enumerate(tokens):
        scene = dataset.load_scene(token)
        evaluated = _evaluate_scene(planner, scene, ego_mlp, settings, base, rows, dataset, cache)
        goal_errors.append(evaluated.goal_error_m)
        smoothness.append((evaluated.samples_second_diff_m, evaluated.human_second_diff_m))
        previous_tokens.append(evaluated.previous_token)
        if on_progress is not None:
            on_progress(i + 1, len(tokens))
    tables = {t: [r for r in rows[t].values() if r.values[columns[-1]]] for t in names}
    tables["Table 3: denoising steps"] = list(t3.values())
    tables["Table 4: start-noise scale"] = list(t4.values())
    return EvalReport(tables=tables, goal_errors_m=goal_errors, tokens=list(tokens), settings=settings,
                      sample_second_diff_m=[s for s, _ in smoothness], human_second_diff_m=[h for _, h in smoothness],
                      previous_tokens=previous_tokens)


@dataclass
class SceneTrajectoryCache:
    """The row trajectories of the last scenes evaluated (token -> SceneTrajectories), so a v2.2 EC's previous
    frame, usually the scene evaluated just before, is not planned again (same planner, parameters and seed)."""

    size: int = PLAN_CACHE_SCENES
    _scenes: OrderedDict[str, SceneTrajectories] = field(default_factory=OrderedDict)

    def get(self, token: str) -> SceneTrajectories | None:
        return self._scenes.get(token)

    def put(self, token: str, trajectories: SceneTrajectories) -> None:
        self._scenes[token] = trajectories
        self._scenes.move_to_end(token)
        while len(self._scenes) > self.size:
            self._scenes.popitem(last=False)


@dataclass(frozen=True)
class SceneTrajectories:
    """One scene's trajectory of every row and what the extra lines need.

    Attributes:
        rows: (table, row name) -> (8, 3) ego-frame trajectory.
        times_ms: (table, row name) -> the plan's wall time (Table 3's rows).
        output: the main plan's output (GoalFlow's row), the previous frame's "output" for EC.
        goal_error_m, samples_second_diff_m, human_second_diff_m: the goal accuracy and smoothness lines' values.
    """

    rows: dict[tuple[str, str], np.ndarray]
    times_ms: dict[tuple[str, str], float]
    output: np.ndarray
    goal_error_m: float
    samples_second_diff_m: float
    human_second_diff_m: float

    def named(self) -> dict[str, np.ndarray]:
        """The rows as score_plan's named trajectories ("table / row"), the previous frame's with "output" too."""
        return {row_key(*key): poses for key, poses in self.rows.items()}


@dataclass(frozen=True)
class EvaluatedScene:
    goal_error_m: float
    samples_second_diff_m: float
    human_second_diff_m: float
    previous_token: str


def row_key(table: str, name: str) -> str:
    return f"{table} / {name}"


def scene_trajectories(planner: GoalFlowPlanner, scene: Scene, ego_mlp: EgoStatusMLP | None, settings: EvalSettings,
                       base: PlanParams) -> SceneTrajectories:
    """Plan every row of one scene (no scoring)."""
    human = scene.future_trajectory(NUM_OUTPUT_POSES).astype(np.float32)
    inputs = build_model_inputs(scene, planner.config.features)
    encoding = planner.encode(inputs, token=scene.token, ground_truth_goal=human[GOAL_POSE_INDEX])

    def plan(**changes: object) -> PlanResult:
        return planner.plan(encoding, replace(base, **changes))

    main = plan()
    t1, t2, t3, t4 = "Table 1: main", "Table 2: components", "Table 3: denoising steps", "Table 4: start-noise scale"
    rows: dict[tuple[str, str], np.ndarray] = {
        (t1, "Constant velocity"): constant_velocity_trajectory(scene.current_frame.ego.velocity_ego)}
    if ego_mlp is not None:
        rows[(t1, "Ego-status MLP")] = ego_mlp.predict(inputs.status[0].numpy())
    rows[(t1, "GoalFlow")] = main.output
    rows[(t1, "GoalFlow (GT goal) †")] = plan(goal_source=GoalSource.GROUND_TRUTH).output
    rows[(t1, "Human")] = human
    rows[(t2, "M0 no goal (mean of samples)")] = plan(goal_source=GoalSource.NONE).output
    rows[(t2, "M1 + distance score")] = mean_of_samples(plan(dac_weight=0.0, progress_weight=0.0, shadow=False))
    rows[(t2, "M2 + DAC score")] = mean_of_samples(plan(shadow=False))
    rows[(t2, "M3 + trajectory scorer & shadow")] = main.output
    times: dict[tuple[str, str], float] = {}
    for steps in settings.steps_grid:
        start = time.perf_counter()
        result = plan(steps=steps)
        times[(t3, f"T = {steps}")] = (time.perf_counter() - start) * 1e3
        rows[(t3, f"T = {steps}")] = result.output
    by_sigma = {}
    for sigma in settings.sigma_grid:
        by_sigma[sigma] = plan(sigma=sigma)
        rows[(t4, f"σ = {sigma:g}")] = by_sigma[sigma].output
    smooth_plan = (by_sigma[settings.sigma_smoothness] if settings.sigma_smoothness in by_sigma
                   else plan(sigma=settings.sigma_smoothness))
    goal_error = float(np.linalg.norm(main.goal_xy - human[GOAL_POSE_INDEX, :2]))
    return SceneTrajectories(rows, times, main.output, goal_error, mean_abs_second_difference(smooth_plan.samples),
                             mean_abs_second_difference(human))


def _evaluate_scene(
    planner: GoalFlowPlanner, scene: Scene, ego_mlp: EgoStatusMLP | None, settings: EvalSettings, base: PlanParams,
    rows: dict[str, dict[str, MethodScores]], dataset: NavsimDataset, cache: SceneTrajectoryCache,
) -> EvaluatedScene:
    """Add one scene to every row (one score_plan call; v2.2 with EC: the previous frame's rows planned too)."""
    context = build_scoring_context(scene, settings.metrics)
    planned = scene_trajectories(planner, scene, ego_mlp, settings, base)
    cache.put(scene.token, planned)
    previous = None
    if settings.metrics.version == VERSION_V2_2 and settings.extended_comfort:
        def plan_before(before: Scene) -> dict[str, np.ndarray]:
            earlier = cache.get(before.token)
            if earlier is None:
                earlier = scene_trajectories(planner, before, ego_mlp, settings, base)
                cache.put(before.token, earlier)
            return {**earlier.named(), OUTPUT: earlier.output}

        previous = previous_frame_of(dataset, scene, plan_before)
    scores = score_plan(context, planned.named(), previous_frame=previous)
    version = settings.metrics.version
    for (table, name), _ in planned.rows.items():
        rows[table][name].add(columns_of_row(scores.row(row_key(table, name)), version),
                              planned.times_ms.get((table, name)))
    return EvaluatedScene(planned.goal_error_m, planned.samples_second_diff_m, planned.human_second_diff_m,
                          "" if previous is None else previous.token)
