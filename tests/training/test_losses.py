"""Hungarian matcher vs brute force; agent, BEV and goal losses on hand-made values."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from goalflow_core.errors import InvalidParameter
from goalflow_core.training.losses import (
    agent_loss,
    agent_matching_cost,
    goal_loss,
    linear_sum_assignment,
    perception_loss,
    vocabulary_balanced_dac_weight,
)


def _brute_force(cost: np.ndarray) -> float:
    n, m = cost.shape
    if n <= m:
        return min(sum(cost[i, p[i]] for i in range(n)) for p in itertools.permutations(range(m), n))
    return min(sum(cost[p[j], j] for j in range(m)) for p in itertools.permutations(range(n), m))


@pytest.mark.parametrize("shape", [(1, 1), (4, 4), (6, 6), (3, 5), (5, 3), (2, 6)])
def test_hungarian_matches_brute_force(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for trial in range(15):
        cost = rng.random(shape) if trial % 3 else rng.integers(0, 4, shape).astype(float)  # ties too
        rows, cols = linear_sum_assignment(cost)
        assert len(rows) == min(shape) and len(set(rows)) == len(rows) and len(set(cols)) == len(cols)
        assert list(rows) == sorted(rows)
        assert cost[rows, cols].sum() == pytest.approx(_brute_force(cost), abs=1e-9)


def test_hungarian_known_answer() -> None:
    cost = np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]])
    rows, cols = linear_sum_assignment(cost)
    assert rows.tolist() == [0, 1, 2] and cols.tolist() == [1, 0, 2]  # 1 + 2 + 2 = 5


def _agents() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    gt = torch.zeros(1, 3, 5)
    gt[0, 0] = torch.tensor([10.0, 2.0, 0.1, 4.5, 1.9])
    gt[0, 1] = torch.tensor([-5.0, 6.0, 1.0, 4.0, 1.8])
    valid = torch.tensor([[True, True, False]])
    pred = gt[:, [1, 2, 0]].clone()  # the same boxes in another slot order
    logits = torch.tensor([[20.0, -20.0, 20.0]])  # confident and right after matching
    return pred, logits, gt, valid


def test_agent_loss_is_zero_for_a_permuted_perfect_prediction() -> None:
    pred, logits, gt, valid = _agents()
    loss = agent_loss(pred, logits, gt, valid)
    assert float(loss.box) == pytest.approx(0.0, abs=1e-6)
    assert float(loss.cls) == pytest.approx(0.0, abs=1e-6)


def test_agent_loss_values_and_cost_layout() -> None:
    pred, logits, gt, valid = _agents()
    pred = pred.clone()
    pred[0, 0, 0] += 1.0  # matched to gt 1: x off by 1 m
    pred[0, 2, 3] += 2.0  # matched to gt 0: length off by 2 m
    loss = agent_loss(pred, logits, gt, valid)
    assert float(loss.box) == pytest.approx((1.0 + 2.0) / 2)  # summed over 5 dims, / #valid
    cost = agent_matching_cost(pred, logits, gt, valid)
    assert cost.shape == (1, 3, 3)  # (B, pred, gt)
    # pred 0 vs gt 1: class cost BCE(20, 1) ~ 0, L1 xy 1 m (weights 10 and 1)
    assert float(cost[0, 0, 1]) == pytest.approx(1.0, abs=1e-6)


def test_perception_loss_uses_the_release_weights() -> None:
    pred, logits, gt, valid = _agents()
    bev_logits = torch.zeros(1, 7, 4, 8)
    bev_target = torch.zeros(1, 4, 8, dtype=torch.long)
    total, parts = perception_loss(bev_logits, bev_target, pred, logits, gt, valid)
    assert parts["bev"] == pytest.approx(float(np.log(7)))  # uniform logits
    assert float(total) == pytest.approx(10 * parts["agent_cls"] + parts["agent_box"] + 10 * parts["bev"], rel=1e-6)


def test_goal_loss_weights_and_perfect_scores() -> None:
    vocab = torch.tensor([[10.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    gt = torch.tensor([[10.0, 0.0, 0.0]])
    labels = torch.tensor([[1.0, 0.0]])
    good_total, good = goal_loss(torch.tensor([[50.0, -50.0]]), torch.tensor([[30.0, -30.0]]), gt, vocab, labels)
    bad_total, bad = goal_loss(torch.tensor([[-50.0, 50.0]]), torch.tensor([[-30.0, 30.0]]), gt, vocab, labels)
    assert good["imitation"] < 1e-5 and good["dac"] < 1e-4
    assert bad["imitation"] == pytest.approx(-np.log(1e-6), rel=1e-3)  # log(0 + 1e-6)
    assert float(bad_total) == pytest.approx(bad["imitation"] + 0.005 * bad["dac"], rel=1e-6)
    heavier, parts = goal_loss(torch.tensor([[-50.0, 50.0]]), torch.tensor([[-30.0, 30.0]]), gt, vocab, labels,
                               dac_weight=0.04)
    assert parts == bad
    assert float(heavier) == pytest.approx(bad["imitation"] + 0.04 * bad["dac"], rel=1e-6)


def test_vocabulary_balanced_dac_weight_keeps_the_release_share() -> None:
    assert vocabulary_balanced_dac_weight(8192) == pytest.approx(0.005)
    assert vocabulary_balanced_dac_weight(1024) == pytest.approx(0.04)
    with pytest.raises(InvalidParameter):
        vocabulary_balanced_dac_weight(0)
