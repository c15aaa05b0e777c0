"""Goal-point module: the navi scorer decoder (MN:59-93, 109-165), the final goal score and goal selection
(MT:206-235), and the goal losses (MN:168-185).

Dimension letters: B batch, N vocabulary points, T = 64 BEV tokens, D width.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from goalflow_core.model.encodings import pos2posemb2d

DISTANCE_LOG_WEIGHT = 0.1  # w1, hard-coded in the release
LOG_EPS = 1e-7  # inside log(softmax) / log(sigmoid) of the final score
LOSS_EPS = 1e-6  # inside the logs of the losses
NUM_BEV_TOKENS = 64  # 8 x 8 C5 grid


@dataclass(frozen=True)
class GoalModuleConfig:
    """The scorer decoder: every decoder layer is nn.TransformerDecoderLayer (post-norm, ReLU, batch_first)."""

    num_heads: int = 8
    ffn_dim: int = 1024
    num_layers: int = 3
    dropout: float = 0.0
    vocabulary_size: int = 8192


def _decoder(d_model: int, cfg: GoalModuleConfig) -> nn.TransformerDecoder:
    layer = nn.TransformerDecoderLayer(
        d_model=d_model, nhead=cfg.num_heads, dim_feedforward=cfg.ffn_dim, dropout=cfg.dropout, batch_first=True
    )
    # TransformerDecoder deep-copies the layer, so the two decoders below get independent weights (as released)
    return nn.TransformerDecoder(layer, cfg.num_layers)


def _score_mlp(d_model: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_model, d_model // 2), nn.ReLU(), nn.Linear(d_model // 2, 1))


class GoalScorerHead(nn.Module):
    """Scores every vocabulary point from the BEV tokens and the ego status encoding.

    query = voc_decoder(E, E) + status, E = pos2posemb2d(vocabulary); out = tf_decoder2(query, bev + keyval_emb2);
    logits = im_mlp(out), dac_mlp(out). `voc_mlp` exists in the release but is unused (kept for the keys).
    Child names are the release's top-level navi-model keys; `GoalFlowNaviModel` registers them without a prefix.
    """

    def __init__(self, d_model: int, cfg: GoalModuleConfig) -> None:
        super().__init__()
        self.d_model = d_model
        self._keyval_embedding2 = nn.Embedding(NUM_BEV_TOKENS, d_model)
        self._tf_decoder2 = _decoder(d_model, cfg)
        self._voc_decoder = _decoder(d_model, cfg)
        self.voc_mlp = nn.Sequential(nn.Linear(3, d_model), nn.ReLU(), nn.Linear(d_model, d_model))
        self._im_mlp = _score_mlp(d_model)
        self._dac_mlp = _score_mlp(d_model)

    def forward(
        self, bev_tokens: torch.Tensor, status_encoding: torch.Tensor, vocabulary: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """bev_tokens (B, 64, D), status_encoding (B, D), vocabulary (N, 3) -> im, dac logits, each (B, N)."""
        B = bev_tokens.shape[0]
        emb = pos2posemb2d(vocabulary, self.d_model // 2)[None].expand(B, -1, -1).to(bev_tokens.dtype)  # (B, N, D)
        query = self._voc_decoder(emb, emb) + status_encoding[:, None]  # (B, N, D)
        keyval = bev_tokens + self._keyval_embedding2.weight[None]  # (B, 64, D)
        out = self._tf_decoder2(query, keyval)  # (B, N, D)
        return self._im_mlp(out).squeeze(-1), self._dac_mlp(out).squeeze(-1)  # (B, N) each


def distance_log_score(im_logits: torch.Tensor) -> torch.Tensor:
    """log(softmax(im) + 1e-7) over the last axis (the distance score delta_dis in log space)."""
    return torch.log(F.softmax(im_logits.float(), dim=-1) + LOG_EPS)


def dac_log_score(dac_logits: torch.Tensor) -> torch.Tensor:
    """log(sigmoid(dac) + 1e-7)."""
    return torch.log(torch.sigmoid(dac_logits.float()) + LOG_EPS)


def progress_bonus(vocabulary: torch.Tensor) -> torch.Tensor:
    """minmax(||g_xy||) over the vocabulary: (N,) in [0, 1], 1 = the farthest point (scene independent)."""
    dist = torch.linalg.vector_norm(vocabulary[..., :2].float(), dim=-1)
    return (dist - dist.min()) / (dist.max() - dist.min())


def final_goal_score(
    im_logits: torch.Tensor,
    dac_logits: torch.Tensor,
    vocabulary: torch.Tensor,
    w1: float = DISTANCE_LOG_WEIGHT,
    theta: float = 4.5,
    ep_point_weight: float = 0.5,
) -> torch.Tensor:
    """w1 log softmax(im) + theta log sigmoid(dac) [+ ep_point_weight minmax(||g||)]: (..., N) from (..., N) logits."""
    score = w1 * distance_log_score(im_logits) + theta * dac_log_score(dac_logits)
    if ep_point_weight > 0:
        score = score + ep_point_weight * progress_bonus(vocabulary)
    return score


def select_goal(final: torch.Tensor, vocabulary: torch.Tensor, top_k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean xy of the top-k vocabulary points: final (N,), vocabulary (N, 3) -> goal (2,), indices (k,) best first."""
    if not 1 <= top_k <= final.shape[-1]:
        raise ValueError(f"top_k must be in [1, {final.shape[-1]}], got {top_k}")
    indices = torch.topk(final, top_k).indices  # (k,)
    return vocabulary[indices].float().mean(0)[:2], indices


def imitation_target(gt_goal: torch.Tensor, vocabulary: torch.Tensor) -> torch.Tensor:
    """softmax(-||g_gt - g_i||^2) with the *squared* 3-D distance (heading included), as the code (not eq. 3).

    gt_goal (B, 3), vocabulary (N, 3) -> (B, N).
    """
    d2 = ((gt_goal[:, None, :] - vocabulary[None]) ** 2).sum(-1)  # (B, N)
    return F.softmax(-d2, dim=-1)


def imitation_loss(im_logits: torch.Tensor, gt_goal: torch.Tensor, vocabulary: torch.Tensor) -> torch.Tensor:
    """-sum_i y_i log(softmax(im)_i + 1e-6), mean over the batch. im_logits (B, N)."""
    target = imitation_target(gt_goal, vocabulary)
    return -(target * torch.log(F.softmax(im_logits, dim=-1) + LOSS_EPS)).sum(-1).mean()


def dac_loss(dac_logits: torch.Tensor, dac_labels: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy with +1e-6 inside the logs, *summed* over the N points, mean over the batch."""
    p = torch.sigmoid(dac_logits)
    per_point = -(dac_labels * torch.log(p + LOSS_EPS) + (1 - dac_labels) * torch.log(1 - p + LOSS_EPS))
    return per_point.sum(-1).mean()
