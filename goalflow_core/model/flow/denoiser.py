"""The official flow denoiser (MT:86-111, 420-499; diffusion_es.py ParallelAttentionLayer; MHA).

Dimension letters: B rows (scenes x samples), L = 14 tokens (2 condition + 12 trajectory), P = 12, C = 30, D width,
H heads, Dh = D / H.

Token layout: [F_env (type 0), F_goal (type 2), x_t tokens 0..11 (type 1)].

The release's quirks are reproduced by default, each behind a named `DenoiserConfig` flag:
- `attention_mask`: the bool mask |i - j| > 1 is *added* (+1.0) to the logits (MHA:395-397), it masks nothing;
- `rotary_full_width`: rotary PE on the full D of q and k before the head split (so head h sees only frequencies
  [h Dh/2, (h+1) Dh/2)); it is applied after the 1/sqrt(Dh) scaling, which commutes with a rotation;
- `type_embedding_on_value`: the type ("semantic position") embedding is added to q and k only;
- time: SinusoidalPosEmb(t) on t in [0, 1] -> MLP, concatenated to every token, then Linear(2D -> D)
  (`sigma_proj_layer`; folded into the first layer's projection, see `FlowDenoiser._first_layer_input`);
- `force_dropout_zeroes_trajectory`: force dropout zeroes all 14 tokens, x_t included (MT:460-462);
- `goal_dropout_zeroes_type_embedding`: goal dropout ("navi dropout") zeroes the goal token only and keeps its type
  embedding;
- `time_conditioning`: concatenate-then-project (release) or add.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import torch
import torch.nn.functional as F
from torch import nn

from goalflow_core.model.encodings import RotaryPositionEncoding, SinusoidalPosEmb
from goalflow_core.model.flow.normalization import NUM_TRAJECTORY_TOKENS, TOKEN_DIM

SCENE_TYPE_ID = 0
TRAJECTORY_TYPE_ID = 1
GOAL_TYPE_ID = 2
NUM_CONDITION_TOKENS = 2
NUM_TYPE_EMBEDDINGS = 30  # the release allocates 30 rows and uses 3


class AttentionMaskMode(StrEnum):
    """How the |i - j| > 1 band mask enters the attention logits."""

    ADD_ONE_FAR = "add_one_far"  # release: +1.0 on non-adjacent pairs (a bool mask added to float logits)
    BAND_ONLY = "band_only"  # what the code probably meant: attend only to |i - j| <= 1
    NONE = "none"


class TimeConditioning(StrEnum):
    """How the time embedding enters the tokens."""

    CONCAT_PROJECT = "concat_project"  # release: cat(token, time) -> sigma_proj_layer Linear(2D -> D)
    ADD = "add"  # common alternative: token + time (sigma_proj_layer unused but kept for the keys)


@dataclass(frozen=True)
class DenoiserConfig:
    """The velocity network's shape and quirk switches (defaults = release, except the width given separately)."""

    num_layers: int = 8
    num_heads: int = 8
    ffn_dim: int = 1024  # hard-coded in ParallelAttentionLayer, independent of D
    dropout: float = 0.1
    attention_mask: AttentionMaskMode = AttentionMaskMode.ADD_ONE_FAR
    rotary_full_width: bool = True  # False: rotary per head on Dh (standard RoPE)
    type_embedding_on_value: bool = False
    force_dropout_zeroes_trajectory: bool = True  # False: force dropout zeroes the 2 condition tokens only
    goal_dropout_zeroes_type_embedding: bool = False  # True: goal dropout also hides the goal token's type embedding
    time_conditioning: TimeConditioning = TimeConditioning.CONCAT_PROJECT


class ConditionDropout(StrEnum):
    """Which conditions a denoiser call hides (training draws one per batch, MT:272-286)."""

    NONE = "none"
    GOAL = "goal"  # release `navi_dropout`
    FORCE = "force"  # release `force_dropout`


