"""One scene in memory: load it once, encode it once, plan on request, score when metrics exist, hand off to the logger.

`load_planner` turns `--checkpoint` / `--navi-checkpoint` / `--vocabulary` into a `LoadedPlanner` (a demo
checkpoint when one ships, else a randomly initialised demo model that says so loudly). `SceneSession` holds the
scene, its sensors, its map patch and its encoding, and `log_scene` streams everything to a Rerun recording.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import rerun as rr
import torch

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Scene
from goalflow_core.errors import CheckpointMismatch, GoalflowError, MissingFileError
from goalflow_core.metrics.pdm import TrajectoryMetrics
from goalflow_core.metrics.scoring import PlanScores, ScoringContext, build_scoring_context, score_plan
from goalflow_core.model.features import STRIP_CAMERAS
from goalflow_core.model.plan_limits import check_goal_xy, check_value
from goalflow_core.model.types import GoalSource, PlanParams, PlanResult, SceneEncoding
from goalflow_viz.camera_images import read_display_images
from goalflow_viz.recording import blueprint, streams
from goalflow_viz.warnings_out import warn

DEMO_CHECKPOINT = "demo"
TRAJECTORY_METRIC_NAMES: tuple[str, ...] = ("nc", "dac", "ttc", "ep", "comfort", "pdms")
SAMPLE_METRIC_NAMES: tuple[str, ...] = (
    "pdms", "nc", "dac", "ttc", "ep", "comfort", "nc_step", "dac_step", "ttc_step", "comfort_step",
)  # attached to every sample strip; steps index the 41 scored states (0.1 s), -1 = never failed
HUMAN_POSES = 8  # 4 s at 2 Hz, the poses every trajectory is scored on
MAP_RADIUS_M = 64.0  # NAVSIM's BEV plots and GoalFlow's map queries use +-32..64 m around the ego
RANDOM_WEIGHTS_WARNING = (
    "RANDOM WEIGHTS: no demo checkpoint is installed yet, so a randomly initialised demo-size GoalFlow is running. "
    "Goals, BEV predictions and trajectories below are noise, not a trained model's behaviour."
)


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


@dataclass(frozen=True)
class LoadedPlanner:
    """A planner and what it is.

    Attributes:
        planner: `goalflow_core.model.planner.GoalFlowPlanner`.
        checkpoint: what `--checkpoint` resolved to (a path, or "demo (random weights)").
        config_name: the model config's name ("demo", "official", ...).
        random_weights: True when no trained weights were loaded (the loud warning case).
        load_ms: time to build or load the models.
    """

    planner: object
    checkpoint: str
    config_name: str
    random_weights: bool
    load_ms: float


def demo_checkpoint_path() -> Path | None:
    """The shipped demo checkpoint, or None until the training issue ships one."""
    from goalflow_core.model import checkpoint as checkpoint_module

    for name in ("demo_checkpoint_path", "DEMO_CHECKPOINT_PATH"):
        found = getattr(checkpoint_module, name, None)
        path = found() if callable(found) else found
        if path is not None and Path(path).is_file():
            return Path(path)
    assets = Path(checkpoint_module.__file__).resolve().parents[1] / "assets"
    if not assets.is_dir():
        return None
    candidates = sorted(p for p in assets.glob("*demo*") if p.suffix in (".pt", ".ckpt", ".pth"))
    return candidates[0] if candidates else None


def random_demo_planner(seed: int = 0) -> object:
    """A demo-config planner with seeded random weights and a synthetic vocabulary (no global RNG side effects)."""
    from goalflow_core.model.config import GoalFlowConfig
    from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
    from goalflow_core.model.planner import GoalFlowPlanner
    from goalflow_core.model.vocabulary import synthetic_vocabulary

    config = GoalFlowConfig.demo()
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size, seed=seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        traj = GoalFlowTrajModel(config).eval()
        navi = GoalFlowNaviModel(config, vocabulary).eval()
    return GoalFlowPlanner(config, traj, vocabulary, navi)


def load_planner(
    checkpoint: str | Path = DEMO_CHECKPOINT, navi_checkpoint: Path | None = None, vocabulary: Path | None = None,
    trust_pickle: bool = False,
) -> LoadedPlanner:
    """Resolve `--checkpoint`: "demo" (shipped demo checkpoint, else random demo weights), one of our checkpoint
    files, or the official Lightning traj checkpoint (with `--vocabulary` and optionally `--navi-checkpoint`).

    `trust_pickle` lets official Lightning files carry pickled objects (only for files from a trusted source).
    """
    from goalflow_core.model.planner import GoalFlowPlanner

    start = time.perf_counter()
    if str(checkpoint) == DEMO_CHECKPOINT:
        path = demo_checkpoint_path()
        if path is None:
            planner = random_demo_planner()
            return LoadedPlanner(planner, "demo (random weights)", planner.config.name, True, _ms(start))
        planner = GoalFlowPlanner.from_checkpoint(path)
        return LoadedPlanner(planner, str(path), planner.config.name, False, _ms(start))
    path = Path(checkpoint)
    if not path.is_file():
        raise MissingFileError(f"checkpoint {path} does not exist; pass --checkpoint demo or a checkpoint file")
    for extra, flag in ((navi_checkpoint, "--navi-checkpoint"), (vocabulary, "--vocabulary")):
        if extra is not None and not Path(extra).is_file():
            raise MissingFileError(f"{flag} {extra} does not exist")
    if vocabulary is not None or navi_checkpoint is not None:
        if vocabulary is None:
            raise CheckpointMismatch("official checkpoints need the goal vocabulary: pass --vocabulary FILE.npy")
        from goalflow_core.model.checkpoint import load_official_models

        loaded = load_official_models(path, vocabulary, navi_checkpoint, trust_pickle=trust_pickle)
        planner = GoalFlowPlanner(loaded.config, loaded.traj_model, loaded.vocabulary, loaded.navi_model)
    else:
        planner = GoalFlowPlanner.from_checkpoint(path)
    return LoadedPlanner(planner, str(path), planner.config.name, False, _ms(start))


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
class SceneSession:
    """One scene and a planner. Encodes once (cached); `plan` re-enters at the planner only.

    Attributes:
        scene: the loaded scene.
        model: the planner and what it is.
        data_description: where the scene came from (data root / split, or the demo world).
        timings_ms: stage -> milliseconds, filled as stages run.
    """

    scene: Scene
    model: LoadedPlanner
    data_description: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    goal_scores_dir: Path | None = None  # the release's per-token goal_point_scores (im/, dac/) instead of navi

    @cached_property
    def sensors(self) -> SceneSensors:
        start = time.perf_counter()
        frame = self.scene.current_frame
        jpegs, warnings = read_display_images(frame.cameras, required=STRIP_CAMERAS)
        for line in warnings:
            warn(line)
        lidar = frame.lidar.load() if frame.lidar is not None and frame.lidar.path is not None else None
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
        if self.goal_scores_dir is None:  # keep the plain `encode(scene)` protocol for planners without score files
            encoding = self.model.planner.encode(self.scene)
        else:
            encoding = self.model.planner.encode(self.scene, goal_scores_dir=self.goal_scores_dir)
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

    @cached_property
    def scoring_context(self) -> ScoringContext | None:
        """NAVSIM's metric cache for this scene (PDM-Closed run once), or None without a map."""
        if self.scene.map is None:
            return None
        start = time.perf_counter()
        context = build_scoring_context(self.scene)
        self.timings_ms["scoring_context"] = _ms(start)
        return context

    def metrics(self, result: PlanResult, with_samples: bool = True) -> PlanScores | None:
        """NAVSIM v1.1 scores of the output, chosen, shadow and human trajectories (and of every sample), or None
        without a map. Each row is scored beside PDM-Closed only, so the numbers do not depend on what else is
        scored with it."""
        context = self.scoring_context
        if context is None:
            return None
        start = time.perf_counter()
        scores = score_plan(context, plan_trajectories(result, self.scene),
                            result.samples if with_samples else None)
        self.timings_ms["metrics"] = _ms(start)
        return scores


