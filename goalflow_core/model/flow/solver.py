"""Euler integration of a velocity field over a time grid.

The solver knows only a callable `velocity(x_t, t) -> v_t`; it never imports perception or the goal module.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

VelocityField = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""(x_t (B, ...), t () scalar tensor in [0, 1]) -> v_t with the shape of x_t."""


@dataclass(frozen=True)
class SolverOutput:
    """Attributes:
    x_1: the state at the last grid time.
    path: every state x_{tau_0} .. x_{tau_S} (S + 1 tensors, x_0 first) when requested, else empty.
    """

    x_1: torch.Tensor
    path: tuple[torch.Tensor, ...]


def euler_solve(
    velocity: VelocityField, x_0: torch.Tensor, time_grid: torch.Tensor, keep_path: bool = False
) -> SolverOutput:
    """x <- x + v(x, tau_k) (tau_{k+1} - tau_k) for k = 0..S-1.

    Every token (the start token included) moves with the predicted velocity, as in the release.
    """
    if time_grid.dim() != 1 or time_grid.numel() < 2:
        raise ValueError(f"time_grid must be 1-D with >= 2 times, got shape {tuple(time_grid.shape)}")
    x = x_0
    path = [x_0] if keep_path else []
    for t_curr, t_next in zip(time_grid[:-1], time_grid[1:], strict=True):
        x = x + velocity(x, t_curr) * (t_next - t_curr)
        if keep_path:
            path.append(x)
    return SolverOutput(x_1=x, path=tuple(path))
