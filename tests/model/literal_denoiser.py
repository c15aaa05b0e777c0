"""The release's flow denoiser forward written out token by token: the reference the fast forward is tested against.

`FlowDenoiser.forward` folds the input projections into the first layer, projects type embeddings per position and
skips the last layer's condition outputs; this function does none of that, so it reads like the release
(navsim/agents/goalflow MT:420-499) and is the baseline of `benchmarks/bench_model.py`.
"""

from __future__ import annotations

import math

import torch

from goalflow_core.model.encodings import RotaryPositionEncoding, apply_rotary
from goalflow_core.model.flow.denoiser import (
    ConditionDropout,
    FlowDenoiser,
    TimeConditioning,
    attention_bias,
)


def literal_release_forward(
    net: FlowDenoiser, x_t: torch.Tensor, t: torch.Tensor, conditions: torch.Tensor, dropout: ConditionDropout
) -> torch.Tensor:
    """The release's forward written out token by token (MT:420-499), no algebraic shortcuts."""
    cfg, B = net.cfg, x_t.shape[0]
    conditions = conditions.expand(B, -1, -1).clone()
    if dropout is ConditionDropout.GOAL:
        conditions[:, 1] = 0
    tokens = torch.cat((conditions, net.trajectory_encoder(x_t)), dim=1)  # (B, 14, D)
    if dropout is ConditionDropout.FORCE:
        if cfg.force_dropout_zeroes_trajectory:
            tokens = tokens * 0
        else:
            tokens[:, :2] = 0
    type_embedding = net.type_embedding(torch.tensor([0, 2] + [1] * 12, device=x_t.device))[None].repeat(B, 1, 1)
    if dropout is ConditionDropout.GOAL and cfg.goal_dropout_zeroes_type_embedding:
        type_embedding[:, 1] = 0
    time = net.sigma_encoder(t.reshape(-1).float()).expand(B, -1)[:, None].expand(-1, 14, -1)  # (B, 14, D)
    if cfg.time_conditioning is TimeConditioning.ADD:
        seq = tokens + time
    else:
        seq = net.sigma_proj_layer(torch.cat((tokens, time), dim=-1))
    D = net.d_model
    cos, sin = RotaryPositionEncoding(D)(torch.arange(14, device=x_t.device))
    bias = attention_bias(14, cfg.attention_mask, x_t.device)
    for layer in net.global_attention_layers:
        sa, H = layer.sa1, cfg.num_heads
        qk_in = seq + type_embedding
        v_in = qk_in if cfg.type_embedding_on_value else seq
        w_q, w_k, w_v = sa.in_proj_weight.chunk(3)
        b_q, b_k, b_v = sa.in_proj_bias.chunk(3)
        q, k, v = qk_in @ w_q.T + b_q, qk_in @ w_k.T + b_k, v_in @ w_v.T + b_v
        if cfg.rotary_full_width:
            q, k = apply_rotary(q, cos, sin), apply_rotary(k, cos, sin)
        heads = []
        for h in range(H):
            part = slice(h * D // H, (h + 1) * D // H)
            qh, kh = q[..., part], k[..., part]
            if not cfg.rotary_full_width:
                head_cos, head_sin = cos[:, : D // H], sin[:, : D // H]
                qh, kh = apply_rotary(qh, head_cos, head_sin), apply_rotary(kh, head_cos, head_sin)
            logits = qh @ kh.transpose(1, 2) / math.sqrt(D // H)
            heads.append(torch.softmax(logits if bias is None else logits + bias, dim=-1) @ v[..., part])
        seq = layer.norm_1(seq + sa.out_proj(torch.cat(heads, dim=-1)))
        seq = layer.norm_122(seq + layer.ffn_12(seq))
    return net.decoder_mlp(seq[:, 2:])
