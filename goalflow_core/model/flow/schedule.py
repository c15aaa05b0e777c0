"""The shifted time grid of the release sampler (MT:307-310).

tau_k = u / (alpha - (alpha - 1) u) with u = k / S, k = 0..S. Steps are short near the noise end (t = 0). This is
SD3's shift written for a t = 0-is-noise convention; alpha = 1 gives the uniform grid.
"""

from __future__ import annotations

import torch


def shifted_time_grid(steps: int, alpha: float) -> torch.Tensor:
    """(steps + 1,) float32 times from 0 (noise) to 1 (data).

    Example: steps=5, alpha=3 -> [0, 0.0769, 0.1818, 0.3333, 0.5714, 1].
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if alpha <= 0:
        raise ValueError(f"alpha must be > 0, got {alpha}")
    u = torch.linspace(0.0, 1.0, steps + 1, dtype=torch.float64)
    tau = u / (alpha - (alpha - 1.0) * u)
    return tau.to(torch.float32)
