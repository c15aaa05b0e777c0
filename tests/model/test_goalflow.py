"""The official models' state-dict keys (reference dumps) and the encode/plan API on the demo config."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from goalflow_core.errors import InvalidParameter, MissingFileError
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.encodings import pos2posemb2d
from goalflow_core.model.flow.denoiser import ConditionDropout
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import GoalSource, ModelInputs
from goalflow_core.model.vocabulary import synthetic_vocabulary

REFERENCE_DIR = Path(__file__).resolve().parents[3] / "shared" / "reference"
PREFIX = "agent._goalflow_model."


def _reference_keys(name: str) -> list[tuple[str, tuple[int, ...]]]:
    path = REFERENCE_DIR / f"goalflow_statedict_{name}_d1024.txt"
    if not path.is_file():
        pytest.skip(f"reference dump {path} is missing (needs ../shared next to the repo)")
    rows = []
    for line in path.read_text().splitlines():
        if line.startswith("TOTAL") or not line.strip():
            continue
        key, shape = line.split(" ", 1)
        rows.append((key.removeprefix(PREFIX), tuple(int(v) for v in re.findall(r"\d+", shape))))
    return rows


@pytest.fixture(scope="module")
def official_state_shapes() -> dict[str, list[tuple[str, tuple[int, ...]]]]:
    """One meta-device instantiation per official model: real shapes, no memory."""
    config = GoalFlowConfig.official()
    with torch.device("meta"):
        models = {"traj": GoalFlowTrajModel(config), "navi": GoalFlowNaviModel(config)}
    return {name: [(k, tuple(v.shape)) for k, v in m.state_dict().items()] for name, m in models.items()}


@pytest.mark.parametrize(("name", "count"), [("traj", 1233), ("navi", 1184)])
def test_official_state_dict_equals_reference_dump(official_state_shapes, name: str, count: int) -> None:
    reference = _reference_keys(name)
    ours = official_state_shapes[name]
    assert len(ours) == len(reference) == count
    assert dict(ours) == dict(reference)  # every key and shape
    # outside the perception trunk the order is the release's too
    assert [k for k, _ in ours if not k.startswith("_backbone.")] == [
        k for k, _ in reference if not k.startswith("_backbone.")
    ]


@pytest.fixture(scope="module")
def demo_planner() -> GoalFlowPlanner:
    torch.manual_seed(0)
    config = GoalFlowConfig.demo()
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size, seed=0)
    return GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary, GoalFlowNaviModel(config, vocabulary))


@pytest.fixture(scope="module")
def demo_inputs(demo_planner: GoalFlowPlanner) -> ModelInputs:
    gen = torch.Generator().manual_seed(5)
    h, w = demo_planner.config.perception.camera_size
    return ModelInputs(
        camera=torch.rand(1, 3, h, w, generator=gen),
        lidar=(torch.rand(1, 1, 256, 256, generator=gen) > 0.97).float(),
        status=torch.tensor([[0.0, 1.0, 0.0, 0.0, 6.0, 0.1, 0.2, 0.0]]),
    )


@pytest.fixture(scope="module")
def encoding(demo_planner: GoalFlowPlanner, demo_inputs: ModelInputs):
    return demo_planner.encode(demo_inputs, token="0123456789abcdef", ground_truth_goal=np.array([18.0, 1.0, 0.05]))


def test_encode_shapes_and_goal_scores(demo_planner, encoding) -> None:
    D = demo_planner.config.d_model
    assert encoding.bev_tokens.shape == (64, D) and encoding.env_token.shape == (D,)
    assert encoding.bev_semantic_logits.shape == (7, 128, 256)
    assert encoding.agent_states.shape == (30, 5) and encoding.agent_logits.shape == (30,)
    scores = encoding.goal_scores
    assert scores is not None and scores.distance_logits.shape == (1024,)
    np.testing.assert_allclose(np.exp(scores.distance_score).sum(), 1.0, atol=1e-3)
    assert {"perception", "goal_scores", "total"} <= set(encoding.timings_ms)


def test_plan_is_reproducible_and_seed_changes_samples(demo_planner, encoding) -> None:
    params = replace(demo_planner.config.plan, samples=16)
    a, b = demo_planner.plan(encoding, params), demo_planner.plan(encoding, params)
    np.testing.assert_array_equal(a.samples, b.samples)
    np.testing.assert_array_equal(a.output, b.output)
    assert a.samples.shape == (16, 8, 3) and a.shadow_samples.shape == (16, 8, 3)
    other = demo_planner.plan(encoding, replace(params, seed=1))
    assert not np.allclose(other.samples, a.samples)


def test_sigma_zero_gives_identical_samples(demo_planner, encoding) -> None:
    result = demo_planner.plan(encoding, replace(demo_planner.config.plan, samples=8, sigma=0.0))
    np.testing.assert_allclose(result.samples, np.broadcast_to(result.samples[0], result.samples.shape), atol=1e-6)
    assert result.chosen_index == 0  # all scores equal -> first


def test_steps_change_the_grid_and_the_samples(demo_planner, encoding) -> None:
    base = replace(demo_planner.config.plan, samples=8, keep_denoise_steps=True)
    five, two = demo_planner.plan(encoding, base), demo_planner.plan(encoding, replace(base, steps=2))
    np.testing.assert_allclose(five.time_grid, [0, 1 / 13, 2 / 11, 1 / 3, 4 / 7, 1], atol=1e-6)
    assert two.time_grid.shape == (3,) and not np.allclose(two.samples, five.samples)
    assert five.denoise_steps.shape == (6, 8, 8, 3)
    np.testing.assert_allclose(five.denoise_steps[-1], five.samples, atol=1e-6)
    np.testing.assert_allclose(five.denoise_steps[0], two.denoise_steps[0])  # same seed, same x_0


def test_predicted_goal_is_top_k_mean(demo_planner, encoding) -> None:
    result = demo_planner.plan(encoding, replace(demo_planner.config.plan, samples=4, top_k=15))
    assert result.goal_source is GoalSource.PREDICTED and result.top_k_indices.shape == (15,)
    vocab = encoding.goal_scores.vocabulary
    np.testing.assert_allclose(result.goal_xy, vocab[result.top_k_indices, :2].mean(0), atol=1e-5)
    final = encoding.goal_scores.final_score
    assert set(result.top_k_indices.tolist()) == set(np.argsort(-final)[:15].tolist())


def test_plan_returns_the_final_goal_score_its_weights_give(demo_planner, encoding) -> None:
    scores = encoding.goal_scores
    default = demo_planner.plan(encoding, replace(demo_planner.config.plan, samples=4))
    np.testing.assert_array_equal(default.goal_final_score, scores.final_score)
    weights = replace(default.params, distance_weight=1.0, dac_weight=0.0, progress_weight=0.0,
                      goal_source=GoalSource.GROUND_TRUTH)
    reweighted = demo_planner.plan(encoding, weights)
    np.testing.assert_allclose(reweighted.goal_final_score, scores.distance_score, rtol=0, atol=1e-6)
    assert not np.allclose(reweighted.goal_final_score, default.goal_final_score)


def test_goal_override_changes_goal_token_and_samples_but_not_shadow(demo_planner, encoding) -> None:
    params = replace(demo_planner.config.plan, samples=8, goal_source=GoalSource.OVERRIDE)
    near = demo_planner.plan(encoding, replace(params, goal_override_xy=(5.0, 0.0)))
    far = demo_planner.plan(encoding, replace(params, goal_override_xy=(30.0, -8.0)))
    np.testing.assert_array_equal(near.goal_xy, [5.0, 0.0])
    conditions = demo_planner.traj_model.conditions(encoding.env_token[None], torch.tensor([[30.0, -8.0]]))
    torch.testing.assert_close(conditions[0, 1], pos2posemb2d(torch.tensor([30.0, -8.0]), 64))
    assert not np.allclose(near.samples, far.samples)
    np.testing.assert_allclose(near.shadow_samples, far.shadow_samples, atol=1e-6)  # shadow ignores the goal


def test_ground_truth_and_no_goal_sources(demo_planner, encoding) -> None:
    params = replace(demo_planner.config.plan, samples=8)
    gt = demo_planner.plan(encoding, replace(params, goal_source=GoalSource.GROUND_TRUTH))
    np.testing.assert_array_equal(gt.goal_xy, [18.0, 1.0])
    none = demo_planner.plan(encoding, replace(params, goal_source=GoalSource.NONE))
    assert none.chosen_index is None and none.goal_xy is None and none.shadow is None
    np.testing.assert_allclose(none.output, none.samples.mean(0), atol=1e-6)
    # goal-free samples from the same noise are exactly the shadow samples of a goal-conditioned run
    np.testing.assert_allclose(none.samples, gt.shadow_samples, atol=1e-6)


def test_shadow_off_outputs_scorer_pick(demo_planner, encoding) -> None:
    result = demo_planner.plan(encoding, replace(demo_planner.config.plan, samples=8, shadow=False))
    assert result.shadow is None and not result.used_shadow and "shadow off" in result.output_reason
    np.testing.assert_array_equal(result.output, result.samples[result.chosen_index])
    always = demo_planner.plan(encoding, replace(demo_planner.config.plan, samples=8, shadow_threshold=1e-9))
    assert always.used_shadow and always.shadow_deviation > 1e-9
    np.testing.assert_allclose(always.output, always.shadow_samples.mean(0), atol=1e-5)


def test_official_goal_score_files_as_goal_source(demo_planner, demo_inputs, tmp_path) -> None:
    token = "feedfacecafebeef"
    im = np.full(1024, -5.0, np.float32)
    im[7] = 20.0
    dac = np.full(1024, 5.0, np.float32)
    for kind, arr in (("im", im), ("dac", dac)):
        (tmp_path / kind).mkdir()
        np.save(tmp_path / kind / f"{token}.npy", arr)
    enc = demo_planner.encode(demo_inputs, token=token, goal_scores_dir=tmp_path)
    np.testing.assert_array_equal(enc.goal_scores.distance_logits, im)
    result = demo_planner.plan(enc, replace(demo_planner.config.plan, samples=4, top_k=1, progress_weight=0.0))
    assert result.top_k_indices.tolist() == [7]
    with pytest.raises(MissingFileError, match="goal score file"):
        demo_planner.encode(demo_inputs, token="0000000000000000", goal_scores_dir=tmp_path)


def test_invalid_params_raise_one_line_errors(demo_planner, encoding) -> None:
    for change in ({"steps": 0}, {"samples": 0}, {"top_k": 5000}, {"sigma": -1.0}):
        with pytest.raises(InvalidParameter):
            demo_planner.plan(encoding, replace(demo_planner.config.plan, **change))
    with pytest.raises(InvalidParameter, match="goal_override_xy"):
        demo_planner.plan(encoding, replace(demo_planner.config.plan, goal_source=GoalSource.OVERRIDE))


def test_flat_children_are_shared_and_flow_loss_trains(demo_planner) -> None:
    model = GoalFlowTrajModel(demo_planner.config)
    assert model.denoiser.sigma_encoder is model.sigma_encoder
    assert not any(k.startswith("_denoiser") for k in model.state_dict())
    env = torch.randn(2, demo_planner.config.d_model)
    poses = torch.cumsum(torch.full((2, 11, 3), 0.5) * torch.tensor([4.0, 0.1, 0.01]), dim=1)
    loss, sample = model.flow_loss(env, poses[:, 7, :2], poses, ConditionDropout.GOAL, torch.Generator().manual_seed(0))
    loss.backward()
    assert float(loss.detach()) > 0 and model.decoder_mlp[2].weight.grad is not None
    assert torch.count_nonzero(sample.x_0[:, 0]) == 0 and sample.x_1.shape == (2, 12, 30)


def test_encode_a_scene_on_disk_takes_token_and_ground_truth_goal(demo_planner, tmp_path) -> None:
    from goalflow_core.data.pcd import write_binary_pcd
    from goalflow_core.data.types import Lidar
    from tests.model.feature_scenes import cameras, straight_scene

    colours = {"CAM_L0": (200, 30, 90), "CAM_F0": (10, 120, 250), "CAM_R0": (51, 102, 153)}
    points = np.zeros((3, 6), np.float32)
    points[:, :3] = [(10.0, -5.0, 0.5), (12.0, 3.0, 1.0), (4.0, 0.0, 0.1)]
    pcd = write_binary_pcd(tmp_path / "sweep.pcd", points)
    scene = straight_scene(
        step_m=2.0, current_cameras=cameras(tmp_path, colours, 320, 180),
        current_lidar=Lidar(path=pcd, ego_from_lidar=np.eye(4)),
    )
    enc = demo_planner.encode(scene)
    assert enc.token == scene.token and "features" in enc.timings_ms
    np.testing.assert_allclose(enc.ground_truth_goal, [16.0, 0.0, 0.0], atol=1e-5)  # future pose 7 = 4 s = 8 x 2 m
    result = demo_planner.plan(enc, replace(demo_planner.config.plan, samples=4, goal_source=GoalSource.GROUND_TRUTH))
    np.testing.assert_allclose(result.goal_xy, [16.0, 0.0], atol=1e-5)
