"""The trajectory representation H of the release (MT:518-558) and its inverse.

Dimension letters: B batch (any leading dims), P poses/tokens (12 in the model), R = 10 rotated copies.

Forward: x/60, y/15, atanh(h/pi); then R copies, copy i rotated by 2 pi i / R in the xy plane, each followed by the
(unrotated) heading, giving 3R = 30 dims laid out [x0', y0', h, x1', y1', h, ...]. Inverse: keep copy 0 (identity
rotation) and undo the scaling; the other 27 dims are redundant targets that are never read back.
"""

from __future__ import annotations

import math

import torch

X_SCALE = 60.0
Y_SCALE = 15.0
HEADING_SCALE = math.pi
NUM_ROTATIONS = 10
TOKEN_DIM = 3 * NUM_ROTATIONS  # 30
NUM_TRAJECTORY_TOKENS = 12  # zero start pose + 11 future poses (0.5 .. 5.5 s)
OUTPUT_POSES = slice(1, 9)  # tokens 1..8 = 0.5 .. 4.0 s, the planner's output
NUM_OUTPUT_POSES = OUTPUT_POSES.stop - OUTPUT_POSES.start  # 8 poses, 0.5 .. 4.0 s: what every trajectory is scored on
GOAL_POSE_INDEX = NUM_OUTPUT_POSES - 1  # output row 7 = 4.0 s, the goal point's time


def _rotations(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(R, 2, 2) rotation matrices [[c, -s], [s, c]] for angles 2 pi i / R."""
    angles = torch.arange(NUM_ROTATIONS, dtype=torch.float64) * (2.0 * math.pi / NUM_ROTATIONS)
    c, s = angles.cos(), angles.sin()
    rot = torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)  # (R, 2, 2)
    return rot.to(dtype=dtype, device=device)


def normalize_trajectory(poses: torch.Tensor) -> torch.Tensor:
    """H: (..., P, 3) poses (x, y, heading) in metres / radians, ego frame -> (..., P, 30).

    A heading of exactly +-pi maps to +-inf (atanh(1)), as in the release.
    """
    x = poses[..., 0] / X_SCALE
    y = poses[..., 1] / Y_SCALE
    h = torch.atanh(poses[..., 2] / HEADING_SCALE)
    xy = torch.stack((x, y), dim=-1)  # (..., P, 2)
    rotated = torch.einsum("rij,...pj->...pri", _rotations(poses.dtype, poses.device), xy)  # (..., P, R, 2)
    heading = h[..., None, None].expand(*h.shape, NUM_ROTATIONS, 1)  # (..., P, R, 1)
    return torch.cat((rotated, heading), dim=-1).flatten(-2)  # (..., P, R, 3) -> (..., P, 30)


def denormalize_trajectory(tokens: torch.Tensor) -> torch.Tensor:
    """H^-1: (..., P, 30) -> (..., P, 3) poses from copy 0 only: x*60, y*15, tanh(h)*pi."""
    if tokens.shape[-1] != TOKEN_DIM:
        raise ValueError(f"expected {TOKEN_DIM} dims per token, got {tuple(tokens.shape)}")
    x = tokens[..., 0] * X_SCALE
    y = tokens[..., 1] * Y_SCALE
    h = torch.tanh(tokens[..., 2]) * HEADING_SCALE
    return torch.stack((x, y, h), dim=-1)
