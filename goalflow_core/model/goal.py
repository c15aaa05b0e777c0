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
from goalflow_core.model.vocabulary_cache import ComputeContext, VocabularyDecoderCache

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


class SdpaDecoderLayer(nn.TransformerDecoderLayer):
    """`nn.TransformerDecoderLayer` (same parameters, same keys) whose self-attention always takes the
    `scaled_dot_product_attention` path of `F.multi_head_attention_forward`.

    Without a gradient, `nn.MultiheadAttention` sends self-attention to its fused `_native_multi_head_attention`
    instead, which on the CPU is ~1.6x slower over 8192 tokens at D = 1024 and differs from the SDPA path by ~2e-8
    per layer (float rounding; `benchmarks/bench_goal_scores.py`). The SDPA path is also what training computes, so
    inference and training now run the same kernels. `native_self_attention = True` restores the fused path.
    """

    native_self_attention: bool = False

    def _sa_block(
        self, x: torch.Tensor, attn_mask: torch.Tensor | None, key_padding_mask: torch.Tensor | None,
        is_causal: bool = False,
    ) -> torch.Tensor:
        attn = self.self_attn
        if self.native_self_attention or not attn.batch_first or not attn._qkv_same_embed_dim or x.is_nested:
            return super()._sa_block(x, attn_mask, key_padding_mask, is_causal)
        seq_first = x.transpose(0, 1)  # (N, B, D): the layout F.multi_head_attention_forward takes
        out, _ = F.multi_head_attention_forward(
            seq_first, seq_first, seq_first, attn.embed_dim, attn.num_heads, attn.in_proj_weight, attn.in_proj_bias,
            attn.bias_k, attn.bias_v, attn.add_zero_attn, attn.dropout, attn.out_proj.weight, attn.out_proj.bias,
            training=attn.training, key_padding_mask=key_padding_mask, need_weights=False, attn_mask=attn_mask,
            is_causal=is_causal,
        )
        return self.dropout1(out.transpose(0, 1))


def _decoder(d_model: int, cfg: GoalModuleConfig) -> nn.TransformerDecoder:
    layer = SdpaDecoderLayer(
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

    `voc_decoder(E, E)` does not depend on the scene: it runs once at batch 1 and is broadcast over the batch, and
    without a gradient it comes from `vocabulary_cache` (see `vocabulary_cache`; exact, in memory by default).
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
        self.vocabulary_cache = VocabularyDecoderCache()

    def set_native_self_attention(self, native: bool) -> None:
        """Run the decoders' self-attention on torch's fused path (True) or the SDPA path (False, the default)."""
        for decoder in (self._voc_decoder, self._tf_decoder2):
            for layer in decoder.layers:
                layer.native_self_attention = native

    def _attention_path(self) -> str:
        return "native" if self._voc_decoder.layers[0].native_self_attention else "sdpa"

    def vocabulary_context(self, vocabulary: torch.Tensor, dtype: torch.dtype) -> ComputeContext:
        return ComputeContext.current(dtype, vocabulary.device, self._attention_path())

    def can_use_vocabulary_cache(self) -> bool:
        """Only without a gradient and in eval mode (training needs the gradients through `_voc_decoder`)."""
        return not torch.is_grad_enabled() and not self._voc_decoder.training

    def cached_vocabulary_query(self, vocabulary: torch.Tensor, dtype: torch.dtype) -> torch.Tensor | None:
        """The cached (1, N, D) `voc_decoder(E, E)`, or None when absent or not usable now."""
        if not self.can_use_vocabulary_cache():
            return None
        return self.vocabulary_cache.lookup(self._voc_decoder, vocabulary, self.vocabulary_context(vocabulary, dtype))

    def vocabulary_query(self, vocabulary: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """(1, N, D) voc_decoder(E, E) for vocabulary (N, 3): from the cache when usable, else computed (and then
        stored when usable)."""
        cached = self.cached_vocabulary_query(vocabulary, dtype)
        if cached is not None:
            return cached
        emb = pos2posemb2d(vocabulary, self.d_model // 2)[None].to(dtype)  # (1, N, D)
        out = self._voc_decoder(emb, emb)
        if self.can_use_vocabulary_cache():
            self.vocabulary_cache.store(self._voc_decoder, vocabulary, self.vocabulary_context(vocabulary, dtype), out)
        return out

    def score(
        self, vocabulary_query: torch.Tensor, bev_tokens: torch.Tensor, status_encoding: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The scene part: vocabulary_query (1, N, D), bev_tokens (B, 64, D), status_encoding (B, D) -> im, dac (B, N).
        """
        query = vocabulary_query + status_encoding[:, None]  # (B, N, D)
        keyval = bev_tokens + self._keyval_embedding2.weight[None]  # (B, 64, D)
        out = self._tf_decoder2(query, keyval)  # (B, N, D)
        return self._im_mlp(out).squeeze(-1), self._dac_mlp(out).squeeze(-1)  # (B, N) each

    def forward(
        self, bev_tokens: torch.Tensor, status_encoding: torch.Tensor, vocabulary: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """bev_tokens (B, 64, D), status_encoding (B, D), vocabulary (N, 3) -> im, dac logits, each (B, N)."""
        return self.score(self.vocabulary_query(vocabulary, bev_tokens.dtype), bev_tokens, status_encoding)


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
