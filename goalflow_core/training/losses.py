"""Training losses of the three GoalFlow stages and a small Hungarian matcher (scipy is not a dependency).

Weights are the **release scripts'** (reference notes §1.3), not the paper's:
- stage 1 perception (`run_goalflow_training_perception.sh`): 10 * agent class + 1 * agent box + 10 * BEV semantic
  (the paper §3.2.5 lists 10/1/10 in another order);
- stage 2 flow (`run_goalflow_training_traj.sh`): 50 * L1 velocity (+ 0.2 / 0.05 / 0.2 perception terms, which are
  constants when perception is frozen, so they are not computed);
- stage 3 goal (`run_goalflow_training_navi.sh`): 1.0 * imitation + 0.005 * DAC (+ 10 * BEV semantic, frozen -> 0
  gradient, not computed). The paper's w4, w5 = 1.0, 0.005 agree.

The agent loss follows NAVSIM TransFuser's `_agent_loss` (goalflow_loss.py:63-108): the matching cost is
`class_weight * BCE-cost + box_weight * L1(xy)` on (pred, gt) pairs, then L1 over all 5 state columns of the matched
valid pairs (summed, divided by the number of valid boxes in the batch) and BCE-with-logits over every matched pair
(mean).

Dimension letters: B batch, A agent queries (= ground-truth slots, 30), K BEV classes, N vocabulary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.goal import dac_loss, imitation_loss

PERCEPTION_AGENT_CLASS_WEIGHT = 10.0
PERCEPTION_AGENT_BOX_WEIGHT = 1.0
PERCEPTION_BEV_WEIGHT = 10.0
GOAL_IMITATION_WEIGHT = 1.0
GOAL_DAC_WEIGHT = 0.005
RELEASE_VOCABULARY_SIZE = 8192


def linear_sum_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost assignment (the Hungarian / Jonker-Volgenant shortest augmenting path, O(n^2 m)).

    Same contract as `scipy.optimize.linear_sum_assignment` for finite costs: `cost` (n, m); returns (row_ind,
    col_ind) of length min(n, m), row_ind ascending, minimising cost[row_ind, col_ind].sum().
    """
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost must be 2-D, got shape {cost.shape}")
    if not np.isfinite(cost).all():
        raise ValueError("cost has non-finite entries")
    if cost.shape[0] > cost.shape[1]:
        cols, rows = linear_sum_assignment(cost.T)
        order = np.argsort(rows)
        return rows[order], cols[order]
    n, m = cost.shape
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # 1-based potentials and matching, column 0 is the virtual start column
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    row_of_col = np.zeros(m + 1, dtype=np.int64)
    way = np.zeros(m + 1, dtype=np.int64)
    for i in range(1, n + 1):
        row_of_col[0] = i
        j0 = 0
        min_slack = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = row_of_col[j0]
            slack = cost[i0 - 1] - u[i0] - v[1:]  # (m,) reduced costs from row i0
            free = ~used[1:]
            better = free & (slack < min_slack[1:])
            min_slack[1:][better] = slack[better]
            way[1:][better] = j0
            candidates = np.where(free, min_slack[1:], np.inf)
            j1 = int(np.argmin(candidates)) + 1
            delta = candidates[j1 - 1]
            u[row_of_col[used]] += delta
            v[used] -= delta
            min_slack[~used] -= delta
            j0 = j1
            if row_of_col[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            row_of_col[j0] = row_of_col[j1]
            j0 = j1
    cols = np.flatnonzero(row_of_col[1:])
    rows = row_of_col[1:][cols] - 1
    order = np.argsort(rows)
    return rows[order].astype(np.int64), cols[order].astype(np.int64)


def agent_matching_cost(
    pred_states: torch.Tensor, pred_logits: torch.Tensor, gt_states: torch.Tensor, gt_valid: torch.Tensor,
    class_weight: float = PERCEPTION_AGENT_CLASS_WEIGHT, box_weight: float = PERCEPTION_AGENT_BOX_WEIGHT,
) -> torch.Tensor:
    """(B, A_pred, A_gt) matching cost (TransFuser `_get_ce_cost` + `_get_l1_cost`), detached.

    ce[b, p, g] = BCE(logit_p, valid_g) written in the numerically stable form of the release;
    l1[b, p, g] = valid_g * |xy_g - xy_p|_1.
    """
    valid = gt_valid[:, :, None].detach().float()  # (B, G, 1)
    logits = pred_logits[:, None, :].detach().float()  # (B, 1, P)
    max_val = torch.relu(-logits)
    helper = max_val + torch.log(torch.exp(-max_val) + torch.exp(-logits - max_val))
    ce = ((1 - valid) * logits + helper).permute(0, 2, 1)  # (B, P, G)
    diff = gt_states[:, :, None, :2].detach() - pred_states[:, None, :, :2].detach()  # (B, G, P, 2)
    l1 = (gt_valid[..., None].float() * diff.abs().sum(-1)).permute(0, 2, 1)  # (B, P, G)
    return class_weight * ce + box_weight * l1


@dataclass(frozen=True)
class AgentLoss:
    """Attributes: box: L1 over matched valid boxes / #valid; cls: BCE-with-logits mean over matched pairs."""

    box: torch.Tensor
    cls: torch.Tensor


def agent_loss(
    pred_states: torch.Tensor, pred_logits: torch.Tensor, gt_states: torch.Tensor, gt_valid: torch.Tensor,
) -> AgentLoss:
    """Hungarian-matched agent losses.

    pred_states (B, A, 5), pred_logits (B, A), gt_states (B, A, 5), gt_valid (B, A) bool.
    """
    B = pred_states.shape[0]
    cost = agent_matching_cost(pred_states, pred_logits, gt_states, gt_valid).cpu().numpy()
    batch_idx, pred_idx, gt_idx = [], [], []
    for b in range(B):
        rows, cols = linear_sum_assignment(cost[b])
        batch_idx.append(np.full(len(rows), b))
        pred_idx.append(rows)
        gt_idx.append(cols)
    bi = torch.as_tensor(np.concatenate(batch_idx), dtype=torch.long)
    pi = torch.as_tensor(np.concatenate(pred_idx), dtype=torch.long)
    gi = torch.as_tensor(np.concatenate(gt_idx), dtype=torch.long)
    valid = gt_valid[bi, gi].float()  # (B * A,)
    num_valid = max(float(gt_valid.float().sum()), 1.0)
    box = (F.l1_loss(pred_states[bi, pi], gt_states[bi, gi], reduction="none").sum(-1) * valid).sum() / num_valid
    cls = F.binary_cross_entropy_with_logits(pred_logits[bi, pi], valid, reduction="mean")
    return AgentLoss(box=box, cls=cls)


def bev_semantic_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of (B, K, H, W) logits against (B, H, W) class ids (mean over pixels)."""
    return F.cross_entropy(logits, target.long())


def perception_loss(
    bev_logits: torch.Tensor, bev_target: torch.Tensor,
    pred_states: torch.Tensor, pred_logits: torch.Tensor, gt_states: torch.Tensor, gt_valid: torch.Tensor,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Stage 1: 10 * agent class + 1 * agent box + 10 * BEV CE (release). Returns (total, parts as floats)."""
    agents = agent_loss(pred_states, pred_logits, gt_states, gt_valid)
    bev = bev_semantic_loss(bev_logits, bev_target)
    total = PERCEPTION_AGENT_CLASS_WEIGHT * agents.cls + PERCEPTION_AGENT_BOX_WEIGHT * agents.box
    total = total + PERCEPTION_BEV_WEIGHT * bev
    return total, {"agent_cls": agents.cls.item(), "agent_box": agents.box.item(), "bev": bev.item()}


def goal_loss(
    im_logits: torch.Tensor, dac_logits: torch.Tensor, gt_goal: torch.Tensor, vocabulary: torch.Tensor,
    dac_labels: torch.Tensor, dac_weight: float = GOAL_DAC_WEIGHT,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Stage 3: 1.0 * imitation (softmax(-squared 3-D distance) targets) + dac_weight * DAC (summed over N).

    im_logits, dac_logits (B, N); gt_goal (B, 3); vocabulary (N, 3); dac_labels (B, N) in {0, 1}. The release's
    dac_weight is 0.005 with N = 8192 (see `vocabulary_balanced_dac_weight` for a smaller vocabulary).
    """
    im = imitation_loss(im_logits, gt_goal, vocabulary)
    dac = dac_loss(dac_logits, dac_labels)
    total = GOAL_IMITATION_WEIGHT * im + dac_weight * dac
    return total, {"imitation": im.item(), "dac": dac.item()}


def vocabulary_balanced_dac_weight(vocabulary_size: int) -> float:
    """The DAC weight that keeps the release's DAC-to-imitation balance for a vocabulary of `vocabulary_size`.

    The DAC loss is summed over the N points and the imitation loss is one cross-entropy, so at 0.005 a 1024-point
    vocabulary gives the DAC term 1/8 of its release share; 0.005 * 8192 / N gives it back.
    """
    if vocabulary_size < 1:
        raise InvalidParameter(f"vocabulary size must be >= 1, got {vocabulary_size}")
    return GOAL_DAC_WEIGHT * RELEASE_VOCABULARY_SIZE / vocabulary_size
