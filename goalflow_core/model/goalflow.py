"""The two official GoalFlow models and the interactive planner facade.

Dimension letters: B batch, M samples, N vocabulary, A agent queries, D width, P = 12 trajectory tokens.

`GoalFlowTrajModel` (perception + perception decoder + flow denoiser) and `GoalFlowNaviModel` (perception + goal
scorer) have state-dict keys equal to the release's after stripping `agent._goalflow_model.`, in the same order.
To keep those flat keys while the denoiser and the goal head stay their own modules (`FlowDenoiser`,
`GoalScorerHead`), their children are registered directly on the model; the head object itself is kept as an
unregistered view. `GoalFlowPlanner` (encode once, plan many times) lives in `planner.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.encodings import pos2posemb2d
from goalflow_core.model.flow.denoiser import ConditionDropout, FlowDenoiser
from goalflow_core.model.flow.normalization import NUM_TRAJECTORY_TOKENS, normalize_trajectory
from goalflow_core.model.flow.path import PathSample, sample_path
from goalflow_core.model.goal import NUM_BEV_TOKENS, GoalScorerHead
from goalflow_core.model.perception import AgentHead, TransfuserBackbone, make_bev_downscale, make_bev_semantic_head
from goalflow_core.model.vocabulary import validate_vocabulary

STATUS_DIM = 8  # driving command (4) + velocity (2) + acceleration (2)
FLOW_LOSS_WEIGHT = 50.0  # trajectory_weight of the release's stage 2


def _adopt_children(parent: nn.Module, child: nn.Module, names: tuple[str, ...]) -> None:
    """Register `child`'s submodules `names` on `parent` (keys without a prefix, in this order)."""
    for name in names:
        parent.add_module(name, getattr(child, name))


def _decoder(d_model: int, heads: int, ffn: int, layers: int, dropout: float) -> nn.TransformerDecoder:
    layer = nn.TransformerDecoderLayer(
        d_model=d_model, nhead=heads, dim_feedforward=ffn, dropout=dropout, batch_first=True
    )
    return nn.TransformerDecoder(layer, layers)


@dataclass(frozen=True)
class TrajPerception:
    """What the traj model's perception part gives one batch.

    Attributes:
        bev_feature: (B, C5, 8, 8) fused LiDAR C5.
        bev_tokens: (B, 64, D) `_bev_downscale` output flattened (row-major over the 8 x 8 grid).
        bev_semantic_logits: (B, K, 128, 256).
        env_token: (B, D) F_env, the trajectory query of the perception decoder.
        agent_states: (B, A, 5) (x, y, heading, length, width), ego frame.
        agent_logits: (B, A).
    """

    bev_feature: torch.Tensor
    bev_tokens: torch.Tensor
    bev_semantic_logits: torch.Tensor
    env_token: torch.Tensor
    agent_states: torch.Tensor
    agent_logits: torch.Tensor


def _perception_trunk(model: nn.Module, config: GoalFlowConfig, backbone: nn.Module | None) -> None:
    """The modules both models start with: `_backbone`, `_bev_downscale`, `_bev_semantic_head`."""
    pc = config.perception
    model._backbone = TransfuserBackbone(pc) if backbone is None else backbone
    model._bev_downscale = make_bev_downscale(pc.c5_channels, config.d_model)
    model._bev_semantic_head = make_bev_semantic_head(
        pc.bev_features_channels, pc.num_bev_classes, pc.bev_semantic_size
    )


def _bev_tokens(model: nn.Module, camera: torch.Tensor, lidar: torch.Tensor):
    fused, topdown = model._backbone(camera, lidar)  # (B, C5, 8, 8), (B, 64, 64, 64)
    tokens = model._bev_downscale(fused).flatten(-2, -1).permute(0, 2, 1)  # (B, D, 8, 8) -> (B, 64, D)
    return fused, tokens, model._bev_semantic_head(topdown)  # logits (B, K, 128, 256)