def plan_trajectories(result: PlanResult, scene: Scene) -> dict[str, np.ndarray]:
    """The named trajectories every view scores: output, chosen, shadow (if any), human (with 4 s of future)."""
    named: dict[str, np.ndarray] = {"output": result.output, "chosen": result.chosen}
    if result.shadow is not None:
        named["shadow"] = result.shadow
    if scene.metadata.num_future_frames >= HUMAN_POSES:
        named["human"] = scene.future_trajectory(HUMAN_POSES).astype(np.float32)  # as NAVSIM's Trajectory holds it
    return named


def metric_rows(scores: TrajectoryMetrics, named: Mapping[str, int]) -> dict[str, dict[str, float]]:
    """Trajectory name -> {nc, dac, ttc, ep, comfort, pdms} of the named rows of a TrajectoryMetrics."""
    return {name: {m: float(getattr(scores, m)[i]) for m in TRAJECTORY_METRIC_NAMES} for name, i in named.items()}


def why_failed_line(scores: TrajectoryMetrics, named: Mapping[str, int], used_shadow: bool) -> str:
    """The scene's "why did it fail" line: the output trajectory's first failing sub-metric and its time step
    (and the scorer's chosen trajectory's, when the shadow was output instead)."""
    which = "shadow" if used_shadow else "chosen"
    line = f"Why (output = {which}): {scores.why_failed(named['output'])}"
    if used_shadow and "chosen" in named:
        line += f" | chosen: {scores.why_failed(named['chosen'])}"
    return line


