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
Columns: NC, DAC, TTC, C (comfort), EP, PDMS. Every trajectory goes through `metrics.scoring.score_plan`, the one
scoring path of the viewer too: NAVSIM v1.1's PDM score with LQR-simulated states and EP normalised by PDM-Closed's
progress (computed once per scene), unless EvalSettings.metrics names a deviation.
All sampling uses a fixed seed, so a re-run reproduces every figure except the times.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import ScoringContext, build_scoring_context, score_plan
from goalflow_core.model.features import build_model_inputs
from goalflow_core.model.flow.normalization import GOAL_POSE_INDEX, NUM_OUTPUT_POSES
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import GoalSource, PlanParams, PlanResult
from goalflow_core.training.baselines import EgoStatusMLP, constant_velocity_trajectory

METRIC_COLUMNS = ("NC", "DAC", "TTC", "C", "EP", "PDMS")


@dataclass(frozen=True)
class EvalSettings:
    """Attributes:
    samples: M trajectories per plan (paper 128).
    seed: the sampling seed of every plan.
    steps_grid / sigma_grid: Tables 3 and 4.
    metrics: the metrics configuration.
    sigma_smoothness: the start-noise scale of the sample-smoothness line.
    """

    samples: int = 128
    seed: int = 0
    steps_grid: tuple[int, ...] = (1, 5, 10, 20)
    sigma_grid: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    sigma_smoothness: float = 0.1


@dataclass
class MethodScores:
    """Per-scene metric values of one row. `values[column]` is a list over scenes; `times_ms` optional."""

    name: str
    values: dict[str, list[float]] = field(default_factory=lambda: {c: [] for c in METRIC_COLUMNS})
    times_ms: list[float] = field(default_factory=list)

    def add(self, metrics: dict[str, float], time_ms: float | None = None) -> None:
        for column in METRIC_COLUMNS:
            self.values[column].append(metrics[column])
        if time_ms is not None:
            self.times_ms.append(time_ms)

    def mean(self, column: str) -> float:
        return 100.0 * float(np.mean(self.values[column])) if self.values[column] else float("nan")


@dataclass
class EvalReport:
    """Attributes: tables title -> rows; goal_errors_m per scene; tokens evaluated; settings."""

    tables: dict[str, list[MethodScores]]
    goal_errors_m: list[float]
    tokens: list[str]
    settings: EvalSettings
    sample_second_diff_m: list[float] = field(default_factory=list)
    human_second_diff_m: list[float] = field(default_factory=list)

    def row(self, table: str, name: str) -> MethodScores:
        return next(r for r in self.tables[table] if r.name == name)

    def goal_accuracy(self) -> tuple[float, float]:
        """(median, p90) of the goal error in metres."""
        errors = np.asarray(self.goal_errors_m)
        return float(np.median(errors)), float(np.percentile(errors, 90))

    def to_markdown(self) -> str:
        lines = [f"Held-out scenes: {len(self.tokens)}; {self.settings.samples} samples, seed {self.settings.seed}, "
                 f"metrics {self.settings.metrics.version} ({self.settings.metrics.state_mode} states)."]
        for title, rows in self.tables.items():
            timed = any(r.times_ms for r in rows)
            header = ["Method", *METRIC_COLUMNS] + (["time/scene (ms)"] if timed else [])
            lines += ["", f"**{title}**", "", "| " + " | ".join(header) + " |",
                      "|" + "---|" * len(header)]
            for r in rows:
                cells = [r.name, *(f"{r.mean(c):.1f}" for c in METRIC_COLUMNS)]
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


