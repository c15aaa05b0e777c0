"""A warm start writes a finished stage 1 from a checkpoint: its perception, and its denoiser only on request."""

from __future__ import annotations

from pathlib import Path

import torch

from goalflow_core.model.checkpoint import save_checkpoint
from goalflow_core.model.goalflow import GoalFlowTrajModel
from goalflow_core.training.stages import load_state, stage_weights
from goalflow_core.training.train import seed_perception_state
from tests.training.fixtures import tiny_config, tiny_vocabulary


def _checkpoint(tmp_path: Path) -> tuple[Path, GoalFlowTrajModel]:
    cfg = tiny_config()
    torch.manual_seed(5)  # not the warm start's seed: its denoiser differs from a fresh one
    traj = GoalFlowTrajModel(cfg)
    return save_checkpoint(tmp_path / "base.pt", cfg, traj, tiny_vocabulary()), traj


def test_warm_start_keeps_the_perception_and_reinitialises_the_denoiser(tmp_path: Path) -> None:
    path, base = _checkpoint(tmp_path)
    state = load_state(seed_perception_state(tmp_path / "run", path, seed=0))
    assert state["stage"] == "perception" and state["done"]
    weights = stage_weights(state, "traj")
    torch.testing.assert_close(weights["_status_encoding.weight"], base._status_encoding.weight)
    torch.manual_seed(0)
    fresh = GoalFlowTrajModel(tiny_config())  # what train_goalflow builds before stage 1 with seed 0
    for name, value in fresh.denoiser.state_dict().items():
        torch.testing.assert_close(weights[name], value)
    assert not torch.equal(weights["trajectory_encoder.weight"], base.denoiser.trajectory_encoder.weight)


def test_warm_start_can_keep_the_denoiser(tmp_path: Path) -> None:
    path, base = _checkpoint(tmp_path)
    weights = stage_weights(load_state(seed_perception_state(tmp_path / "run", path, keep_denoiser=True)), "traj")
    for name, value in base.denoiser.state_dict().items():
        torch.testing.assert_close(weights[name], value)
