"""Our checkpoint round trip and the strict report for released Lightning checkpoints."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from goalflow_core.errors import CheckpointMismatch
from goalflow_core.model.checkpoint import (
    OFFICIAL_PREFIX,
    CheckpointMismatchError,
    load_checkpoint,
    load_official_checkpoint,
    save_checkpoint,
)
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.flow.denoiser import AttentionMaskMode
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import GoalSource, ModelInputs, ShadowRule
from goalflow_core.model.vocabulary import synthetic_vocabulary


@pytest.fixture(scope="module")
def demo_models():
    torch.manual_seed(0)
    config = GoalFlowConfig.demo()
    config = replace(  # non-default enum / tuple values must survive the round trip
        config,
        denoiser=replace(config.denoiser, attention_mask=AttentionMaskMode.BAND_ONLY),
        plan=replace(config.plan, shadow_rule=ShadowRule.PAPER_MAIN_DEVIATION, goal_override_xy=(1.0, 2.0)),
    )
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size, seed=3)
    return config, GoalFlowTrajModel(config), GoalFlowNaviModel(config, vocabulary), vocabulary


def test_config_dict_round_trip() -> None:
    for config in (GoalFlowConfig.official(), GoalFlowConfig.demo()):
        assert GoalFlowConfig.from_dict(config.to_dict()) == config


def test_checkpoint_round_trip_restores_models_and_plans(demo_models, tmp_path) -> None:
    config, traj, navi, vocabulary = demo_models
    path = save_checkpoint(tmp_path / "ckpt" / "demo.pt", config, traj, vocabulary, navi)
    assert sorted(p.name for p in path.parent.iterdir()) == ["demo.pt"]  # the temp file was renamed away
    loaded = load_checkpoint(path)
    assert loaded.config == config
    np.testing.assert_array_equal(loaded.vocabulary, vocabulary)
    for original, restored in ((traj, loaded.traj_model), (navi, loaded.navi_model)):
        restored_state = restored.state_dict()
        assert all(torch.equal(v, restored_state[k]) for k, v in original.state_dict().items())
    torch.testing.assert_close(loaded.navi_model.vocabulary, torch.from_numpy(vocabulary))

    h, w = config.perception.camera_size
    inputs = ModelInputs(torch.rand(1, 3, h, w), torch.rand(1, 1, 256, 256), torch.zeros(1, 8))
    params = replace(config.plan, samples=4, goal_source=GoalSource.PREDICTED)
    before = GoalFlowPlanner(config, traj, vocabulary, navi)
    after = GoalFlowPlanner.from_checkpoint(path)
    a, b = before.plan(before.encode(inputs), params), after.plan(after.encode(inputs), params)
    np.testing.assert_allclose(a.samples, b.samples, atol=1e-6)
    np.testing.assert_array_equal(a.top_k_indices, b.top_k_indices)


def test_mismatched_lightning_checkpoint_names_missing_and_misshaped_keys(demo_models, tmp_path) -> None:
    config, _, _, _ = demo_models
    model = GoalFlowTrajModel(config)
    state = {OFFICIAL_PREFIX + k: v.clone() for k, v in model.state_dict().items()}
    del state[OFFICIAL_PREFIX + "decoder_mlp.2.bias"]
    state[OFFICIAL_PREFIX + "type_embedding.weight"] = torch.zeros(30, 7)
    fake = {"epoch": 54, "global_step": 18260, "pytorch-lightning_version": "2.2.1", "state_dict": state}
    path = tmp_path / "goalflow_traj_epoch=54-step=18260.ckpt"
    torch.save(fake, path)
    with pytest.raises(CheckpointMismatch) as info:
        load_official_checkpoint(model, path)
    message = str(info.value)
    assert "decoder_mlp.2.bias" in message and "type_embedding.weight" in message and "\n" not in message
    report = info.value.report if isinstance(info.value, CheckpointMismatchError) else None
    assert report is not None
    assert report.missing == ("decoder_mlp.2.bias",) and report.unexpected == ()
    assert report.mismatched == (("type_embedding.weight", (30, config.d_model), (30, 7)),)


def test_matching_lightning_checkpoint_loads_and_unprefixed_keys_are_unexpected(demo_models, tmp_path) -> None:
    config, traj, _, _ = demo_models
    state = {OFFICIAL_PREFIX + k: v.clone() for k, v in traj.state_dict().items()}
    path = tmp_path / "ok.ckpt"
    torch.save({"state_dict": state}, path)
    target = GoalFlowTrajModel(config)
    assert load_official_checkpoint(target, path).ok
    assert torch.equal(target.decoder_mlp[2].weight, traj.decoder_mlp[2].weight)
    state["agent.extra.weight"] = torch.zeros(1)
    torch.save({"state_dict": state}, path)
    with pytest.raises(CheckpointMismatchError, match="1 unexpected") as info:
        load_official_checkpoint(target, path)
    assert info.value.report.unexpected == ("agent.extra.weight",)


def test_foreign_files_are_refused(tmp_path) -> None:
    path = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, path)
    with pytest.raises(CheckpointMismatch, match="not a goalflow-viz checkpoint"):
        load_checkpoint(path)
    with pytest.raises(CheckpointMismatch, match="state_dict"):
        load_official_checkpoint(torch.nn.Linear(1, 1), path)