def metric_values(trajectory: np.ndarray, context: ScoringContext) -> dict[str, float]:
    """NC, DAC, TTC, C, EP, PDMS of one (8, 3) trajectory (score_plan: beside PDM-Closed, as NAVSIM scores it)."""
    row = score_plan(context, {"trajectory": trajectory}).row("trajectory")
    return {"NC": float(row["nc"]), "DAC": float(row["dac"]), "TTC": float(row["ttc"]), "C": float(row["comfort"]),
            "EP": float(row["ep"]), "PDMS": float(row["pdms"])}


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
) -> EvalReport:
    """Score every table's rows on `tokens` (scenes need >= 8 future frames and a map)."""
    settings = EvalSettings() if settings is None else settings
    names = table_names()
    rows: dict[str, dict[str, MethodScores]] = {t: {n: MethodScores(n) for n in ns} for t, ns in names.items()}
    t3 = {f"T = {s}": MethodScores(f"T = {s}") for s in settings.steps_grid}
    t4 = {f"σ = {s:g}": MethodScores(f"σ = {s:g}") for s in settings.sigma_grid}
    goal_errors: list[float] = []
    smoothness: list[tuple[float, float]] = []
    plan_defaults = planner.config.plan
    base: PlanParams = replace(plan_defaults, samples=settings.samples, seed=settings.seed,
                               top_k=min(plan_defaults.top_k, len(planner.vocabulary)))
    for i, token in enumerate(tokens):
        scene = dataset.load_scene(token)
        goal_error, samples_sd, human_sd = _evaluate_scene(planner, scene, ego_mlp, settings, base, rows, t3, t4)
        goal_errors.append(goal_error)
        smoothness.append((samples_sd, human_sd))
        if on_progress is not None:
            on_progress(i + 1, len(tokens))
    tables = {t: [r for r in rs.values() if r.values["PDMS"]] for t, rs in rows.items()}
    tables["Table 3: denoising steps"] = list(t3.values())
    tables["Table 4: start-noise scale"] = list(t4.values())
    return EvalReport(tables=tables, goal_errors_m=goal_errors, tokens=list(tokens), settings=settings,
                      sample_second_diff_m=[s for s, _ in smoothness], human_second_diff_m=[h for _, h in smoothness])


def _evaluate_scene(
    planner: GoalFlowPlanner, scene, ego_mlp: EgoStatusMLP | None, settings: EvalSettings, base: PlanParams,
    rows: dict[str, dict[str, MethodScores]], t3: dict[str, MethodScores], t4: dict[str, MethodScores],
) -> tuple[float, float, float]:
    """Add one scene to every row; returns its goal error (m) and the second differences (m) of the samples at
    `settings.sigma_smoothness` and of the human trajectory."""
    context = build_scoring_context(scene, settings.metrics)
    human = scene.future_trajectory(NUM_OUTPUT_POSES).astype(np.float32)
    inputs = build_model_inputs(scene, planner.config.features)
    encoding = planner.encode(inputs, token=scene.token, ground_truth_goal=human[GOAL_POSE_INDEX])

    def score(trajectory: np.ndarray) -> dict[str, float]:
        return metric_values(trajectory, context)

    def plan(**changes: object) -> PlanResult:
        return planner.plan(encoding, replace(base, **changes))

    main = plan()
    t1 = rows["Table 1: main"]
    t1["Constant velocity"].add(score(constant_velocity_trajectory(scene.current_frame.ego.velocity_ego)))
    if ego_mlp is not None:
        t1["Ego-status MLP"].add(score(ego_mlp.predict(inputs.status[0].numpy())))
    t1["GoalFlow"].add(score(main.output))
    t1["GoalFlow (GT goal) †"].add(score(plan(goal_source=GoalSource.GROUND_TRUTH).output))
    t1["Human"].add(score(human))
    t2 = rows["Table 2: components"]
    t2["M0 no goal (mean of samples)"].add(score(plan(goal_source=GoalSource.NONE).output))
    t2["M1 + distance score"].add(score(mean_of_samples(plan(dac_weight=0.0, progress_weight=0.0, shadow=False))))
    t2["M2 + DAC score"].add(score(mean_of_samples(plan(shadow=False))))
    t2["M3 + trajectory scorer & shadow"].add(score(main.output))
    for steps in settings.steps_grid:
        start = time.perf_counter()
        result = plan(steps=steps)
        t3[f"T = {steps}"].add(score(result.output), (time.perf_counter() - start) * 1e3)
    by_sigma = {}
    for sigma in settings.sigma_grid:
        by_sigma[sigma] = plan(sigma=sigma)
        t4[f"σ = {sigma:g}"].add(score(by_sigma[sigma].output))
    smooth_plan = (by_sigma[settings.sigma_smoothness] if settings.sigma_smoothness in by_sigma
                   else plan(sigma=settings.sigma_smoothness))
    goal_error = float(np.linalg.norm(main.goal_xy - human[GOAL_POSE_INDEX, :2]))
    return goal_error, mean_abs_second_difference(smooth_plan.samples), mean_abs_second_difference(human)