def attention_bias(num_tokens: int, mode: AttentionMaskMode, device: torch.device) -> torch.Tensor | None:
    """(L, L) float bias added to the attention logits, or None.

    ADD_ONE_FAR: 1.0 where |i - j| > 1 (the release's bool mask, added); BAND_ONLY: -inf there.
    """
    idx = torch.arange(num_tokens, device=device)
    far = (idx[None, :] - idx[:, None]).abs() > 1  # (L, L)
    if mode is AttentionMaskMode.ADD_ONE_FAR:
        return far.float()
    if mode is AttentionMaskMode.BAND_ONLY:
        return torch.zeros(num_tokens, num_tokens, device=device).masked_fill(far, float("-inf"))
    return None


class CustomSelfAttention(nn.Module):
    """MultiheadCustomAttention restricted to what the denoiser uses: self-attention with rotary PE.

    Keys match nn.MultiheadAttention: in_proj_weight (3D, D), in_proj_bias (3D), out_proj.
    """

    def __init__(self, d_model: int, num_heads: int, dropout: float, rotary_full_width: bool) -> None:
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"d_model {d_model} is not divisible by {num_heads} heads")
        self.num_heads = num_heads
        self.dropout = dropout
        self.rotary_full_width = rotary_full_width
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.in_proj_bias)
        nn.init.zeros_(self.out_proj.bias)

    def type_projection(self, type_embedding: torch.Tensor, on_value: bool) -> torch.Tensor:
        """(..., L, D) type embedding -> (..., L, 3D) its share of [q | k | v] (no bias).

        The release projects q, k from seq + type and v from seq (from seq + type when `on_value`). The type term
        depends on the position only, so it is projected for the L positions instead of added to all B L tokens.
        """
        terms = F.linear(type_embedding, self.in_proj_weight)
        if on_value:
            return terms
        D = type_embedding.shape[-1]
        return torch.cat((terms[..., : 2 * D], torch.zeros_like(terms[..., 2 * D :])), dim=-1)

    def forward(
        self,
        seq: torch.Tensor,
        rotary_phases: torch.Tensor,
        bias: torch.Tensor | None,
        type_qkv: torch.Tensor | None = None,
        query_start: int = 0,
        projected: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Self-attention over (B, L, D) tokens -> (B, L - query_start, D).

        Args:
            seq: (B, L, D) the layer input.
            rotary_phases: (L, D/2) complex, `RotaryPositionEncoding.phases`.
            bias: (L, L) additive float logits bias, or None.
            type_qkv: (..., L, 3D) `type_projection`, added to the projection; None: no type term.
            query_start: only queries query_start.. are computed (keys and values are all L tokens).
            projected: (B, L, 3D) the in-projection [q | k | v] when the caller already has it (seq is then unused).
        """
        if projected is None:
            projected = F.linear(seq, self.in_proj_weight, self.in_proj_bias)
            if type_qkv is not None:
                projected = projected.add_(type_qkv)
        B, L, D3 = projected.shape
        D = D3 // 3
        H, Dh = self.num_heads, D // self.num_heads
        qk = rotate_qk_into_heads(projected[..., : 2 * D], rotary_phases, H, self.rotary_full_width)  # (2, BH, L, Dh)
        v = projected[..., 2 * D :].reshape(B, L, H, Dh).transpose(1, 2).reshape(B * H, L, Dh)  # (BH, L, Dh)
        q = qk[0, :, query_start:]  # (BH, Lq, Dh)
        Lq = L - query_start
        # 1/sqrt(Dh) after the rotation (a rotation commutes with scaling); the release adds its bias here too
        scale = 1.0 / math.sqrt(Dh)
        if bias is None:
            logits = torch.bmm(q, qk[1].transpose(1, 2)) * scale  # (BH, Lq, L)
        else:
            logits = torch.baddbmm(bias[query_start:].to(qk.dtype), q, qk[1].transpose(1, 2), alpha=scale)
        weights = F.dropout(_softmax_last_dim(logits), self.dropout, self.training)
        out = torch.bmm(weights, v).view(B, H, Lq, Dh).transpose(1, 2).reshape(B, Lq, D)  # (B, Lq, D)
        return self.out_proj(out)


def rotate_qk_into_heads(
    qk: torch.Tensor, rotary_phases: torch.Tensor, num_heads: int, full_width: bool
) -> torch.Tensor:
    """Rotary PE on q and k, written straight into the head-split layout the attention products need.

    Args:
        qk: (B, L, 2D) [q | k], last dim contiguous.
        rotary_phases: (L, D/2) complex e^(i angle) per pair (`RotaryPositionEncoding.phases`).
        num_heads: H.
        full_width: rotate over all D before the head split (release), else per head on Dh with its first Dh/2
            frequencies (standard RoPE).

    Returns:
        (2, B H, L, Dh): q then k, each head's (L, Dh) block contiguous.

    Pair (x0, x1) is the complex x0 + i x1, so `apply_rotary` (x cos + rot(x) sin) is one complex product; writing it
    into a head-major buffer saves the copy a transpose would make (this runs twice per layer per denoiser pass).
    """
    B, L, D2 = qk.shape
    D, H = D2 // 2, num_heads
    Dh = D // H
    real = qk.to(torch.promote_types(qk.dtype, torch.float32))  # complex views need float32/64
    pairs = torch.view_as_complex(real.reshape(B, L, 2, H, Dh // 2, 2))  # (B, L, 2, H, Dh/2)
    phases = rotary_phases.view(L, 1, H, Dh // 2) if full_width else rotary_phases[:, None, None, : Dh // 2]
    phases = phases.to(pairs.dtype)
    if torch.is_grad_enabled() and qk.requires_grad:  # out= has no autograd: same values, one more copy
        heads = (pairs * phases).permute(2, 0, 3, 1, 4).contiguous()
    else:
        heads = torch.empty(2, B, H, L, Dh // 2, dtype=pairs.dtype, device=qk.device)
        torch.mul(pairs, phases, out=heads.permute(1, 3, 0, 2, 4))
    return torch.view_as_real(heads).view(2, B * H, L, Dh).to(qk.dtype)


def _softmax_last_dim(logits: torch.Tensor) -> torch.Tensor:
    """Numerically stable softmax over the last dim, written out.

    Same values as torch.softmax (to float rounding), but CPU torch's softmax kernel is ~5x slower than these three
    elementwise/reduction ops for rows of 14 logits, and this is the hottest op of a re-plan.
    """
    e = (logits - logits.amax(dim=-1, keepdim=True)).exp()
    return e / e.sum(dim=-1, keepdim=True)


class ParallelAttentionLayer(nn.Module):
    """Post-norm self-attention + FFN block with the release's key names (sa1, norm_1, ffn_12, norm_122)."""

    def __init__(self, d_model: int, cfg: DenoiserConfig) -> None:
        super().__init__()
        self.type_embedding_on_value = cfg.type_embedding_on_value
        self.sa1 = CustomSelfAttention(d_model, cfg.num_heads, cfg.dropout, cfg.rotary_full_width)
        self.dropout_1 = nn.Dropout(cfg.dropout)
        self.norm_1 = nn.LayerNorm(d_model)
        self.ffn_12 = nn.Sequential(
            nn.Linear(d_model, cfg.ffn_dim), nn.ReLU(), nn.Dropout(cfg.dropout),
            nn.Linear(cfg.ffn_dim, d_model), nn.Dropout(cfg.dropout),
        )
        self.norm_122 = nn.LayerNorm(d_model)

    def forward(
        self,
        seq: torch.Tensor,
        type_embedding: torch.Tensor,
        rotary_phases: torch.Tensor,
        mask: torch.Tensor | None,
        projected: torch.Tensor | None = None,
        query_start: int = 0,
    ) -> torch.Tensor:
        """seq: (B, L, D); type_embedding: (L, D) or (B, L, D); rotary_phases: (L, D/2) complex.

        projected: the (B, L, 3D) in-projection when the caller already has it (the denoiser's first layer);
        query_start: skip the outputs of tokens before it (the last layer: only the trajectory tokens are decoded).

        Returns:
            (B, L - query_start, D).
        """
        type_qkv = None
        if projected is None:
            type_qkv = self.sa1.type_projection(type_embedding, self.type_embedding_on_value)
        attended = self.sa1(seq, rotary_phases, mask, type_qkv, query_start, projected)
        seq = self.norm_1(seq[:, query_start:] + self.dropout_1(attended))
        return self.norm_122(seq + self.ffn_12(seq))


class FlowDenoiser(nn.Module):
    """v_theta(x_t, t, [F_env, F_goal]) in normalised trajectory space.

    Submodule names equal the release's top-level traj-model keys, so `GoalFlowTrajModel` registers these children
    directly (no prefix).
    """

    def __init__(self, d_model: int, cfg: DenoiserConfig) -> None:
        super().__init__()
        self.d_model = d_model
        self.cfg = cfg
        self.sigma_encoder = nn.Sequential(
            SinusoidalPosEmb(d_model), nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, d_model)
        )
        self.sigma_proj_layer = nn.Linear(2 * d_model, d_model)
        self.trajectory_encoder = nn.Linear(TOKEN_DIM, d_model)
        self.trajectory_time_embeddings = RotaryPositionEncoding(d_model)
        self.type_embedding = nn.Embedding(NUM_TYPE_EMBEDDINGS, d_model)
        self.global_attention_layers = nn.ModuleList(
            ParallelAttentionLayer(d_model, cfg) for _ in range(cfg.num_layers)
        )
        self.decoder_mlp = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, TOKEN_DIM))

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        conditions: torch.Tensor,
        dropout: ConditionDropout = ConditionDropout.NONE,
    ) -> torch.Tensor:
        """Predict the velocity.

        Args:
            x_t: (B, 12, 30) current state.
            t: () or (B,) time in [0, 1] (the release divides its step index by infer_steps to get this).
            conditions: (B, 2, D) [F_env, F_goal], or (1, 2, D) shared by all rows (computed once);
                F_goal = pos2posemb2d(goal_xy, D/2).
            dropout: which conditions to hide.

        Returns:
            (B, 12, 30) velocity v_t.
        """
        B, P, C = x_t.shape
        dropout = ConditionDropout(dropout)
        if (
            (P, C) != (NUM_TRAJECTORY_TOKENS, TOKEN_DIM)
            or conditions.shape[1:] != (NUM_CONDITION_TOKENS, self.d_model)
            or conditions.shape[0] not in (1, B)
        ):
            raise ValueError(f"denoiser got x_t {tuple(x_t.shape)} and conditions {tuple(conditions.shape)}")
        device = x_t.device
        if dropout is ConditionDropout.GOAL:
            conditions = torch.cat((conditions[:, :1], torch.zeros_like(conditions[:, 1:])), dim=1)
        elif dropout is ConditionDropout.FORCE:
            conditions = conditions * 0
        type_ids = torch.tensor(
            [SCENE_TYPE_ID, GOAL_TYPE_ID] + [TRAJECTORY_TYPE_ID] * NUM_TRAJECTORY_TOKENS, device=device
        )
        type_embedding = self.type_embedding(type_ids)  # (14, D)
        if dropout is ConditionDropout.GOAL and self.cfg.goal_dropout_zeroes_type_embedding:
            keep = torch.ones(type_ids.shape[0], 1, device=device)
            keep[1] = 0.0
            type_embedding = type_embedding * keep  # goal row zeroed
        time = self.sigma_encoder(t.reshape(-1).float())  # (B, D), or (1, D) for one shared time

        # x_t with two zero rows where the condition tokens go: the first layer's input is then one affine map of it
        x_padded = F.pad(x_t, (0, 0, NUM_CONDITION_TOKENS, 0))  # (B, 14, 30)
        input_weight, input_const = self._first_layer_input(conditions, time, dropout)
        seq = F.linear(x_padded, input_weight).add_(input_const)  # (B, 14, D)
        L = seq.shape[1]
        phases = self.trajectory_time_embeddings.phases(torch.arange(L, device=device))  # (L, D/2) complex
        mask = attention_bias(L, self.cfg.attention_mask, device)
        layers = list(self.global_attention_layers)
        for index, layer in enumerate(layers):
            projected = None
            if index == 0:
                projected = self._first_layer_projection(layer, x_padded, input_weight, input_const, type_embedding)
            last = index == len(layers) - 1
            seq = layer(seq, type_embedding, phases, mask, projected, NUM_CONDITION_TOKENS if last else 0)
        return self.decoder_mlp(seq[:, -NUM_TRAJECTORY_TOKENS:])  # (B, 12, 30)

    def _first_layer_input(
        self, conditions: torch.Tensor, time: torch.Tensor, dropout: ConditionDropout
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The first layer's input sequence as an affine map of the padded x_t: seq = x_padded W^T + const.

        The release builds tokens = [conditions, trajectory_encoder(x_t)] and, per token, sigma_proj_layer(cat(token,
        time)) = W_tok token + (W_time time + b). Both maps are linear, so the trajectory rows are
        (W_tok W_enc) x_t + (W_tok b_enc + W_time time + b) and the condition rows (x_padded's zero rows) are constants:
        same maths, summed in a different order.

        Args:
            conditions: (1 or B, 2, D) after condition dropout.
            time: (1 or B, D) sigma_encoder(t).

        Returns:
            weight (D, 30) and const (1 or B, 14, D).
        """
        w_enc, b_enc = self.trajectory_encoder.weight, self.trajectory_encoder.bias
        if dropout is ConditionDropout.FORCE and self.cfg.force_dropout_zeroes_trajectory:
            w_enc, b_enc = w_enc * 0, b_enc * 0  # release: force dropout zeroes x_t's tokens too
        if self.cfg.time_conditioning is TimeConditioning.ADD:
            weight, cond_rows, traj_row = w_enc, conditions + time[:, None], b_enc + time
        else:
            w = self.sigma_proj_layer.weight
            w_tok = w[:, : self.d_model]
            time_term = F.linear(time, w[:, self.d_model :], self.sigma_proj_layer.bias)  # (1 or B, D)
            weight = w_tok @ w_enc
            cond_rows = F.linear(conditions, w_tok) + time_term[:, None]  # (1 or B, 2, D)
            traj_row = F.linear(b_enc, w_tok) + time_term  # (1 or B, D)
        rows = max(cond_rows.shape[0], traj_row.shape[0])
        traj_rows = traj_row[:, None].expand(rows, NUM_TRAJECTORY_TOKENS, -1)
        return weight, torch.cat((cond_rows.expand(rows, -1, -1), traj_rows), dim=1)

    def _first_layer_projection(
        self,
        layer: ParallelAttentionLayer,
        x_padded: torch.Tensor,
        input_weight: torch.Tensor,
        input_const: torch.Tensor,
        type_embedding: torch.Tensor,
    ) -> torch.Tensor:
        """The first layer's (B, 14, 3D) in-projection [q | k | v] straight from the padded x_t.

        W_qkv (seq + type) + b of an affine seq is affine too: one (3D x 30) product of x_t plus a (1 or B, 14, 3D)
        constant, instead of two D-wide products per token.
        """
        sa = layer.sa1
        type_qkv = sa.type_projection(type_embedding, layer.type_embedding_on_value)  # (14, 3D)
        const = F.linear(input_const, sa.in_proj_weight, sa.in_proj_bias) + type_qkv  # (1 or B, 14, 3D)
        return F.linear(x_padded, sa.in_proj_weight @ input_weight).add_(const)
