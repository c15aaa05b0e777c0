"""The official training stages as resumable loops, plus the ego-status MLP baseline.

Stages (reference notes §1.3, release scripts):
1. `perception` (traj model, `only_perception=True`): backbone + BEV heads + perception decoder + agent head with
   10 * agent class + 1 * agent box + 10 * BEV semantic CE. The flow modules get no gradient and are not optimised.
2. `flow` (traj model, `freeze_perception=True`, `has_navi=True`): the denoiser only, 50 * L1 on the velocity,
   goal = the ground-truth 4-s xy, condition dropout drawn **once per batch** (Python RNG, 1/3 each: full,
   force (all tokens x 0), goal (goal token x 0)). Because perception is frozen its losses are constants, so they
   are not computed, and F_env is computed once per sample in eval mode and cached (our speed choice: the release
   recomputes it every step in train mode, so its GPT dropout and BatchNorm statistics still move).
3. `goal` (navi model, `freeze_perception=True`): the navi trunk is copied from the stage-1 traj trunk (shared key
   names) and frozen; the scorer head trains with 1.0 * imitation + 0.005 * DAC on cached BEV tokens and status
   encodings. The vocabulary self-attention branch `_voc_decoder(E, E)` does not depend on the scene, so it runs
   once per step at batch 1 and is broadcast (identical values, B x cheaper).
4. `ego_mlp`: NAVSIM's ego-status MLP baseline (L1 on 8 poses).

Optimiser (both release agents): Adam lr 1e-4 on the trainable parameters + StepLR(step_size=20 epochs, gamma=0.8),
stepped per epoch. Every loop saves `{out}/state_{stage}.pt` atomically every `save_every_steps` steps or
`save_every_s` seconds and at each epoch end, holding modules, optimiser, scheduler, epoch/step counters, the
Python, stage and global torch RNG states and the loss history; `resume=True` restarts from it, losing at most
one interval.
The epoch order is a permutation seeded by (seed, epoch), so a resumed run visits the same batches.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from goalflow_core.data.fileio import atomic_write
from goalflow_core.errors import CheckpointMismatch, InvalidParameter
from goalflow_core.model.encodings import pos2posemb2d
from goalflow_core.model.flow.denoiser import ConditionDropout
from goalflow_core.model.flow.normalization import GOAL_POSE_INDEX
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.training.baselines import EgoStatusMLP, ego_mlp_loss
from goalflow_core.training.dataset import TrainingSet
from goalflow_core.training.losses import GOAL_DAC_WEIGHT, goal_loss, perception_loss

STAGES = ("perception", "flow", "goal", "ego_mlp")
PERCEPTION_MODULES = (
    "_backbone", "_bev_downscale", "_bev_semantic_head", "_keyval_embedding", "_query_embedding",
    "_status_encoding", "_tf_decoder", "_agent_head",
)
NAVI_TRUNK_MODULES = ("_backbone", "_bev_downscale", "_bev_semantic_head", "_query_embedding", "_status_encoding")
NAVI_HEAD_MODULES = ("_keyval_embedding2", "_tf_decoder2", "_voc_decoder", "_im_mlp", "_dac_mlp")
# release `random.randint` over three outcomes with has_navi=True (MT:272-286)
FLOW_DROPOUT_CHOICES = (ConditionDropout.NONE, ConditionDropout.FORCE, ConditionDropout.GOAL)
STATE_FORMAT = "goalflow-viz-train-state"
LR_SCHEDULES = ("step", "cosine")


@dataclass(frozen=True)
class StageSettings:
    """How one stage trains.

    Attributes:
        epochs: passes over the training set.
        batch_size: samples per step (the release: 2 per GPU x 32 GPUs).
        lr: Adam learning rate (release 1e-4).
        lr_step_epochs / lr_gamma: StepLR (release 20 / 0.8), stepped per epoch.
        save_every_steps / save_every_s: training-state save interval (whichever comes first).
        seed: epoch permutations, noise, t and condition-dropout draws.
        max_steps: stop the stage after this many optimisation steps (None: run every epoch).
        lr_schedule: "step" (the release's StepLR(lr_step_epochs, lr_gamma), stepped per epoch) or "cosine" (a
            per-step cosine decay from `lr` to `lr * lr_final_ratio` over the stage's steps, after a linear warm-up
            of `warmup_steps`).
        lr_final_ratio / warmup_steps: the cosine schedule's floor and warm-up.
        ema_decay: 0 for none, else an exponential moving average of the trained parameters with this decay per
            step (weight averaging); the stage's output weights are then the average's.
    """

    epochs: int
    batch_size: int
    lr: float = 1e-4
    lr_step_epochs: int = 20
    lr_gamma: float = 0.8
    save_every_steps: int = 50
    save_every_s: float = 120.0
    seed: int = 0
    max_steps: int | None = None
    lr_schedule: str = "step"
    lr_final_ratio: float = 0.01
    warmup_steps: int = 0
    ema_decay: float = 0.0

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.batch_size < 1:
            raise InvalidParameter(f"epochs must be >= 0 and batch_size >= 1, got {self.epochs}, {self.batch_size}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise InvalidParameter(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise InvalidParameter(f"ema_decay must be in [0, 1), got {self.ema_decay}")

    def total_steps(self, num_samples: int) -> int:
        """Optimisation steps of the whole stage over `num_samples` (max_steps caps the epochs)."""
        steps = math.ceil(num_samples / self.batch_size) * self.epochs
        return steps if self.max_steps is None else min(steps, self.max_steps)


def cosine_lr_factor(step: int, total_steps: int, final_ratio: float, warmup_steps: int = 0) -> float:
    """The lr multiplier before optimisation step `step` (0-based): linear warm-up, then cosine to `final_ratio`."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(total_steps - warmup_steps, 1)
    progress = min(max(step - warmup_steps, 0) / span, 1.0)
    return final_ratio + (1.0 - final_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


@dataclass(frozen=True)
class ProgressEvent:
    """One optimisation step, for progress bars (emitted after every step)."""

    stage: str
    epoch: int
    epochs: int
    step: int  # global step, 1-based
    total_steps: int
    loss: float
    parts: dict[str, float]
    elapsed_s: float
    eta_s: float


@dataclass
class StageResult:
    """Attributes: history rows {step, epoch, loss, **parts}; resumed_from: the global step the run restarted at."""

    stage: str
    history: list[dict[str, float]] = field(default_factory=list)
    resumed_from: int = 0
    seconds: float = 0.0


StepFn = Callable[[torch.Tensor, random.Random, torch.Generator], tuple[torch.Tensor, dict[str, float]]]


def _atomic_torch_save(obj: object, path: Path) -> None:
    atomic_write(path, lambda handle: torch.save(obj, handle))


def load_state(path: Path) -> dict | None:
    """A training-state file, or None when absent."""
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a torn or foreign file: say which and how to recover
        raise CheckpointMismatch(f"training state {path} is unreadable ({exc}); delete it to restart") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise CheckpointMismatch(f"{path} is not a goalflow-viz training state; delete it to restart the stage")
    return state


def epoch_order(num_samples: int, seed: int, epoch: int) -> torch.Tensor:
    """(K,) permutation of the samples for an epoch (same for every run with this seed)."""
    return torch.randperm(num_samples, generator=torch.Generator().manual_seed(seed * 100_003 + epoch))


def run_stage(
    stage: str,
    modules: dict[str, nn.Module],
    parameters: Sequence[nn.Parameter],
    step_fn: StepFn,
    num_samples: int,
    settings: StageSettings,
    state_path: Path,
    resume: bool = False,
    on_progress: Callable[[ProgressEvent], None] | None = None,
    max_steps: int | None = None,
) -> StageResult:
    """Train `parameters` with Adam + StepLR over `num_samples` for `settings.epochs` epochs (resumable).

    Args:
        stage: a name used in the state file and events.
        modules: everything whose state must survive a restart (state dicts saved/restored by name).
        parameters: what the optimiser updates.
        step_fn: (batch indices, python rng, torch generator) -> (loss, float parts); it sets train/eval modes.
        num_samples: K; the last partial batch of an epoch is kept.
        settings: epochs, batch size, lr schedule, save interval, seed.
        state_path: the training-state file.
        resume: continue from `state_path` when it exists (a finished stage returns immediately).
        on_progress: called after every step.
        max_steps: stop after this many global steps (default `settings.max_steps`; the state is saved first).
    """
    max_steps = settings.max_steps if max_steps is None else max_steps
    params = [p for p in parameters if p.requires_grad]
    if not params:
        raise InvalidParameter(f"stage {stage}: nothing to train")
    optimizer = torch.optim.Adam(params, lr=settings.lr)
    cosine = settings.lr_schedule == "cosine"
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=settings.lr_step_epochs,
                                                gamma=1.0 if cosine else settings.lr_gamma)
    ema = [p.detach().clone() for p in params] if settings.ema_decay > 0 else None
    py_rng = random.Random(settings.seed)
    generator = torch.Generator().manual_seed(settings.seed)
    steps_per_epoch = math.ceil(num_samples / settings.batch_size)
    schedule_steps = settings.total_steps(num_samples)  # a run stopped early by `max_steps` keeps the schedule
    total_steps = schedule_steps if max_steps is None else min(schedule_steps, max_steps)  # this run's last step
    epoch, step_in_epoch, global_step = 0, 0, 0
    result = StageResult(stage)

    state = load_state(state_path) if resume else None
    if state is not None:
        if state["stage"] != stage:
            raise CheckpointMismatch(f"{state_path} holds stage {state['stage']!r}, not {stage!r}")
        for name, module in modules.items():
            module.load_state_dict(state["modules"][name])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        py_rng.setstate(state["python_rng"])
        generator.set_state(state["torch_rng"])
        torch.set_rng_state(state["global_torch_rng"])  # dropout draws from the global generator
        epoch, step_in_epoch, global_step = state["epoch"], state["step_in_epoch"], state["global_step"]
        if ema is not None:
            if state.get("ema") is None:
                raise CheckpointMismatch(f"{state_path} has no weight average but ema_decay is "
                                         f"{settings.ema_decay}; delete it to restart the stage")
            for avg, saved in zip(ema, state["ema"], strict=True):
                avg.copy_(saved)
        result.history = list(state["history"])
        result.resumed_from = global_step

    def save() -> None:
        _atomic_torch_save({
            "format": STATE_FORMAT, "stage": stage, "epoch": epoch, "step_in_epoch": step_in_epoch,
            "global_step": global_step, "modules": {k: m.state_dict() for k, m in modules.items()},
            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
            "python_rng": py_rng.getstate(), "torch_rng": generator.get_state(),
            "global_torch_rng": torch.get_rng_state(), "history": result.history,
            "done": epoch >= settings.epochs,
            "ema": ema, "ema_modules": None if ema is None else _averaged_states(modules, params, ema),
        }, state_path)

    start = time.perf_counter()
    last_save_time, last_save_step = start, global_step
    steps_this_run = 0
    while epoch < settings.epochs:
        order = epoch_order(num_samples, settings.seed, epoch)
        while step_in_epoch < steps_per_epoch:
            if max_steps is not None and global_step >= max_steps:
                save()
                result.seconds = time.perf_counter() - start
                return result
            index = order[step_in_epoch * settings.batch_size : (step_in_epoch + 1) * settings.batch_size]
            if cosine:
                factor = cosine_lr_factor(global_step, schedule_steps, settings.lr_final_ratio,
                                          settings.warmup_steps)
                for group in optimizer.param_groups:
                    group["lr"] = settings.lr * factor
            loss, parts = step_fn(index, py_rng, generator)
            if not torch.isfinite(loss):
                raise InvalidParameter(f"stage {stage}: loss became {float(loss)} at step {global_step + 1}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if ema is not None:
                # the average starts as the initial weights; an early warm-up of the decay keeps it from lagging
                decay = min(settings.ema_decay, (1.0 + global_step) / (10.0 + global_step))
                with torch.no_grad():
                    torch._foreach_lerp_(ema, [p.detach() for p in params], 1.0 - decay)
            step_in_epoch += 1
            global_step += 1
            steps_this_run += 1
            result.history.append({"step": float(global_step), "epoch": float(epoch), "loss": loss.item(), **parts})
            now = time.perf_counter()
            if on_progress is not None:
                rate = (now - start) / steps_this_run
                on_progress(ProgressEvent(stage, epoch, settings.epochs, global_step, total_steps, loss.item(), parts,
                                          now - start, rate * (total_steps - global_step)))
            if (global_step - last_save_step >= settings.save_every_steps
                    or now - last_save_time >= settings.save_every_s):
                save()
                last_save_time, last_save_step = now, global_step
        epoch += 1
        step_in_epoch = 0
        scheduler.step()
        save()
        last_save_time, last_save_step = time.perf_counter(), global_step
    if state is None or global_step != result.resumed_from or not state.get("done"):
        save()
    result.seconds = time.perf_counter() - start
    return result


def _averaged_states(modules: dict[str, nn.Module], params: Sequence[nn.Parameter], ema: Sequence[torch.Tensor]
                     ) -> dict[str, dict[str, torch.Tensor]]:
    """Every module's state dict with its trained parameters replaced by their moving averages."""
    average_of = {id(p): avg for p, avg in zip(params, ema, strict=True)}
    out = {}
    for key, module in modules.items():
        state = module.state_dict()
        for name, p in module.named_parameters():
            if id(p) in average_of:
                state[name] = average_of[id(p)].clone()
        out[key] = state
    return out


def stage_weights(state: dict, key: str) -> dict[str, torch.Tensor]:
    """The `key` module's output weights of a stage state: the weight average when the stage kept one."""
    averaged = state.get("ema_modules")
    return (averaged or state["modules"])[key]


# ---------------------------------------------------------------------------------------------------- stage steps
def perception_parameters(model: GoalFlowTrajModel) -> list[nn.Parameter]:
    """The stage-1 trainable parameters (everything but the flow modules)."""
    return [p for name in PERCEPTION_MODULES for p in getattr(model, name).parameters()]


def perception_step_fn(model: GoalFlowTrajModel, data: TrainingSet) -> StepFn:
    def step(index: torch.Tensor, rng: random.Random, gen: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        model.train()
        camera, lidar, status = data.inputs(index)
        out = model.perceive(camera, lidar, status)
        return perception_loss(out.bev_semantic_logits, data.bev[index], out.agent_states, out.agent_logits,
                               data.agent_states[index], data.agent_labels[index])
    return step


@dataclass
class SceneEncodings:
    """Frozen-perception outputs of every training sample (eval mode), the inputs of stages 2 and 3.

    Attributes: env_token (K, D) F_env; bev_tokens (K, 64, D); status_encoding (K, D).
    """

    env_token: torch.Tensor
    bev_tokens: torch.Tensor
    status_encoding: torch.Tensor


@torch.inference_mode()
def encode_training_set(model: GoalFlowTrajModel, data: TrainingSet, batch_size: int = 32,
                        on_progress: Callable[[int, int], None] | None = None) -> SceneEncodings:
    """Run the frozen traj perception over the training set once."""
    model.eval()
    env, bev, status = [], [], []
    for start in range(0, len(data), batch_size):
        index = torch.arange(start, min(start + batch_size, len(data)))
        camera, lidar, st = data.inputs(index)
        out = model.perceive(camera, lidar, st)
        env.append(out.env_token)
        bev.append(out.bev_tokens)
        status.append(model._status_encoding(st))
        if on_progress is not None:
            on_progress(int(index[-1]) + 1, len(data))
    return SceneEncodings(torch.cat(env), torch.cat(bev), torch.cat(status))


def draw_condition_dropout(rng: random.Random) -> ConditionDropout:
    """One draw per batch: full / force / goal with probability 1/3 each (release `random.randint`)."""
    return FLOW_DROPOUT_CHOICES[rng.randint(0, len(FLOW_DROPOUT_CHOICES) - 1)]


def flow_parameters(model: GoalFlowTrajModel) -> list[nn.Parameter]:
    return list(model.denoiser.parameters())


def flow_step_fn(model: GoalFlowTrajModel, data: TrainingSet, encodings: SceneEncodings) -> StepFn:
    def step(index: torch.Tensor, rng: random.Random, gen: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        model.train()
        dropout = draw_condition_dropout(rng)
        poses = data.trajectory[index]
        goal = poses[:, GOAL_POSE_INDEX, :2]
        loss, _ = model.flow_loss(encodings.env_token[index], goal, poses, dropout, generator=gen)
        return loss, {"flow_l1x50": loss.item(), "dropout": float(FLOW_DROPOUT_CHOICES.index(dropout))}
    return step


def init_navi_from_traj(navi: GoalFlowNaviModel, traj: GoalFlowTrajModel) -> None:
    """Copy the shared trunk (backbone, BEV downscale/semantic head, query embedding, status encoding) and freeze it
    (release `freeze_perception`: requires_grad False on exactly these modules, MN:96-101)."""
    traj_state = traj.state_dict()
    prefixes = tuple(f"{name}." for name in NAVI_TRUNK_MODULES)
    trunk = {k: v for k, v in traj_state.items() if k.startswith(prefixes)}
    missing = [k for k in navi.state_dict() if k.startswith(prefixes) and k not in trunk]
    if missing:
        raise CheckpointMismatch(f"traj trunk lacks navi keys (e.g. {missing[0]}); the two configs differ")
    navi.load_state_dict(trunk, strict=False)
    for name in NAVI_TRUNK_MODULES:
        for p in getattr(navi, name).parameters():
            p.requires_grad_(False)


def goal_parameters(navi: GoalFlowNaviModel) -> list[nn.Parameter]:
    return [p for name in NAVI_HEAD_MODULES for p in getattr(navi, name).parameters()]


def goal_logits(navi: GoalFlowNaviModel, bev_tokens: torch.Tensor, status_encoding: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """`GoalScorerHead.forward` with the scene-independent `_voc_decoder(E, E)` computed once at batch 1.

    bev_tokens (B, 64, D), status_encoding (B, D) -> im, dac logits (B, N). Equal to `navi.head(...)`.
    """
    head = navi.head
    emb = pos2posemb2d(navi.vocabulary, head.d_model // 2)[None].to(bev_tokens.dtype)  # (1, N, D)
    query = head._voc_decoder(emb, emb) + status_encoding[:, None]  # (B, N, D)
    keyval = bev_tokens + head._keyval_embedding2.weight[None]
    out = head._tf_decoder2(query, keyval)
    return head._im_mlp(out).squeeze(-1), head._dac_mlp(out).squeeze(-1)


def goal_step_fn(navi: GoalFlowNaviModel, data: TrainingSet, encodings: SceneEncodings,
                 dac_weight: float = GOAL_DAC_WEIGHT) -> StepFn:
    def step(index: torch.Tensor, rng: random.Random, gen: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        navi.train()
        im, dac = goal_logits(navi, encodings.bev_tokens[index], encodings.status_encoding[index])
        return goal_loss(im, dac, data.goals(index), navi.vocabulary, data.dac[index], dac_weight)
    return step


def ego_mlp_step_fn(model: EgoStatusMLP, data: TrainingSet) -> StepFn:
    def step(index: torch.Tensor, rng: random.Random, gen: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        model.train()
        loss = ego_mlp_loss(model, data.status[index], data.trajectory[index])
        return loss, {"l1": loss.item()}
    return step


def ego_mlp_parameters(model: EgoStatusMLP) -> list[nn.Parameter]:
    return list(model.parameters())
