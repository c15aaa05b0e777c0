"""Tiny in-memory training sets and configs for the training tests (no scenes are read)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.training.dataset import TrainingSet

VOCABULARY_SIZE = 8


def tiny_config() -> GoalFlowConfig:
    """The demo config with an 8-point vocabulary (top-k 3)."""
    cfg = GoalFlowConfig.demo()
    return replace(cfg, goal=replace(cfg.goal, vocabulary_size=VOCABULARY_SIZE), plan=replace(cfg.plan, top_k=3))


def tiny_vocabulary() -> np.ndarray:
    x = np.linspace(5.0, 40.0, VOCABULARY_SIZE)
    return np.stack([x, 0.1 * x * np.sin(x), np.zeros_like(x)], -1).astype(np.float32)


def tiny_training_set(cfg: GoalFlowConfig, num: int = 2, seed: int = 0) -> TrainingSet:
    """`num` random but learnable samples: straight trajectories at different speeds, one car ahead."""
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.features.camera_size
    poses = cfg.features.num_poses
    speed = 4.0 + 6.0 * torch.rand(num, generator=g)
    t = 0.5 * torch.arange(1, poses + 1)
    trajectory = torch.zeros(num, poses, 3)
    trajectory[..., 0] = speed[:, None] * t[None]
    trajectory[..., 1] = 0.02 * trajectory[..., 0] ** 1.5
    status = torch.zeros(num, 8)
    status[:, 1] = 1.0
    status[:, 4] = speed
    agent_states = torch.zeros(num, 30, 5)
    agent_states[:, 0] = torch.tensor([15.0, 0.0, 0.0, 4.5, 1.9])
    agent_labels = torch.zeros(num, 30, dtype=torch.bool)
    agent_labels[:, 0] = True
    bev = torch.zeros(num, 128, 256, dtype=torch.uint8)
    bev[:, :, 112:144] = 1
    return TrainingSet(
        tokens=[f"tok{i}" for i in range(num)],
        camera=torch.randint(0, 256, (num, 3, h, w), generator=g, dtype=torch.uint8),
        lidar=torch.randint(0, 6, (num, 1, 256, 256), generator=g, dtype=torch.uint8),
        status=status, trajectory=trajectory, bev=bev, agent_states=agent_states, agent_labels=agent_labels,
        dac=(torch.rand(num, VOCABULARY_SIZE, generator=g) > 0.5).float(),
    )
