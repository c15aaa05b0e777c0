"""Small random-weight planners and inputs for the encode / cache / progressive-plan tests (built in memory)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.goal import GoalModuleConfig
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import ModelInputs, PlanResult
from goalflow_core.model.vocabulary import synthetic_vocabulary


def small_config(vocabulary_size: int = 256) -> GoalFlowConfig:
    """The demo config with a 2-layer goal decoder over a small vocabulary (the structure of the official one)."""
    goal = GoalModuleConfig(num_heads=4, ffn_dim=64, num_layers=2, vocabulary_size=vocabulary_size)
    return replace(GoalFlowConfig.demo(), goal=goal)


def small_planner(seed: int = 0, cache_dir: Path | None = None, **kwargs: object) -> GoalFlowPlanner:
    config = small_config()
    torch.manual_seed(seed)
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size, seed=0)
    return GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary, GoalFlowNaviModel(config, vocabulary),
                           vocabulary_cache_dir=cache_dir, **kwargs)


def random_inputs(config: GoalFlowConfig, seed: int) -> ModelInputs:
    gen = torch.Generator().manual_seed(seed)
    h, w = config.perception.camera_size
    return ModelInputs(
        camera=torch.rand(1, 3, h, w, generator=gen),
        lidar=(torch.rand(1, 1, 256, 256, generator=gen) > 0.97).float(),
        status=torch.tensor([[0.0, 1.0, 0.0, 0.0, 6.0, 0.1, 0.2, 0.0]]) + 0.1 * seed,
    )


PLAN_ARRAYS = ("samples", "chosen", "output", "shadow", "shadow_samples", "selection_scores", "denoise_steps")


def assert_same_plan(a: PlanResult, b: PlanResult) -> None:
    """Two plans are the same bits: every array, the pick, the output's reason and the stage."""
    for name in PLAN_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert np.array_equal(x, y), name
    assert (a.chosen_index, a.used_shadow, a.output_reason, a.shadow_deviation, a.provisional) == (
        b.chosen_index, b.used_shadow, b.output_reason, b.shadow_deviation, b.provisional)