class GoalFlowTrajModel(nn.Module):
    """Perception + trajectory planning (release `GoalFlowTrajModel`, 1233 keys at D = 1024).

    Args:
        config: the model configuration.
        backbone: an already built `_backbone` (tests inject small ones); None builds `TransfuserBackbone`.
    """

    def __init__(self, config: GoalFlowConfig, backbone: nn.Module | None = None) -> None:
        super().__init__()
        self.config = config
        D, dc = config.d_model, config.decoder
        _perception_trunk(self, config, backbone)
        self._keyval_embedding = nn.Embedding(NUM_BEV_TOKENS + 1, D)  # 8x8 BEV tokens + the status token
        self._query_embedding = nn.Embedding(1 + dc.num_agent_queries, D)  # trajectory query + agent queries
        self._status_encoding = nn.Linear(STATUS_DIM, D)
        self._tf_decoder = _decoder(D, dc.num_heads, dc.ffn_dim, dc.num_layers, dc.dropout)
        self._agent_head = AgentHead(D, dc.ffn_dim)
        denoiser = FlowDenoiser(D, config.denoiser)
        _adopt_children(self, denoiser, (
            "sigma_encoder", "sigma_proj_layer", "trajectory_encoder", "trajectory_time_embeddings",
            "type_embedding", "global_attention_layers", "decoder_mlp",
        ))
        self.__dict__["_denoiser_view"] = denoiser  # unregistered: its parameters are the adopted children above

    @property
    def denoiser(self) -> FlowDenoiser:
        """The velocity network (shares every parameter with this model)."""
        return self.__dict__["_denoiser_view"]

    def train(self, mode: bool = True) -> GoalFlowTrajModel:
        super().train(mode)
        self.denoiser.training = mode
        return self

    def perceive(self, camera: torch.Tensor, lidar: torch.Tensor, status: torch.Tensor) -> TrajPerception:
        """camera (B, 3, H, W) RGB [0, 1], lidar (B, 1, 256, 256), status (B, 8) -> TrajPerception."""
        fused, bev_tokens, semantic = _bev_tokens(self, camera, lidar)
        status_token = self._status_encoding(status)  # (B, D)
        keyval = torch.cat((bev_tokens, status_token[:, None]), dim=1) + self._keyval_embedding.weight[None]  # (B,65,D)
        query = self._query_embedding.weight[None].expand(camera.shape[0], -1, -1)  # (B, 1 + A, D)
        out = self._tf_decoder(query, keyval)  # (B, 1 + A, D)
        agents = self._agent_head(out[:, 1:])
        return TrajPerception(
            bev_feature=fused, bev_tokens=bev_tokens, bev_semantic_logits=semantic, env_token=out[:, 0],
            agent_states=agents["agent_states"], agent_logits=agents["agent_labels"],
        )

    def goal_token(self, goal_xy: torch.Tensor) -> torch.Tensor:
        """(B, 2) goal in metres, ego frame -> (B, D) F_goal = pos2posemb2d(goal, D / 2)."""
        return pos2posemb2d(goal_xy, self.config.d_model // 2)

    def conditions(self, env_token: torch.Tensor, goal_xy: torch.Tensor | None) -> torch.Tensor:
        """(B, D) F_env and (B, 2) goal (None: a zero goal token) -> (B, 2, D) [F_env, F_goal]."""
        goal = torch.zeros_like(env_token) if goal_xy is None else self.goal_token(goal_xy).to(env_token)
        return torch.stack((env_token, goal), dim=1)

    def flow_loss(
        self,
        env_token: torch.Tensor,
        goal_xy: torch.Tensor | None,
        future_poses: torch.Tensor,
        dropout: ConditionDropout = ConditionDropout.NONE,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, PathSample]:
        """Stage-2 loss: 50 * L1(v_theta(x_t, t), x_1 - x_0) over all elements.

        Args:
            env_token: (B, D).
            goal_xy: (B, 2) the goal token's point (release training: the ground-truth 4-s xy), or None.
            future_poses: (B, 11, 3) ground-truth poses at 0.5..5.5 s, ego frame (a 12th pose is dropped).
            dropout: condition dropout for this batch (the release draws one per batch).
            generator: for the noise and t.

        Returns:
            (loss (), the PathSample used).
        """
        poses = future_poses[:, : NUM_TRAJECTORY_TOKENS - 1]
        start = torch.zeros_like(poses[:, :1])
        x_1 = normalize_trajectory(torch.cat((start, poses), dim=1))  # (B, 12, 30)
        sample = sample_path(x_1, self.config.train_sigma, generator)
        v = self.denoiser(sample.x_t, sample.t, self.conditions(env_token, goal_xy), dropout)
        return FLOW_LOSS_WEIGHT * torch.nn.functional.l1_loss(v, sample.v_t), sample


@dataclass(frozen=True)
class NaviOutput:
    """Attributes:
    im_logits: (B, N) raw distance ("imitation") logits.
    dac_logits: (B, N) raw DAC logits.
    bev_semantic_logits: (B, K, 128, 256).
    bev_tokens: (B, 64, D).
    """

    im_logits: torch.Tensor
    dac_logits: torch.Tensor
    bev_semantic_logits: torch.Tensor
    bev_tokens: torch.Tensor


class GoalFlowNaviModel(nn.Module):
    """Perception + goal-point scorer (release `GoalFlowNaviModel`, 1184 keys at D = 1024).

    The vocabulary is a non-persistent buffer (the release keeps it as a numpy attribute, outside the state dict).
    """

    def __init__(
        self, config: GoalFlowConfig, vocabulary: np.ndarray | None = None, backbone: nn.Module | None = None
    ) -> None:
        super().__init__()
        self.config = config
        D = config.d_model
        _perception_trunk(self, config, backbone)
        head = GoalScorerHead(D, config.goal)
        _adopt_children(self, head, ("_keyval_embedding2",))
        self._query_embedding = nn.Embedding(1 + config.decoder.num_agent_queries, D)  # unused, as released
        self._status_encoding = nn.Linear(STATUS_DIM, D)
        _adopt_children(self, head, ("_tf_decoder2", "_voc_decoder", "voc_mlp", "_im_mlp", "_dac_mlp"))
        self.__dict__["_head_view"] = head
        n = config.goal.vocabulary_size
        points = np.zeros((n, 3), np.float32) if vocabulary is None else validate_vocabulary(vocabulary, "navi", n)
        self.register_buffer("vocabulary", torch.from_numpy(points), persistent=False)

    @property
    def head(self) -> GoalScorerHead:
        return self.__dict__["_head_view"]

    def train(self, mode: bool = True) -> GoalFlowNaviModel:
        super().train(mode)
        self.head.training = mode
        return self

    def set_vocabulary(self, vocabulary: np.ndarray) -> None:
        """Replace the (N, 3) vocabulary (N must equal config.goal.vocabulary_size)."""
        points = validate_vocabulary(vocabulary, "navi", self.config.goal.vocabulary_size)
        self.vocabulary = torch.from_numpy(points).to(self.vocabulary.device)

    def perceive(self, camera: torch.Tensor, lidar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The navi model's own perception trunk: -> bev_tokens (B, 64, D), bev_semantic_logits (B, K, 128, 256)."""
        _, bev_tokens, semantic = _bev_tokens(self, camera, lidar)
        return bev_tokens, semantic

    def forward(self, camera: torch.Tensor, lidar: torch.Tensor, status: torch.Tensor) -> NaviOutput:
        """camera (B, 3, H, W), lidar (B, 1, 256, 256), status (B, 8) -> per-vocabulary logits."""
        bev_tokens, semantic = self.perceive(camera, lidar)
        im, dac = self.head(bev_tokens, self._status_encoding(status), self.vocabulary)
        return NaviOutput(im_logits=im, dac_logits=dac, bev_semantic_logits=semantic, bev_tokens=bev_tokens)

