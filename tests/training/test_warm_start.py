"""A warm start writes a finished stage 1 from a checkpoint: its perception, and its denoiser and vocabulary only on
request; a flow state's denoiser goes back into that checkpoint, and its goal scorer starts a goal stage, only when
they were trained on the same perception (and, for the goal scorer, the same vocabulary)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.checkpoint import load_checkpoint, save_checkpoint
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.training.stages import STATE_FORMAT, init_navi_from_traj, load_state, stage_weights
from goalflow_core.training.train import replace_denoiser, seed_perception_state, warm_start_goal_head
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


def _flow_state(path: Path, averaged: dict[str, torch.Tensor], raw: dict[str, torch.Tensor]) -> Path:
    torch.save({"format": STATE_FORMAT, "stage": "flow", "modules": {"traj": raw},
                "ema_modules": {"traj": averaged}, "done": True}, path)
    return path


def test_replace_denoiser_takes_the_flow_states_average_and_keeps_the_rest(tmp_path: Path) -> None:
    path, base = _checkpoint(tmp_path)
    torch.manual_seed(11)
    trained = GoalFlowTrajModel(tiny_config()).state_dict()  # another denoiser on the same perception
    averaged = {k: (trained[k] if k in base.denoiser.state_dict() else v) for k, v in base.state_dict().items()}
    raw = {k: v + 1.0 if k in base.denoiser.state_dict() else v for k, v in averaged.items()}
    state = _flow_state(tmp_path / "state_flow.pt", averaged, raw)
    out = load_checkpoint(replace_denoiser(path, state, tmp_path / "out.pt"))
    for name, value in out.traj_model.state_dict().items():
        torch.testing.assert_close(value, averaged[name], rtol=0, atol=0)
    assert not torch.equal(out.traj_model.denoiser.trajectory_encoder.weight, base.denoiser.trajectory_encoder.weight)
    np.testing.assert_array_equal(out.vocabulary, tiny_vocabulary())


def test_replace_denoiser_refuses_a_flow_trained_on_another_perception(tmp_path: Path) -> None:
    path, base = _checkpoint(tmp_path)
    other = {k: v.clone() for k, v in base.state_dict().items()}
    other["_status_encoding.weight"] += 1.0
    state = _flow_state(tmp_path / "state_flow.pt", other, other)
    with pytest.raises(InvalidParameter, match="another perception"):
        replace_denoiser(path, state, tmp_path / "out.pt")
    assert not (tmp_path / "out.pt").exists()


def _checkpoint_with_goal_scorer(tmp_path: Path) -> tuple[Path, GoalFlowTrajModel, GoalFlowNaviModel]:
    cfg = tiny_config()
    torch.manual_seed(5)
    traj = GoalFlowTrajModel(cfg)
    navi = GoalFlowNaviModel(cfg, tiny_vocabulary())
    init_navi_from_traj(navi, traj)  # the trunk is the perception's, as train_goalflow builds it
    return save_checkpoint(tmp_path / "base.pt", cfg, traj, tiny_vocabulary(), navi), traj, navi


def _run_navi(traj: GoalFlowTrajModel, vocabulary: np.ndarray) -> GoalFlowNaviModel:
    """What train_goalflow's goal stage starts from: a fresh head on the run's perception."""
    torch.manual_seed(0)
    navi = GoalFlowNaviModel(tiny_config(), vocabulary)
    init_navi_from_traj(navi, traj)
    return navi


def test_seeding_can_keep_the_vocabulary(tmp_path: Path) -> None:
    path, _ = _checkpoint(tmp_path)
    seed_perception_state(tmp_path / "run", path)
    assert not (tmp_path / "run" / "vocabulary.npy").exists()
    seed_perception_state(tmp_path / "run", path, keep_vocabulary=True)
    np.testing.assert_array_equal(np.load(tmp_path / "run" / "vocabulary.npy"), tiny_vocabulary())


def test_goal_stage_warm_start_takes_the_checkpoints_goal_scorer(tmp_path: Path) -> None:
    path, traj, trained = _checkpoint_with_goal_scorer(tmp_path)
    navi = _run_navi(traj, tiny_vocabulary())
    assert not torch.equal(navi._im_mlp[0].weight, trained._im_mlp[0].weight)
    warm_start_goal_head(navi, path)
    for name, value in trained.state_dict().items():
        torch.testing.assert_close(navi.state_dict()[name], value, rtol=0, atol=0)


def test_goal_stage_warm_start_refuses_another_vocabulary_or_perception(tmp_path: Path) -> None:
    path, traj, _ = _checkpoint_with_goal_scorer(tmp_path)
    with pytest.raises(InvalidParameter, match="another vocabulary"):
        warm_start_goal_head(_run_navi(traj, tiny_vocabulary() + 1.0), path)
    other = GoalFlowTrajModel(tiny_config())
    other.load_state_dict(traj.state_dict())
    with torch.no_grad():
        other._status_encoding.weight += 1.0
    with pytest.raises(InvalidParameter, match="another perception"):
        warm_start_goal_head(_run_navi(other, tiny_vocabulary()), path)
    no_scorer, _ = _checkpoint(tmp_path)
    with pytest.raises(InvalidParameter, match="no goal scorer"):
        warm_start_goal_head(_run_navi(traj, tiny_vocabulary()), no_scorer)