def _metrics_markdown(metrics: PlanScores | None, failure: str | None = None,
                      used_shadow: bool = False) -> list[str]:
    if metrics is None:
        why = failure or "the scene has no map"
        return [f"*Metrics: not available for this scene ({why}).*"]
    scores = metrics.scores
    lines = [f"| trajectory | NC | DAC | TTC | EP | C | PDMS {scores.version} |", "|---|---|---|---|---|---|---|"]
    for name, i in metrics.named.items():
        lines.append(f"| {name} | {scores.nc[i]:g} | {scores.dac[i]:g} | {scores.ttc[i]:g} | {scores.ep[i]:.3f} | "
                     f"{scores.comfort[i]:g} | {scores.pdms[i]:.3f} |")
    lines += ["", f"**{why_failed_line(scores, metrics.named, used_shadow)}**", "",
              f"States: {scores.state_mode}; EP: {scores.ep_reference}; centerline: {scores.centerline}.", ""]
    if metrics.num_samples:
        outcomes, counts = np.unique(scores.outcome[: metrics.num_samples], return_counts=True)
        lines.append("Samples by outcome: " + ", ".join(f"{o} {c}" for o, c in zip(outcomes, counts, strict=True)))
    return lines


def summary_markdown(
    session: SceneSession, result: PlanResult, command_line: str, metrics: PlanScores | None,
    metrics_failure: str | None = None,
) -> str:
    """The recording's summary: scene and log, command and speed, checkpoint and config, parameters, goal source,
    timings per stage and metrics."""
    scene, meta, frame = session.scene, session.scene.metadata, session.scene.current_frame
    params = result.params
    goal = "none" if result.goal_xy is None else f"({result.goal_xy[0]:.2f}, {result.goal_xy[1]:.2f}) m"
    lines = []
    if session.model.random_weights:
        lines += [f"> **WARNING — {RANDOM_WEIGHTS_WARNING}**", ""]
    lines += [
        f"## Scene `{scene.token}`", "",
        f"- log: `{meta.log_name}` ({meta.split}), map: {meta.map_location}"
        + ("" if scene.has_map else f" — **map missing**: {scene.map_missing_reason}"),
        f"- data: {session.data_description}",
        f"- frames: {meta.num_history_frames} history + {meta.num_future_frames} future; the current frame is "
        f"`frame` #{scene.current_index}; its sensors and the model's outputs are shown at every frame",
        f"- driving command: **{frame.ego.command.name.lower()}**, speed {frame.ego.speed:.2f} m/s",
    ]
    if meta.time_gaps:
        lines.append("- time gaps: " + ", ".join(f"frame {i}: {d / 1e6:.2f} s" for i, d in meta.time_gaps))
    lines += [
        "", "## Model", "",
        f"- checkpoint: `{session.model.checkpoint}`, config: **{session.model.config_name}**",
        f"- sigma {params.sigma:g}, steps {params.steps}, samples {params.samples}, seed {params.seed}, "
        f"alpha {params.alpha:g}, top-k {params.top_k}",
        f"- goal source: **{result.goal_source.value}**, goal {goal}",
        f"- output: **{'shadow' if result.used_shadow else 'chosen'}** — {result.output_reason}",
        "", "## Metrics", "", *_metrics_markdown(metrics, metrics_failure, result.used_shadow),
        "", "## Timings (ms)", "", "| stage | ms |", "|---|---|",
    ]
    stage_times = {**session.timings_ms, **{f"encode/{k}": v for k, v in session.encoding.timings_ms.items()},
                   **{f"plan/{k}": v for k, v in result.timings_ms.items()}}
    lines += [f"| {stage} | {ms:.1f} |" for stage, ms in stage_times.items()]
    if command_line:
        lines += ["", "## Command", "", f"`{command_line}`"]
    return "\n".join(lines) + "\n"


