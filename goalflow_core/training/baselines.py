"""The two baselines of the paper's Table 1, as NAVSIM implements them.

- Constant velocity (NAVSIM `ConstantVelocityAgent`): drive straight ahead at the current speed |v|;
  poses (k * 0.5 s * |v|, 0, 0) for k = 1..8.
- Ego-status MLP (NAVSIM `EgoStatusMLPAgent`): an MLP from the ego status (velocity, acceleration, driving command)
  to 8 poses (x, y, heading): Linear(8, 512) ReLU Linear(512, 512) ReLU Linear(512, 512) ReLU Linear(512, 24),
  trained with L1 on the poses, Adam lr 1e-4. Here its input is GoalFlow's status vector (command, velocity,
  acceleration), the same 8 numbers in another order.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from goalflow_core.model.flow.normalization import NUM_OUTPUT_POSES

POSE_INTERVAL_S = 0.5
STATUS_DIM = 8
MLP_HIDDEN = 512


def constant_velocity_trajectory(velocity_ego: np.ndarray, num_poses: int = NUM_OUTPUT_POSES,
                                 interval_s: float = POSE_INTERVAL_S) -> np.ndarray:
    """(num_poses, 3) float32 straight-ahead poses at the current speed (NAVSIM ConstantVelocityAgent)."""
    speed = float(np.hypot(*np.asarray(velocity_ego, dtype=np.float64).reshape(-1)[:2]))
    times = interval_s * np.arange(1, num_poses + 1)
    poses = np.zeros((num_poses, 3), dtype=np.float32)
    poses[:, 0] = times * speed
    return poses


class EgoStatusMLP(nn.Module):
    """NAVSIM's ego-status MLP: (B, 8) status -> (B, P, 3) poses (ego frame)."""

    def __init__(self, num_poses: int = NUM_OUTPUT_POSES, hidden: int = MLP_HIDDEN) -> None:
        super().__init__()
        self.num_poses = num_poses
        self.mlp = nn.Sequential(
            nn.Linear(STATUS_DIM, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, num_poses * 3),
        )

    def forward(self, status: torch.Tensor) -> torch.Tensor:
        return self.mlp(status).reshape(-1, self.num_poses, 3)

    @torch.inference_mode()
    def predict(self, status: np.ndarray) -> np.ndarray:
        """(8,) status -> (P, 3) float32 poses."""
        x = torch.as_tensor(np.asarray(status, dtype=np.float32).reshape(1, STATUS_DIM))
        return self.eval()(x)[0].numpy().astype(np.float32)


def ego_mlp_loss(model: EgoStatusMLP, status: torch.Tensor, trajectory: torch.Tensor) -> torch.Tensor:
    """L1 between predicted and human poses (B, P, 3) (NAVSIM EgoStatusMLPAgent.compute_loss)."""
    return torch.nn.functional.l1_loss(model(status), trajectory[:, : model.num_poses])
