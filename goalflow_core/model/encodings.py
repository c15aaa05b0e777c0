"""Fixed (parameter-free) encodings used by the goal module and the flow denoiser.

Dimension letters: B batch, L tokens, D width, F = D / 2 features per axis.

All three reproduce the released GoalFlow code exactly, including choices that look odd:
- `pos2posemb2d` encodes raw metres times 2 pi (no normalisation), interleaves sin/cos and returns (y, x) order;
- `SinusoidalPosEmb` does *not* interleave (all sines, then all cosines) and is applied to t in [0, 1] unscaled;
- `RotaryPositionEncoding` duplicates each frequency into an adjacent pair and rotates pairs (x0, x1) -> (-x1, x0).
"""

from __future__ import annotations

import math

import torch
from torch import nn

POSITION_TEMPERATURE = 10000.0


def pos2posemb2d(pos: torch.Tensor, num_pos_feats: int, temperature: float = POSITION_TEMPERATURE) -> torch.Tensor:
    """Sinusoidal embedding of 2-D points, as `navsim/agents/goalflow/utils.py:pos2posemb2d`.

    Args:
        pos: (..., >=2) x, y in metres (ego frame); extra columns (heading) are ignored.
        num_pos_feats: F, features per axis (D / 2 in the models).
        temperature: frequency base.

    Returns:
        (..., 2F) = cat(emb(y), emb(x)); emb(v)[j] = sin(2 pi v / T^(2 floor(j/2)/F)) for even j, cos(...) for odd j.
    """
    scaled = pos[..., :2] * (2.0 * math.pi)
    j = torch.arange(num_pos_feats, dtype=torch.float32, device=pos.device)
    dim_t = temperature ** (2.0 * torch.div(j, 2, rounding_mode="floor") / num_pos_feats)  # (F,)
    pos_x = scaled[..., 0, None] / dim_t  # (..., F)
    pos_y = scaled[..., 1, None] / dim_t  # (..., F)
    # interleave: even slots sin of even columns, odd slots cos of odd columns -> (..., F/2, 2) -> (..., F)
    pos_x = torch.stack((pos_x[..., 0::2].sin(), pos_x[..., 1::2].cos()), dim=-1).flatten(-2)
    pos_y = torch.stack((pos_y[..., 0::2].sin(), pos_y[..., 1::2].cos()), dim=-1).flatten(-2)
    return torch.cat((pos_y, pos_x), dim=-1)  # (..., 2F)


class SinusoidalPosEmb(nn.Module):
    """Time embedding of diffusion-es: D/2 log-spaced frequencies, output cat(sin, cos) (not interleaved)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim % 2 or dim < 4:
            raise ValueError(f"SinusoidalPosEmb needs an even dim >= 4, got {dim}")
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """t: (B,) or (B, 1) time in [0, 1] -> (B, D) or (B, 1, D)."""
        half = self.dim // 2
        k = torch.arange(half, device=t.device, dtype=torch.float32)
        freqs = torch.exp(k * -(math.log(10000.0) / (half - 1)))  # (D/2,)
        angles = t.float()[..., None] * freqs  # (..., D/2)
        return torch.cat((angles.sin(), angles.cos()), dim=-1)  # (..., D)


class RotaryPositionEncoding(nn.Module):
    """Rotary position code over the full width D (diffusion-es / 3D Diffuser Actor).

    Frequency k < D/2 is exp(-2k ln(10000) / D); each is used for the adjacent pair (2k, 2k+1).
    """

    def __init__(self, feature_dim: int) -> None:
        super().__init__()
        if feature_dim % 2:
            raise ValueError(f"RotaryPositionEncoding needs an even width, got {feature_dim}")
        self.feature_dim = feature_dim

    def forward(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """positions: (L,) or (B, L) integer or float positions -> (cos, sin), each (..., L, D)."""
        k2 = torch.arange(0, self.feature_dim, 2, dtype=torch.float32, device=positions.device)  # (D/2,)
        div_term = torch.exp(k2 * (-math.log(10000.0) / self.feature_dim))
        angles = positions.float()[..., None] * div_term  # (..., L, D/2)
        # duplicate into adjacent pairs: (..., L, D/2, 2) -> (..., L, D)
        cos = torch.stack((angles.cos(), angles.cos()), dim=-1).flatten(-2)
        sin = torch.stack((angles.sin(), angles.sin()), dim=-1).flatten(-2)
        return cos, sin

    def phases(self, positions: torch.Tensor) -> torch.Tensor:
        """positions: (L,) or (B, L) -> (..., L, D/2) complex e^(i angle), one per pair (pair = x0 + i x1)."""
        k2 = torch.arange(0, self.feature_dim, 2, dtype=torch.float32, device=positions.device)  # (D/2,)
        angles = positions.float()[..., None] * torch.exp(k2 * (-math.log(10000.0) / self.feature_dim))
        return torch.polar(torch.ones_like(angles), angles)


def rotate_every_two(x: torch.Tensor) -> torch.Tensor:
    """(..., D) -> (..., D) with pairs (x0, x1, x2, x3, ...) -> (-x1, x0, -x3, x2, ...)."""
    x_even, x_odd = x[..., 0::2], x[..., 1::2]
    return torch.stack((-x_odd, x_even), dim=-1).flatten(-2)


def apply_rotary(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """x: (..., L, D); cos/sin broadcastable to it -> x cos + rot(x) sin."""
    return x * cos + rotate_every_two(x) * sin

