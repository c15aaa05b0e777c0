"""The straight (rectified-flow) path between noise x_0 and a normalised trajectory x_1 (MT:246-293, 743-747).

Dimension letters: B batch, P tokens (12), C token dims (30).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class PathSample:
    """One training sample on the path.

    Attributes:
        x_0: (B, P, C) source noise, token 0 zero (the fixed start pose).
        x_1: (B, P, C) normalised ground-truth trajectory.
        t: (B,) time in [0, 1].
        x_t: (B, P, C) t x_1 + (1 - t) x_0.
        v_t: (B, P, C) regression target x_1 - x_0.
    """

    x_0: torch.Tensor
    x_1: torch.Tensor
    t: torch.Tensor
    x_t: torch.Tensor
    v_t: torch.Tensor


def source_noise(
    shape: tuple[int, ...], sigma: float, generator: torch.Generator | None = None, zero_start_token: bool = True
) -> torch.Tensor:
    """(B, P, C) float32 noise N(0, sigma^2) drawn on the CPU (so a seed means the same on every device).

    With `zero_start_token` the first token is 0, i.e. H(zero pose), as the release's `start=True`.
    """
    noise = torch.randn(shape, generator=generator, dtype=torch.float32) * sigma
    if zero_start_token:
        noise[..., 0, :] = 0.0
    return noise


def interpolate(x_0: torch.Tensor, x_1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """x_t = t x_1 + (1 - t) x_0 with t: (B,) broadcast over (B, P, C)."""
    t_b = t.reshape(-1, *([1] * (x_0.dim() - 1)))  # (B, 1, 1)
    return t_b * x_1 + (1.0 - t_b) * x_0


def target_velocity(x_0: torch.Tensor, x_1: torch.Tensor) -> torch.Tensor:
    """The constant velocity of the straight path: v = x_1 - x_0."""
    return x_1 - x_0


def sample_path(x_1: torch.Tensor, sigma: float, generator: torch.Generator | None = None) -> PathSample:
    """Draw x_0 and t ~ U[0, 1] per sample and build x_t and v_t (training)."""
    x_0 = source_noise(tuple(x_1.shape), sigma, generator).to(x_1.device, x_1.dtype)
    t = torch.rand(x_1.shape[0], generator=generator).to(x_1.device, x_1.dtype)
    return PathSample(x_0=x_0, x_1=x_1, t=t, x_t=interpolate(x_0, x_1, t), v_t=target_velocity(x_0, x_1))
