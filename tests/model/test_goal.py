"""Goal module: final score, top-k selection, losses, scorer head properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from goalflow_core.model.goal import (
    GoalModuleConfig,
    GoalScorerHead,
    dac_loss,
    final_goal_score,
    imitation_loss,
    imitation_target,
    select_goal,
)
from goalflow_core.model.vocabulary import VocabularyError, kmeans_vocabulary, load_vocabulary, validate_vocabulary

VOCAB = torch.tensor([[0.0, 0.0, 0.0], [3.0, 4.0, 0.1], [10.0, 0.0, -0.1]])  # |xy| = 0, 5, 10


def test_final_score_matches_hand_computation() -> None:
    im = torch.tensor([0.0, math.log(2.0), 0.0])  # softmax = [1/4, 1/2, 1/4]
    dac = torch.tensor([0.0, 0.0, 40.0])  # sigmoid = [1/2, 1/2, ~1]
    final = final_goal_score(im, dac, VOCAB, w1=0.1, theta=4.5, ep_point_weight=0.5)
    eps = 1e-7
    expected = [
        0.1 * math.log(0.25 + eps) + 4.5 * math.log(0.5 + eps) + 0.5 * 0.0,
        0.1 * math.log(0.5 + eps) + 4.5 * math.log(0.5 + eps) + 0.5 * 0.5,
        0.1 * math.log(0.25 + eps) + 4.5 * math.log(1.0 + eps) + 0.5 * 1.0,
    ]
    torch.testing.assert_close(final, torch.tensor(expected), atol=1e-5, rtol=0)
    no_bonus = final_goal_score(im, dac, VOCAB, theta=4.5, ep_point_weight=0.0)
    torch.testing.assert_close(final - no_bonus, torch.tensor([0.0, 0.25, 0.5]), atol=1e-6, rtol=0)


def test_select_goal_is_mean_xy_of_top_k() -> None:
    final = torch.tensor([0.1, 0.9, 0.5])
    goal, idx = select_goal(final, VOCAB, top_k=2)
    assert idx.tolist() == [1, 2]
    torch.testing.assert_close(goal, torch.tensor([6.5, 2.0]))
    goal1, idx1 = select_goal(final, VOCAB, top_k=1)
    assert idx1.tolist() == [1] and goal1.tolist() == [3.0, 4.0]
    with pytest.raises(ValueError):
        select_goal(final, VOCAB, top_k=4)


def test_imitation_target_uses_squared_3d_distance() -> None:
    gt = torch.tensor([[1.0, 0.0, 0.5]])
    vocab = torch.tensor([[1.0, 0.0, 0.5], [0.0, 0.0, 0.5], [1.0, 0.0, -0.5], [1.0, 2.0, 0.5]])
    # squared distances 0, 1, 1, 4 (heading counts)
    w = torch.tensor([1.0, math.exp(-1), math.exp(-1), math.exp(-4)])
    torch.testing.assert_close(imitation_target(gt, vocab)[0], w / w.sum())
    logits = torch.log(w / w.sum())[None]
    expected = -(w / w.sum() * torch.log(w / w.sum() + 1e-6)).sum()
    torch.testing.assert_close(imitation_loss(logits, gt, vocab), expected)


def test_dac_loss_is_summed_over_points() -> None:
    logits = torch.zeros(2, 4)  # p = 0.5 everywhere
    labels = torch.tensor([[1.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    torch.testing.assert_close(dac_loss(logits, labels), torch.tensor(4 * -math.log(0.5 + 1e-6)))


def test_scorer_head_shapes_and_vocabulary_permutation_equivariance() -> None:
    torch.manual_seed(0)
    head = GoalScorerHead(16, GoalModuleConfig(num_heads=2, ffn_dim=32, num_layers=1, vocabulary_size=6)).eval()
    gen = torch.Generator().manual_seed(1)
    bev, status = torch.randn(2, 64, 16, generator=gen), torch.randn(2, 16, generator=gen)
    vocab = torch.randn(6, 3, generator=gen) * 10
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    with torch.no_grad():
        im, dac = head(bev, status, vocab)
        im_p, dac_p = head(bev, status, vocab[perm])
    assert im.shape == dac.shape == (2, 6)
    torch.testing.assert_close(im_p, im[:, perm], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(dac_p, dac[:, perm], atol=1e-5, rtol=1e-5)
    keys = set(head.state_dict())
    assert {"_keyval_embedding2.weight", "voc_mlp.0.weight", "_im_mlp.2.bias", "_dac_mlp.0.weight"} <= keys
    assert "_voc_decoder.layers.0.multihead_attn.in_proj_weight" in keys and "_tf_decoder2.layers.0.norm3.bias" in keys


def test_vocabulary_validation_and_loading(tmp_path) -> None:
    good = tmp_path / "cluster_points_4_.npy"
    np.save(good, np.arange(12, dtype=np.float64).reshape(4, 3))
    arr = load_vocabulary(good, expected_size=4)
    assert arr.dtype == np.float32 and arr.shape == (4, 3)
    with pytest.raises(VocabularyError, match="expects 8"):
        load_vocabulary(good, expected_size=8)
    with pytest.raises(VocabularyError, match=r"\(N, 3\)"):
        validate_vocabulary(np.zeros((4, 2)), "x")
    centres = kmeans_vocabulary(np.concatenate([np.zeros((20, 3)), np.full((20, 3), 10.0)]), 2, seed=0)
    assert sorted(centres[:, 0].tolist()) == [0.0, 10.0]
