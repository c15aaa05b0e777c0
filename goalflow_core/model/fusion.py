"""TransFuser GPT fusion block (V99 `GPT`, `Block`, `SelfAttention`), one per fusion stage.

The image grid (Hi x Wi = 8 x 32 anchors) and the LiDAR grid (Hl x Wl = 8 x 8) are flattened row-major and
concatenated into T = Hi*Wi + Hl*Wl = 320 tokens of width C (n_embd), a learnable positional embedding is added,
then n_layer pre-norm blocks (ReLU MLP, expansion block_exp) and a final LayerNorm; the tokens are split back into
the two grids. Names match the official keys: `pos_emb`, `blocks.{j}.{ln1,ln2,attn.{key,query,value,proj},
mlp.0,mlp.2}`, `ln_f`.

Dimension letters: B batch, C channels (n_embd), T tokens, nh heads, hs head size (C / nh).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# TransFuser GPT init (goalflow_config.py gpt_linear_layer_init_* / gpt_layer_norm_init_weight).
LINEAR_INIT_MEAN = 0.0
LINEAR_INIT_STD = 0.02
LAYER_NORM_INIT_WEIGHT = 1.0


class SelfAttention(nn.Module):
    """Multi-head self-attention with separate key/query/value Linear layers and an output `proj`."""

    def __init__(self, n_embd: int, n_head: int, attn_pdrop: float, resid_pdrop: float) -> None:
        super().__init__()
        if n_embd % n_head != 0:
            raise ValueError(f"n_embd {n_embd} is not divisible by n_head {n_head}")
        self.key = nn.Linear(n_embd, n_embd)
        self.query = nn.Linear(n_embd, n_embd)
        self.value = nn.Linear(n_embd, n_embd)
        self.attn_pdrop = attn_pdrop
        self.resid_drop = nn.Dropout(resid_pdrop)
        self.proj = nn.Linear(n_embd, n_embd)
        self.n_head = n_head

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, c = x.shape
        hs = c // self.n_head
        k = self.key(x).view(b, t, self.n_head, hs).transpose(1, 2)  # (B, T, C) -> (B, nh, T, hs)
        q = self.query(x).view(b, t, self.n_head, hs).transpose(1, 2)  # (B, nh, T, hs)
        v = self.value(x).view(b, t, self.n_head, hs).transpose(1, 2)  # (B, nh, T, hs)
        # softmax(q k^T / sqrt(hs)) v with dropout on the attention weights, as the official explicit version.
        dropout = self.attn_pdrop if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=dropout)  # (B, nh, T, hs)
        y = y.transpose(1, 2).contiguous().view(b, t, c)  # (B, nh, T, hs) -> (B, T, C)
        return self.resid_drop(self.proj(y))


class Block(nn.Module):
    """Pre-norm transformer block: x + attn(ln1(x)); x + mlp(ln2(x)); mlp = Linear-ReLU-Linear-Dropout."""

    def __init__(self, n_embd: int, n_head: int, block_exp: int, attn_pdrop: float, resid_pdrop: float) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(n_embd)
        self.ln2 = nn.LayerNorm(n_embd)
        self.attn = SelfAttention(n_embd, n_head, attn_pdrop, resid_pdrop)
        self.mlp = nn.Sequential(
            nn.Linear(n_embd, block_exp * n_embd),
            nn.ReLU(True),
            nn.Linear(block_exp * n_embd, n_embd),
            nn.Dropout(resid_pdrop),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.ln1(x))
        return x + self.mlp(self.ln2(x))


class GPTFusion(nn.Module):
    """One fusion transformer over image + LiDAR anchor tokens (official `GPT` with seq_len = 1).

    Args:
        n_embd: token width C (official 256; image and LiDAR maps must both have C channels).
        n_head: attention heads (official 4).
        block_exp: MLP expansion (official 4).
        n_layer: number of blocks (official 2; 0 is allowed and leaves only ln_f).
        img_anchors: (Hi, Wi) image grid (official (8, 32)).
        lidar_anchors: (Hl, Wl) LiDAR grid (official (8, 8)).
        embd_pdrop / attn_pdrop / resid_pdrop: dropout probabilities (official 0.1 each).
    """

    def __init__(
        self,
        n_embd: int = 256,
        n_head: int = 4,
        block_exp: int = 4,
        n_layer: int = 2,
        img_anchors: tuple[int, int] = (8, 32),
        lidar_anchors: tuple[int, int] = (8, 8),
        embd_pdrop: float = 0.1,
        attn_pdrop: float = 0.1,
        resid_pdrop: float = 0.1,
    ) -> None:
        super().__init__()
        self.n_embd = n_embd
        self.img_anchors = tuple(img_anchors)
        self.lidar_anchors = tuple(lidar_anchors)
        self.n_img_tokens = img_anchors[0] * img_anchors[1]
        n_tokens = self.n_img_tokens + lidar_anchors[0] * lidar_anchors[1]
        self.pos_emb = nn.Parameter(torch.zeros(1, n_tokens, n_embd))  # (1, T, C), zero-initialised
        self.drop = nn.Dropout(embd_pdrop)
        self.blocks = nn.Sequential(
            *[Block(n_embd, n_head, block_exp, attn_pdrop, resid_pdrop) for _ in range(n_layer)]
        )
        self.ln_f = nn.LayerNorm(n_embd)
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            module.weight.data.normal_(mean=LINEAR_INIT_MEAN, std=LINEAR_INIT_STD)
            if module.bias is not None:
                module.bias.data.zero_()
        elif isinstance(module, nn.LayerNorm):
            module.bias.data.zero_()
            module.weight.data.fill_(LAYER_NORM_INIT_WEIGHT)

    def forward(self, image: torch.Tensor, lidar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, Hi, Wi) image and (B, C, Hl, Wl) LiDAR anchors -> the same two shapes after attention."""
        b, c, img_h, img_w = image.shape
        lidar_h, lidar_w = lidar.shape[2:4]
        if (img_h, img_w) != self.img_anchors or (lidar_h, lidar_w) != self.lidar_anchors or c != self.n_embd:
            raise ValueError(
                f"GPTFusion expects image (B, {self.n_embd}, {self.img_anchors}) and lidar (B, {self.n_embd}, "
                f"{self.lidar_anchors}); got {tuple(image.shape)} and {tuple(lidar.shape)}"
            )
        img_tokens = image.permute(0, 2, 3, 1).reshape(b, -1, c)  # (B, C, Hi, Wi) -> (B, Hi*Wi, C), row-major
        lidar_tokens = lidar.permute(0, 2, 3, 1).reshape(b, -1, c)  # (B, C, Hl, Wl) -> (B, Hl*Wl, C)
        x = torch.cat((img_tokens, lidar_tokens), dim=1)  # (B, T, C)
        x = self.drop(self.pos_emb + x)
        x = self.ln_f(self.blocks(x))  # (B, T, C)
        img_out = x[:, : self.n_img_tokens].reshape(b, img_h, img_w, c).permute(0, 3, 1, 2)  # -> (B, C, Hi, Wi)
        lidar_out = x[:, self.n_img_tokens :].reshape(b, lidar_h, lidar_w, c).permute(0, 3, 1, 2)  # (B, C, Hl, Wl)
        return img_out.contiguous(), lidar_out.contiguous()
