"""Data that crosses the model boundary: inputs, the per-scene encoding, plan parameters and plan results.

Dimension letters: B batch, M samples, N vocabulary size, P poses (8 at 0.5 s = 4 s), S denoising steps, D width,
C BEV channels, H/W grid sizes. Every trajectory and goal is in the current ego frame (rear axle, x forward, y left),
poses are (x, y, heading) in metres / radians.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: the CLI imports these types and must start without loading torch
    import torch


class ShadowRule(StrEnum):
    """When the planner replaces its scorer pick by the shadow (goal-free) trajectory."""

    # release code (MT:341-346): ||shadow_end - goal|| / ||shadow_end|| > threshold, endpoints at 4 s
    CODE_GOAL_DEVIATION = "code_goal_deviation"
    # paper wording ("the shadow deviates significantly from the main trajectory"), our reading:
    # ||shadow_end - main_end|| / ||shadow_end|| > threshold
    PAPER_MAIN_DEVIATION = "paper_main_deviation"


class GoalSource(StrEnum):
    """Where the goal point that conditions the planner comes from."""

    PREDICTED = "predicted"  # the goal-point scorer's top-k mean (release behaviour)
    GROUND_TRUTH = "ground_truth"  # the human 4 s endpoint (the paper's † rows)
    OVERRIDE = "override"  # a user-given (x, y)
    NONE = "none"  # M0: no goal token (navi dropout), output = mean of samples


@dataclass(frozen=True)
class ModelInputs:
    """One scene's model inputs (batch of 1 kept explicit for the network).

    Attributes:
        camera: (1, 3, Hc, Wc) float32 RGB in [0, 1]; the stitched l0/f0/r0 strip (512 x 2048 official).
        lidar: (1, 1, 256, 256) float32 histogram of points above 0.2 m, clipped at 5 and divided by 5;
            axis 2 = x (forward) bins, axis 3 = y bins, both -32..32 m.
        status: (1, 8) float32 = driving command one-hot (4), ego velocity (2), ego acceleration (2).
    """

    camera: torch.Tensor
    lidar: torch.Tensor
    status: torch.Tensor


@dataclass(frozen=True)
class GoalScores:
    """Per-vocabulary-point goal scores of one scene.

    Attributes:
        vocabulary: (N, 3) float32 (x, y, heading) at t = 4 s.
        distance_logits: (N,) float32 raw imitation/distance logits (official `im`).
        dac_logits: (N,) float32 raw DAC logits.
        distance_score: (N,) float32 log softmax(distance_logits) (w1 = 0.1 is applied in `final`).
        dac_score: (N,) float32 log sigmoid(dac_logits).
        final_score: (N,) float32 with the default weights of the model's config.
    """

    vocabulary: np.ndarray
    distance_logits: np.ndarray
    dac_logits: np.ndarray
    distance_score: np.ndarray
    dac_score: np.ndarray
    final_score: np.ndarray


@dataclass(frozen=True)
class SceneEncoding:
    """Everything `plan` needs, computed once per scene by `encode`.

    Attributes:
        token: the scene token.
        bev_feature: (C, 8, 8) float32 lidar-branch C5 after fusion (official F_bev before downscale: C = 512).
        bev_tokens: (64, D) float32 `_bev_downscale` output, flattened, the decoders' key/values.
        bev_semantic_logits: (7, 128, 256) float32.
        agent_states: (A, 5) float32 predicted boxes (x, y, heading, length, width), ego frame.
        agent_logits: (A,) float32 existence logits.
        env_token: (D,) float32 F_env, the first query of the perception decoder (trajectory query).
        goal_scores: per-vocabulary scores, or None when no goal model is loaded.
        ground_truth_goal: (3,) float32 human pose at 4 s, or None (test splits have no future).
        timings_ms: stage name -> milliseconds (features, perception, goal_scores, and with a navi model its parts
            navi_perception, vocabulary_decoder, scene_decoder; total).

    The two torch fields live on the planner's device and were made under `torch.inference_mode()`: use them for
    `plan`, not for training.
    """

    token: str
    bev_feature: np.ndarray
    bev_tokens: torch.Tensor
    bev_semantic_logits: np.ndarray
    agent_states: np.ndarray
    agent_logits: np.ndarray
    env_token: torch.Tensor
    goal_scores: GoalScores | None
    ground_truth_goal: np.ndarray | None
    timings_ms: dict[str, float] = field(default_factory=dict)


class EncodeStage(StrEnum):
    """The stages `GoalFlowPlanner.encode` reports, in the order it runs them (absent ones are skipped)."""

    FEATURES = "features"  # Scene -> camera strip, LiDAR histogram, status (only when given a Scene)
    PERCEPTION = "perception"  # the traj model's trunk and perception decoder
    GOAL_SCORE_FILES = "goal score files"  # the release's per-token im/dac .npy files (instead of the navi model)
    NAVI_PERCEPTION = "navi perception"  # the navi model's own trunk
    VOCABULARY_DECODER = "vocabulary decoder"  # the scene-independent voc_decoder(E, E): cached or computed
    SCENE_DECODER = "scene decoder"  # tf_decoder2 over the N vocabulary queries + the two score heads
    DONE = "done"


@dataclass(frozen=True)
class EncodeProgress:
    """One progress report of `encode`: a stage is starting (or, for DONE, everything has finished).

    Attributes:
        stage: the stage that starts now.
        index: its 0-based position among the stages this call runs; DONE has index == total.
        total: how many stages (DONE not counted) this call runs.
        detail: e.g. how the vocabulary decoder is obtained ("cached in memory", "read from disk", "computing").
        elapsed_ms: since `encode` started.
    """

    stage: EncodeStage
    index: int
    total: int
    detail: str = ""
    elapsed_ms: float = 0.0

    @property
    def fraction(self) -> float:
        """Stages finished / stages run, in [0, 1]."""
        return self.index / self.total if self.total else 1.0


EncodeProgressCallback = Callable[[EncodeProgress], None]


@dataclass(frozen=True)
class PlanParams:
    """Everything a slider can change. Replace with `dataclasses.replace`, never mutate.

    Defaults are the official release inference settings, except `samples` = 128 (paper; the script used 384).
    """

    sigma: float = 0.1  # start-noise scale (test_scale)
    steps: int = 5  # Euler steps T (infer_steps)
    samples: int = 128  # M (anchor_size)
    seed: int = 0
    alpha: float = 3.0  # time-schedule shift
    goal_source: GoalSource = GoalSource.PREDICTED
    goal_override_xy: tuple[float, float] | None = None
    top_k: int = 15
    distance_weight: float = 0.1  # w1 on log softmax(im) (hard-coded 0.1 officially)
    dac_weight: float = 4.5  # theta (w2 on log sigmoid(dac))
    progress_weight: float = 0.5  # ep_point_weight: minmax(||g||) goal progress bonus
    scorer_lambda: float = 0.2  # ep_score_weight: score = (1-l)*mm(dist) - l*mm(prog)
    shadow: bool = True  # fusion: run the goal-free shadow pass
    shadow_threshold: float = 1.0  # cond_threshold on the shadow rule's deviation; <= 0: blend with beta
    shadow_rule: ShadowRule = ShadowRule.CODE_GOAL_DEVIATION
    shadow_blend_beta: float = 0.0  # beta when shadow_threshold <= 0: output = beta*chosen + (1-beta)*shadow
    keep_denoise_steps: bool = False  # return every x_t for scrubbing


@dataclass(frozen=True)
class PlanResult:
    """The output of one `plan` call.

    Attributes:
        samples: (M, 8, 3) float32 every sampled trajectory, poses at 0.5..4 s.
        chosen_index: index into `samples` chosen by the trajectory scorer, or None when there is no goal to
            score against (goal source none: `chosen` is then the mean of the samples).
        chosen: (8, 3) float32 the scorer's pick.
        shadow: (8, 3) float32 mean of the goal-free samples, or None when shadow is off.
        shadow_samples: (M, 8, 3) float32 the goal-free samples (same start noise), or None when shadow is off.
        used_shadow: whether the output is the shadow trajectory.
        shadow_deviation: the shadow rule's deviation (code rule: ||shadow_end - goal|| / ||shadow_end||) that was
            compared with the threshold, or None.
        output: (8, 3) float32 the trajectory the planner outputs (chosen or shadow).
        output_reason: one line saying why `output` is what it is.
        goal_xy: (2,) float32 the goal that conditioned the samples, or None (goal source none).
        goal_source: where the goal came from.
        top_k_indices: (k,) int64 vocabulary indices averaged into a predicted goal, else empty.
        selection_scores: (M,) float32 per-sample score (lower is better; argmin is chosen); zeros without a goal.
        denoise_steps: (S+1, M, 8, 3) float32 decoded x_t at each step (x_0 first), or None.
        time_grid: (S+1,) float32 the shifted schedule tau_0..tau_S.
        params: the parameters that produced this result.
        timings_ms: stage name -> milliseconds (goal, flow, score, shadow_flow when run, total).
        reused_flows: the flows ("flow", "shadow_flow") taken from a FlowCache instead of integrated.
        goal_final_score: (N,) float32 the final goal score under `params`' weights (w1, theta, ep_point_weight),
            the one goal selection ranks, or None when the encoding has no goal scores. Computed for every goal
            source, so a viewer can draw the map the weights give even when the goal came from elsewhere.
        provisional: True for an early result of `GoalFlowPlanner.plan_progressive` made from the first
            `samples.shape[0]` of the `params.samples` rows of the seeded noise: its chosen trajectory, shadow and
            shadow decision may change when the full set is in. False for every complete result.
    """

    samples: np.ndarray
    chosen_index: int | None
    chosen: np.ndarray
    shadow: np.ndarray | None
    shadow_samples: np.ndarray | None
    used_shadow: bool
    shadow_deviation: float | None
    output: np.ndarray
    output_reason: str
    goal_xy: np.ndarray | None
    goal_source: GoalSource
    top_k_indices: np.ndarray
    selection_scores: np.ndarray
    denoise_steps: np.ndarray | None
    time_grid: np.ndarray
    params: PlanParams
    timings_ms: dict[str, float] = field(default_factory=dict)
    reused_flows: tuple[str, ...] = ()
    goal_final_score: np.ndarray | None = None
    provisional: bool = False

    @property
    def samples_shown(self) -> int:
        """How many of the `params.samples` samples this result holds."""
        return int(self.samples.shape[0])

    @property
    def stage_label(self) -> str:
        """One line for a viewer: "provisional: 8 of 128 samples" or "128 samples"."""
        if self.provisional:
            return f"provisional: {self.samples_shown} of {self.params.samples} samples"
        return f"{self.samples_shown} samples"