def recording_properties(session: SceneSession, params: PlanParams) -> dict[str, str | int | float | bool]:
    """What makes a recording self-describing: token, log, checkpoint and every plan parameter."""
    props: dict[str, str | int | float | bool] = {
        "token": session.scene.token, "log_name": session.scene.metadata.log_name,
        "split": session.scene.metadata.split, "checkpoint": session.model.checkpoint,
        "config": session.model.config_name, "random_weights": session.model.random_weights,
        "sigma": float(params.sigma), "steps": int(params.steps), "samples": int(params.samples),
        "seed": int(params.seed), "alpha": float(params.alpha), "goal_source": params.goal_source.value,
        "top_k": int(params.top_k), "shadow": bool(params.shadow), "shadow_threshold": float(params.shadow_threshold),
    }
    if params.goal_override_xy is not None:
        props["goal_override_x"], props["goal_override_y"] = (float(v) for v in params.goal_override_xy)
    return props


def recording_name(session: SceneSession, params: PlanParams) -> str:
    return (f"{session.scene.token} · {session.model.config_name}"
            f"{' (random weights)' if session.model.random_weights else ''} · sigma={params.sigma:g} "
            f"steps={params.steps} M={params.samples} seed={params.seed} goal={params.goal_source.value}")


def log_scene(
    rec: rr.RecordingStream, session: SceneSession, params: PlanParams, command_line: str = "",
    with_metrics: bool = True, result: PlanResult | None = None, lidar_colour: str = "height",
) -> PlanResult:
    """Encode (once), plan with `params` (unless `result` is given) and stream everything to `rec`.

    `lidar_colour`: "height" or "intensity".
    """
    scene = session.scene
    frame_index, timestamp_us = streams.snapshot_time(scene)
    sensors, encoding = session.sensors, session.encoding
    result = session.plan(params) if result is None else result
    metrics, metrics_failure = None, None
    if with_metrics:
        try:
            metrics = session.metrics(result)
        except GoalflowError as exc:  # e.g. a map without lanes: reported, and the recording still gets written
            metrics_failure = f"metrics failed: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    elif session.map_patch is not None:
        metrics_failure = "turned off (--no-metrics)"
    start = time.perf_counter()
    blueprint.send_blueprint(rec, tuple(sensors.jpegs), samples_by_outcome=metrics is not None)
    streams.log_properties(rec, recording_name(session, params), recording_properties(session, params))
    streams.log_setup(rec)
    if session.model.random_weights:
        streams.log_text(rec, RANDOM_WEIGHTS_WARNING, frame_index, timestamp_us, level="WARN")
    if metrics_failure is not None and metrics_failure.startswith("metrics failed"):
        streams.log_text(rec, metrics_failure, frame_index, timestamp_us, level="WARN")
    if not scene.has_map:
        streams.log_text(rec, f"map missing: {scene.map_missing_reason}", frame_index, timestamp_us, level="WARN")
    for line in sensors.warnings:
        streams.log_text(rec, line, frame_index, timestamp_us, level="WARN")
    streams.log_ego(rec, scene)
    streams.log_cameras(rec, scene.current_frame.cameras, sensors.jpegs, frame_index, timestamp_us)
    if sensors.lidar is not None:
        streams.log_lidar(rec, sensors.lidar, frame_index, timestamp_us, lidar_colour)
        streams.log_lidar_histogram(rec, session.lidar_histogram, frame_index, timestamp_us)
    streams.log_map(rec, session.map_patch)
    streams.log_agents(rec, scene)
    streams.log_bev(rec, encoding, frame_index, timestamp_us)
    vocabulary = None
    if encoding.goal_scores is not None:
        streams.log_goal_scores(rec, encoding.goal_scores, frame_index, timestamp_us)
        vocabulary = encoding.goal_scores.vocabulary
    streams.log_goal_markers(rec, result, vocabulary, encoding.ground_truth_goal, frame_index, timestamp_us)
    streams.log_plan(rec, result, frame_index, timestamp_us)
    if metrics is not None:
        scores, count = metrics.scores, metrics.num_samples
        sub = {name: getattr(scores, name)[:count] for name in SAMPLE_METRIC_NAMES}
        labels = [f"sample {i}: {scores.why_failed(i)}" for i in range(count)]
        streams.log_sample_outcomes(rec, result.samples, scores.outcome[:count], sub, frame_index, timestamp_us,
                                      labels=labels)
        streams.log_trajectory_metrics(rec, metric_rows(scores, metrics.named),
                                         why_failed_line(scores, metrics.named, result.used_shadow), frame_index,
                                         timestamp_us)
    streams.log_denoise_steps(rec, result, frame_index, timestamp_us)
    streams.log_text(rec, f"output = {'shadow' if result.used_shadow else 'chosen'}: {result.output_reason}",
                       frame_index, timestamp_us)
    session.timings_ms["logging"] = _ms(start)
    streams.log_summary(rec, summary_markdown(session, result, command_line, metrics, metrics_failure))
    return result


