"""The whole GoalFlow training pipeline on one NAVSIM-format split: vocabulary -> cache -> 3 stages -> checkpoint.

Outputs under `out_dir`:
    vocabulary.npy                (N, 3) float32, official-compatible (training.vocabulary)
    cache/                        per-token features + DAC labels (training.dataset)
    state_{stage}.pt              resumable training state of each stage (training.stages)
    encodings.pt                  frozen-perception outputs of the training set (stages 2-3 inputs)
    goalflow.pt                   our checkpoint: config + traj + navi weights + vocabulary (model.checkpoint)
    ego_mlp.pt                    the ego-status MLP baseline ({"format", "num_poses", "hidden", "state_dict"})
    training_log.json / .png      per-step losses of every stage, and their curves (drawn with cv2)

Every stage reads its predecessor from the predecessor's state file, so `stages=("goal",)` continues a run.
When the perception stage trains new steps (a fresh run, or `resume` with more epochs), the encodings and the flow
and goal states built on the old perception are deleted, so they are retrained.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from goalflow_core.data.fileio import atomic_write_bytes
from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.errors import InvalidParameter, MissingFileError
from goalflow_core.model.checkpoint import save_checkpoint
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.flow.normalization import GOAL_POSE_INDEX, NUM_OUTPUT_POSES
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.training.baselines import MLP_HIDDEN, EgoStatusMLP
from goalflow_core.training.dataset import FeatureCache, TrainingSet, build_cache
from goalflow_core.training.losses import GOAL_DAC_WEIGHT, vocabulary_balanced_dac_weight
from goalflow_core.training.stages import (
    NAVI_TRUNK_MODULES,
    STAGES,
    STATE_FORMAT,
    ProgressEvent,
    SceneEncodings,
    StageResult,
    StageSettings,
    _atomic_torch_save,
    ego_mlp_parameters,
    ego_mlp_step_fn,
    encode_training_set,
    flow_parameters,
    flow_step_fn,
    goal_parameters,
    goal_step_fn,
    init_navi_from_traj,
    load_state,
    perception_parameters,
    perception_step_fn,
    run_stage,
    stage_weights,
)
from goalflow_core.training.vocabulary import DEFAULT_HEADING_SCALE, build_vocabulary, save_vocabulary, with_mirrored

EGO_MLP_FORMAT = "goalflow-viz-ego-mlp"


# The ego-status MLP trained as long as a long flow run, on the same scenes: the fair baseline of the long plans.
LONG_EGO_MLP = StageSettings(epochs=2000, batch_size=64, lr=1e-3, max_steps=12000, lr_schedule="cosine",
                             warmup_steps=200, ema_decay=0.999, save_every_steps=2000)


@dataclass(frozen=True)
class TrainPlan:
    """Everything that shapes a training run (defaults: the demo run).

    Attributes:
        config: the model configuration (GoalFlowConfig.demo() for the shipped checkpoint).
        perception / flow / goal / ego_mlp: per-stage settings (named training choices, not model changes; see
            the README model card). The defaults are the base demo run, sized for a shared 2-core CPU: perception
            160 steps of batch 8 at lr 1e-3 (release 1e-4 over ~18k steps; 10x is needed to learn anything in 160),
            400 flow epochs of batch 64 on cached F_env and 3 goal epochs at 1e-3, StepLR(20, 0.8) as released;
            the ego-status MLP keeps NAVSIM's 1e-4, 150 epochs. `warm_start()` is the flow fine-tuning that
            follows it.
        num_history_frames / num_future_frames / frame_interval: how scenes are cut from the logs (frame_interval 1:
            every frame with enough history and future is a training scene).
        heading_scale: vocabulary k-means feature scaling (metres per radian).
        mirror_endpoints: add the left/right mirror image of every endpoint before clustering.
        seed: model initialisation and vocabulary seed.
        max_scenes: cap on training scenes (None: all).
        goal_dac_weight: the goal stage's DAC loss weight (release 0.005 with 8192 points;
            `vocabulary_balanced_dac_weight(N)` keeps its balance for N points).
        goal_init: a checkpoint whose goal scorer (navi head) the goal stage starts from instead of a fresh one (a
            warm start; see `warm_start_goal_head`). Its perception and vocabulary must be the run's, so seed the
            run with `seed_perception_state(..., keep_vocabulary=True)` from the same checkpoint.
    """

    config: GoalFlowConfig = field(default_factory=GoalFlowConfig.demo)
    perception: StageSettings = StageSettings(epochs=2, batch_size=8, lr=1e-3, max_steps=160)
    flow: StageSettings = StageSettings(epochs=400, batch_size=64, lr=1e-3)
    goal: StageSettings = StageSettings(epochs=3, batch_size=16, lr=1e-3)
    ego_mlp: StageSettings = StageSettings(epochs=150, batch_size=64, lr=1e-4)
    num_history_frames: int = 4
    num_future_frames: int = 11
    frame_interval: int | None = 1
    heading_scale: float = DEFAULT_HEADING_SCALE
    mirror_endpoints: bool = True
    seed: int = 0
    max_scenes: int | None = None
    goal_dac_weight: float = GOAL_DAC_WEIGHT
    goal_init: str | None = None

    @classmethod
    def warm_start(cls) -> TrainPlan:
        """Fine-tuning a trained demo checkpoint's denoiser (after `seed_perception_state(..., keep_denoiser=True)`):
        2400 flow steps of batch 64 at lr 2e-4 with a cosine decay to 1 % and a weight average (decay 0.998); the
        ego-status MLP trained as long as a long flow run (12000 steps at lr 1e-3, same schedule, average 0.999)."""
        return cls(
            flow=StageSettings(epochs=2000, batch_size=64, lr=2e-4, max_steps=2400, lr_schedule="cosine",
                               ema_decay=0.998, save_every_steps=2000),
            ego_mlp=LONG_EGO_MLP,
        )

    @classmethod
    def long_run(cls, flow_steps: int = 36000) -> TrainPlan:
        """Step 2 of the shipped recipe (the previous shipped checkpoint): stages 2-3 and the baseline on the base
        run's perception (after `seed_perception_state(..., keep_denoiser=False)`): the denoiser from scratch for
        `flow_steps` steps of batch 64 at lr 1e-3 with a cosine decay to 1 % and a weight average (decay 0.999); the
        goal scorer 1500 steps of batch 16 at lr 1e-3, cosine after 50 warm-up steps, average 0.995; the ego-status
        MLP 12000 steps at lr 1e-3, cosine + average 0.999, on the same scenes (as in `warm_start`)."""
        return cls(
            flow=StageSettings(epochs=10_000, batch_size=64, lr=1e-3, max_steps=flow_steps, lr_schedule="cosine",
                               ema_decay=0.999, save_every_steps=2000),
            goal=StageSettings(epochs=200, batch_size=16, lr=1e-3, max_steps=1500, lr_schedule="cosine",
                               warmup_steps=50, ema_decay=0.995, save_every_steps=500),
            ego_mlp=LONG_EGO_MLP,
        )

    @classmethod
    def continued(cls, checkpoint: str, flow_steps: int, flow_lr: float) -> TrainPlan:
        """Continuing a trained checkpoint's stages 2-3 (after `seed_perception_state(out, checkpoint,
        keep_denoiser=True, keep_vocabulary=True)`, on that checkpoint's perception): its denoiser `flow_steps` more
        steps of batch 64 at `flow_lr` with a cosine decay to 1 % and a weight average (0.999); its goal scorer
        (`goal_init`) 1500 more steps of batch 16 at lr 5e-4, cosine, average 0.995, with the vocabulary-balanced
        DAC weight (0.04 at 1024 points); the ego-status MLP 24000 steps at lr 1e-3, cosine + average 0.999."""
        return cls(
            flow=StageSettings(epochs=10_000, batch_size=64, lr=flow_lr, max_steps=flow_steps, lr_schedule="cosine",
                               ema_decay=0.999, save_every_steps=2000),
            goal=StageSettings(epochs=200, batch_size=16, lr=5e-4, max_steps=1500, lr_schedule="cosine",
                               ema_decay=0.995, save_every_steps=250, seed=1),
            ego_mlp=replace(LONG_EGO_MLP, max_steps=24000),
            goal_dac_weight=vocabulary_balanced_dac_weight(GoalFlowConfig.demo().goal.vocabulary_size),
            goal_init=str(checkpoint),
        )

    def settings(self, stage: str) -> StageSettings:
        return getattr(self, stage)

    def with_epochs(self, stages: Sequence[str], epochs: int) -> TrainPlan:
        """The plan with `epochs` for each of `stages`."""
        return replace(self, **{s: replace(self.settings(s), epochs=epochs) for s in stages})


@dataclass
class TrainOutputs:
    """Paths written by `train_goalflow` and the per-stage results of this run."""

    out_dir: Path
    vocabulary: Path
    checkpoint: Path | None
    ego_mlp: Path | None
    log_json: Path
    log_png: Path
    results: dict[str, StageResult]
    num_scenes: int


Message = Callable[[str], None]


def training_dataset(data_root: Path, split: str, plan: TrainPlan, maps_root: Path | None = None) -> NavsimDataset:
    scene_filter = SceneFilter(
        num_history_frames=plan.num_history_frames,
        num_future_frames=max(plan.num_future_frames, plan.config.features.num_poses),
        frame_interval=plan.frame_interval,
        max_scenes=plan.max_scenes,
    )
    return NavsimDataset(Path(data_root), split, maps_root=maps_root, scene_filter=scene_filter)


def collect_endpoints(dataset: NavsimDataset, tokens: Sequence[str]) -> np.ndarray:
    """(K, 3) human poses at 4 s of every scene (no sensors or maps are read)."""
    out = [dataset.load_scene(t, with_map=False).future_trajectory(GOAL_POSE_INDEX + 1)[GOAL_POSE_INDEX]
           for t in tokens]
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)


def stage_model_state(out_dir: Path, stage: str, key: str) -> dict[str, torch.Tensor]:
    """The `key` module state of a finished (or interrupted) stage's state file."""
    state = load_state(out_dir / f"state_{stage}.pt")
    if state is None:
        raise MissingFileError(f"{out_dir / f'state_{stage}.pt'} does not exist; run the {stage} stage first")
    return stage_weights(state, key)


def _save_encodings(path: Path, enc: SceneEncodings, tokens: Sequence[str]) -> None:
    _atomic_torch_save({"tokens": list(tokens), "env_token": enc.env_token, "bev_tokens": enc.bev_tokens,
                        "status_encoding": enc.status_encoding}, path)


def _load_encodings(path: Path, tokens: Sequence[str]) -> SceneEncodings | None:
    if not path.is_file():
        return None
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if blob.get("tokens") != list(tokens):
        return None
    return SceneEncodings(blob["env_token"], blob["bev_tokens"], blob["status_encoding"])


def seed_perception_state(out_dir: Path, checkpoint: str | Path, seed: int = 0, keep_denoiser: bool = False,
                          keep_vocabulary: bool = False) -> Path:
    """Write `out_dir/state_perception.pt` as a finished stage 1 holding `checkpoint`'s perception (warm start: the
    later stages then train on that perception instead of a new one). With `keep_denoiser` the checkpoint's
    denoiser comes along, so the flow stage fine-tunes it; otherwise the denoiser is a fresh initialisation with
    `seed`, exactly what `train_goalflow` builds before stage 1. With `keep_vocabulary` the checkpoint's vocabulary
    becomes the run's `vocabulary.npy` (what `train_goalflow(..., resume=True)` then uses instead of clustering a new
    one; a goal scorer warm start needs it). Returns the state path."""
    from goalflow_core.model.checkpoint import load_checkpoint

    loaded = load_checkpoint(checkpoint)
    torch.manual_seed(seed)
    fresh = GoalFlowTrajModel(loaded.config)
    denoiser_keys = set() if keep_denoiser else set(fresh.denoiser.state_dict())
    trained = {k: v for k, v in loaded.traj_model.state_dict().items() if k not in denoiser_keys}
    fresh.load_state_dict(trained, strict=False)
    path = Path(out_dir) / "state_perception.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_torch_save({"format": STATE_FORMAT, "stage": "perception", "epoch": 0, "step_in_epoch": 0,
                        "global_step": 0, "modules": {"traj": fresh.state_dict()}, "history": [],
                        "done": True, "seeded_from": str(checkpoint)}, path)
    if keep_vocabulary:
        save_vocabulary(Path(out_dir) / "vocabulary.npy", loaded.vocabulary)
    return path


def warm_start_goal_head(navi: GoalFlowNaviModel, checkpoint: str | Path) -> None:
    """Load `checkpoint`'s goal scorer (every navi module outside the trunk) into `navi`, whose trunk is the run's
    perception. Raises InvalidParameter when the checkpoint has no navi model, was trained for another vocabulary or
    on another perception (its head would read BEV tokens it never saw)."""
    from goalflow_core.model.checkpoint import load_checkpoint

    loaded = load_checkpoint(checkpoint)
    if loaded.navi_model is None:
        raise InvalidParameter(f"{checkpoint} has no goal scorer (navi model) to start the goal stage from")
    if not np.array_equal(loaded.vocabulary, navi.vocabulary.cpu().numpy()):
        raise InvalidParameter(f"{checkpoint}'s goal scorer was trained for another vocabulary than this run's; "
                               "seed the run with seed_perception_state(..., keep_vocabulary=True) from it")
    source, current = loaded.navi_model.state_dict(), navi.state_dict()
    trunk = tuple(f"{name}." for name in NAVI_TRUNK_MODULES)
    changed = [k for k in current if k.startswith(trunk) and not torch.equal(current[k], source[k])]
    if changed:
        raise InvalidParameter(f"{checkpoint}'s goal scorer was trained on another perception than this run's "
                               f"(e.g. {changed[0]} differs); seed the run from that checkpoint")
    navi.load_state_dict({k: v for k, v in source.items() if not k.startswith(trunk)}, strict=False)


def replace_denoiser(checkpoint: str | Path, flow_state: str | Path, out: str | Path) -> Path:
    """Write `out`: `checkpoint` (config, perception, navi model, vocabulary) with its denoiser taken from a flow
    stage's state (its weight average when it kept one): how a long flow run on another scene set becomes a
    checkpoint without retraining the rest. Raises InvalidParameter when the state's perception is not the
    checkpoint's (the flow was trained on other F_env) or it is not a flow state."""
    from goalflow_core.model.checkpoint import load_checkpoint

    loaded = load_checkpoint(checkpoint)
    state = load_state(Path(flow_state))
    if state is None:
        raise MissingFileError(f"no flow state at {flow_state}; train the flow stage first")
    if state.get("stage") != "flow":
        raise InvalidParameter(f"{flow_state} is a {state.get('stage')!r} state, not a flow stage's")
    weights = stage_weights(state, "traj")
    traj = loaded.traj_model
    denoiser_keys = set(traj.denoiser.state_dict())
    current = traj.state_dict()
    changed = [k for k in current if k not in denoiser_keys and not torch.equal(current[k], weights[k])]
    if changed:
        raise InvalidParameter(f"{flow_state} was trained on another perception than {checkpoint} "
                               f"({len(changed)} perception tensors differ, e.g. {changed[0]})")
    traj.load_state_dict(weights)
    return save_checkpoint(out, loaded.config, traj.eval(), loaded.vocabulary, loaded.navi_model)


def save_ego_mlp(path: Path, model: EgoStatusMLP) -> Path:
    _atomic_torch_save({"format": EGO_MLP_FORMAT, "num_poses": model.num_poses, "hidden": MLP_HIDDEN,
                        "state_dict": model.state_dict()}, path)
    return path


def load_ego_mlp(path: str | Path) -> EgoStatusMLP:
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"ego-status MLP file {path} does not exist; train it with `goalflow-viz train`")
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != EGO_MLP_FORMAT:
        raise InvalidParameter(f"{path} is not a goalflow-viz ego-status MLP file")
    model = EgoStatusMLP(int(blob["num_poses"]), int(blob["hidden"]))
    model.load_state_dict(blob["state_dict"])
    return model.eval()


def train_goalflow(
    data_root: Path,
    split: str,
    out_dir: Path,
    plan: TrainPlan | None = None,
    stages: Sequence[str] = STAGES,
    resume: bool = False,
    maps_root: Path | None = None,
    on_progress: Callable[[ProgressEvent], None] | None = None,
    on_message: Message | None = None,
    on_cache_progress: Callable[[str, int, int], None] | None = None,
) -> TrainOutputs:
    """Train the selected stages (in the official order) and write the checkpoint when traj + navi exist."""
    plan = TrainPlan() if plan is None else plan
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise InvalidParameter(f"unknown stage(s) {unknown}; choose from {', '.join(STAGES)}")
    say = on_message or (lambda _msg: None)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = plan.config
    dataset = training_dataset(data_root, split, plan, maps_root)
    tokens = dataset.tokens()
    if not tokens:
        raise InvalidParameter(f"split {split!r} under {data_root} has no scene with {plan.num_future_frames} "
                               "future frames; generate longer logs or lower num_future_frames")
    say(f"{len(tokens)} training scenes from {len(dataset.log_names())} logs of split {split!r}")

    vocab_path = out_dir / "vocabulary.npy"
    if vocab_path.is_file() and resume:
        vocabulary = np.load(vocab_path).astype(np.float32)
    else:
        endpoints = collect_endpoints(dataset, tokens)
        if plan.mirror_endpoints:
            endpoints = with_mirrored(endpoints)
        vocabulary = build_vocabulary(endpoints, config.goal.vocabulary_size, plan.heading_scale, plan.seed)
        save_vocabulary(vocab_path, vocabulary)
    say(f"vocabulary: {len(vocabulary)} goal points -> {vocab_path}")

    cache = FeatureCache(out_dir / "cache", config.features, vocabulary)
    build_cache(cache, tokens, dataset.load_scene,
                None if on_cache_progress is None else (lambda d, t: on_cache_progress("cache", d, t)))
    data = TrainingSet.load(cache, tokens)

    torch.manual_seed(plan.seed)
    traj = GoalFlowTrajModel(config)
    navi = GoalFlowNaviModel(config, vocabulary)
    mlp = EgoStatusMLP(NUM_OUTPUT_POSES)
    results: dict[str, StageResult] = {}

    def run(stage: str, modules: dict, params: list, step_fn) -> None:
        results[stage] = run_stage(stage, modules, params, step_fn, len(data), plan.settings(stage),
                                   out_dir / f"state_{stage}.pt", resume, on_progress)

    if "perception" in stages:
        run("perception", {"traj": traj}, perception_parameters(traj), perception_step_fn(traj, data))
        done = results["perception"]
        if len(done.history) > done.resumed_from:  # perception changed: what was built on it is stale
            for stale in ("encodings.pt", "state_flow.pt", "state_goal.pt"):
                (out_dir / stale).unlink(missing_ok=True)
    encodings: SceneEncodings | None = None
    if "flow" in stages or "goal" in stages:
        traj.load_state_dict(stage_model_state(out_dir, "perception", "traj"))
        enc_path = out_dir / "encodings.pt"
        encodings = _load_encodings(enc_path, tokens) if "perception" not in stages or resume else None
        if encodings is None:
            encodings = encode_training_set(
                traj, data, on_progress=None if on_cache_progress is None else
                (lambda d, t: on_cache_progress("encode", d, t)))
            _save_encodings(enc_path, encodings, tokens)
    if "flow" in stages:
        run("flow", {"traj": traj}, flow_parameters(traj), flow_step_fn(traj, data, encodings))
    if "goal" in stages:
        init_navi_from_traj(navi, traj)
        if plan.goal_init is not None and not (resume and (out_dir / "state_goal.pt").is_file()):
            warm_start_goal_head(navi, plan.goal_init)  # a resumed goal state already holds the trained head
        run("goal", {"navi": navi}, goal_parameters(navi), goal_step_fn(navi, data, encodings, plan.goal_dac_weight))
    if "ego_mlp" in stages:
        run("ego_mlp", {"mlp": mlp}, ego_mlp_parameters(mlp), ego_mlp_step_fn(mlp, data))

    checkpoint = mlp_path = None
    have = {s: (out_dir / f"state_{s}.pt").is_file() for s in STAGES}
    if have["perception"] and have["flow"] and have["goal"]:
        traj.load_state_dict(stage_model_state(out_dir, "flow", "traj"))
        navi.load_state_dict(stage_model_state(out_dir, "goal", "navi"))
        checkpoint = save_checkpoint(out_dir / "goalflow.pt", config, traj.eval(), vocabulary, navi.eval())
        say(f"checkpoint -> {checkpoint}")
    if have["ego_mlp"]:
        mlp.load_state_dict(stage_model_state(out_dir, "ego_mlp", "mlp"))
        mlp_path = save_ego_mlp(out_dir / "ego_mlp.pt", mlp)
    histories = {s: (load_state(out_dir / f"state_{s}.pt") or {}).get("history", []) for s in STAGES if have[s]}
    log_json = _write_json(out_dir / "training_log.json", {
        "split": split, "num_scenes": len(tokens), "plan": _plan_dict(plan), "history": histories})
    log_png = write_loss_curves(out_dir / "training_log.png", histories)
    return TrainOutputs(out_dir, vocab_path, checkpoint, mlp_path, log_json, log_png, results, len(tokens))


def _plan_dict(plan: TrainPlan) -> dict:
    from dataclasses import asdict

    out = {k: v for k, v in asdict(plan).items() if k != "config"}
    out["config"] = plan.config.name
    return out


def _write_json(path: Path, content: dict) -> Path:
    return atomic_write_bytes(path, json.dumps(content, default=str).encode())


# ---------------------------------------------------------------------------------------------------- loss plot
def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (same length; the first values average what exists)."""
    if window <= 1 or len(values) == 0:
        return values
    c = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def draw_loss_panel(values: np.ndarray, title: str, size: tuple[int, int] = (260, 900)) -> np.ndarray:
    """(H, W, 3) uint8 RGB image: raw loss (grey) and its moving average (orange) against the step, log10 y axis."""
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 30, 30
    cv2.putText(img, title, (left, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    if len(values) == 0:
        return img
    y = np.log10(np.maximum(values, 1e-8))
    ys = np.log10(np.maximum(smooth(values, max(1, len(values) // 50)), 1e-8))
    lo, hi = float(min(y.min(), ys.min())), float(max(y.max(), ys.max()))
    hi = hi if hi > lo else lo + 1.0

    def to_px(series: np.ndarray) -> np.ndarray:
        xs = left + (w - left - right) * np.arange(len(series)) / max(len(series) - 1, 1)
        yy = (h - bottom) - (h - top - bottom) * (series - lo) / (hi - lo)
        return np.stack([xs, yy], -1).round().astype(np.int32)

    cv2.polylines(img, [to_px(y)], False, (190, 190, 190), 1, cv2.LINE_AA)
    cv2.polylines(img, [to_px(ys)], False, (200, 80, 0), 2, cv2.LINE_AA)
    for value, py in ((hi, top + 10), (lo, h - bottom)):
        cv2.putText(img, f"{10 ** value:.3g}", (4, py), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"step {len(values)}", (w - right - 90, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    return img


def write_loss_curves(path: Path, histories: dict[str, list[dict[str, float]]]) -> Path:
    """One panel per stage stacked vertically; PNG written atomically."""
    panels = [draw_loss_panel(np.array([row["loss"] for row in rows], np.float64), f"{stage} loss (log scale)")
              for stage, rows in histories.items()]
    image = np.concatenate(panels, 0) if panels else draw_loss_panel(np.zeros(0), "no training yet")
    ok, encoded = cv2.imencode(".png", image[..., ::-1])
    if not ok:
        raise InvalidParameter(f"could not encode the loss plot for {path}")
    return atomic_write_bytes(path, encoded.tobytes())