def plan_changes_from_flags(
    *, sigma: float | None, steps: int | None, samples: int | None, seed: int | None,
    goal_xy: tuple[float, float] | None, goal_source: GoalSource | None, keep_denoise_steps: bool | None,
) -> dict[str, object]:
    """PlanParams field -> value for the CLI flags that were given (None = keep the config default);
    `--goal X,Y` means an override goal. Each value is checked against `plan_limits` (InvalidParameter naming the
    flag), whoever calls this: the parsers check too, but an API caller may not have gone through them."""
    changes: dict[str, object] = {}
    if keep_denoise_steps is not None:
        changes["keep_denoise_steps"] = keep_denoise_steps
    for name, value in (("sigma", sigma), ("steps", steps), ("samples", samples), ("seed", seed)):
        if value is not None:
            changes[name] = check_value(name, value, f"--{name}")
    if goal_xy is not None:
        changes["goal_source"] = GoalSource.OVERRIDE
        changes["goal_override_xy"] = check_goal_xy(goal_xy, "--goal")
    elif goal_source is not None:
        changes["goal_source"] = goal_source
    return changes


def describe_dataset(dataset: object, is_demo: bool) -> str:
    """One line: where scenes come from."""
    kind = "embedded demo world" if is_demo else "NAVSIM data"
    return f"{kind} at `{dataset.data_root}`, split `{dataset.split}`"


def open_scene_session(
    dataset: object, token: str | None, model: LoadedPlanner, is_demo: bool = False
) -> SceneSession:
    """Load `token` (None: the split's first scene) from an open NavsimDataset into a session."""
    if token is None:
        tokens = dataset.tokens()
        if not tokens:
            from goalflow_core.errors import SceneNotFound

            raise SceneNotFound(f"split {dataset.split!r} at {dataset.data_root} has no scenes; check --data-root")
        token = tokens[0]
    start = time.perf_counter()
    scene = dataset.load_scene(token)
    if not scene.has_map:
        warn(f"scene {token} has no map ({scene.map_missing_reason}); it loads without map layers and metrics")
    session = SceneSession(scene, model, describe_dataset(dataset, is_demo))
    session.timings_ms["load_scene"] = _ms(start)
    return session
