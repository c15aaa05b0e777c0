"""Trajectory scorer and the shadow-trajectory rule (MT:318-349).

Dimension letters: M samples, P = 12 decoded tokens (start pose + 11), xy in metres, ego frame.

All functions are pure numpy; they take decoded 12-token trajectories so the evaluation index is the release's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from goalflow_core.model.flow.normalization import GOAL_POSE_INDEX, OUTPUT_POSES
from goalflow_core.model.types import ShadowRule

EVALUATION_TOKEN = OUTPUT_POSES.start + GOAL_POSE_INDEX  # token 8 of the 12-token sequence = t = 4.0 s, the goal's time


def minmax(values: np.ndarray) -> np.ndarray:
    """(v - min) / (max - min) over the last axis.

    When all values are equal the release divides 0 by 0 (NaN everywhere, and argmin then returns 0); we return
    zeros, whose argmin is also 0, so the pick is the same without NaNs.
    """
    lo = values.min(axis=-1, keepdims=True)
    span = values.max(axis=-1, keepdims=True) - lo
    safe = np.where(span > 0, span, 1.0)
    return np.where(span > 0, (values - lo) / safe, 0.0)


def selection_scores(trajectories: np.ndarray, goal_xy: np.ndarray, progress_weight: float) -> np.ndarray:
    """Per-sample score, lower is better.

    Args:
        trajectories: (M, 12, >=2) decoded samples.
        goal_xy: (2,) the goal that conditioned them.
        progress_weight: lambda (release `ep_score_weight` = 0.2); <= 0 scores by distance alone.

    Returns:
        (M,) float64: (1 - lambda) mm(||end - goal||) - lambda mm(||end||), end = token 8.
    """
    end = trajectories[:, EVALUATION_TOKEN, :2].astype(np.float64)  # (M, 2)
    dist = np.linalg.norm(end - np.asarray(goal_xy, dtype=np.float64), axis=-1)  # (M,)
    if progress_weight <= 0:
        return dist
    prog = np.linalg.norm(end, axis=-1)
    return (1.0 - progress_weight) * minmax(dist) - progress_weight * minmax(prog)


def select_trajectory(scores: np.ndarray) -> int:
    """argmin of the selection scores (first on ties, as torch.argmin)."""
    return int(np.argmin(scores))


def shadow_deviation(
    rule: ShadowRule, shadow_end_xy: np.ndarray, goal_xy: np.ndarray, main_end_xy: np.ndarray
) -> float:
    """The relative deviation compared with the shadow threshold.

    CODE_GOAL_DEVIATION (release): ||shadow_end - goal|| / ||shadow_end||.
    PAPER_MAIN_DEVIATION: ||shadow_end - main_end|| / ||shadow_end||.
    A zero-length shadow gives inf (or NaN when the numerator is 0 too, which never exceeds the threshold), matching
    the release's float division.
    """
    shadow_end = np.asarray(shadow_end_xy, dtype=np.float64)
    reference = goal_xy if rule is ShadowRule.CODE_GOAL_DEVIATION else main_end_xy
    numerator = float(np.linalg.norm(shadow_end - np.asarray(reference, dtype=np.float64)))
    denominator = float(np.linalg.norm(shadow_end))
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.float64(numerator) / np.float64(denominator))


@dataclass(frozen=True)
class ShadowDecision:
    """Attributes:
    output: (12, 3) the trajectory to output.
    used_shadow: True when `output` is the shadow.
    deviation: the rule's deviation, or None in blend mode.
    reason: one line for the UI.
    """

    output: np.ndarray
    used_shadow: bool
    deviation: float | None
    reason: str


def decide_shadow(
    chosen: np.ndarray,
    shadow: np.ndarray,
    goal_xy: np.ndarray,
    threshold: float,
    rule: ShadowRule = ShadowRule.CODE_GOAL_DEVIATION,
    beta: float = 0.0,
) -> ShadowDecision:
    """Pick the output between the scorer's choice and the shadow mean (both (12, 3) decoded).

    threshold > 0: shadow when deviation > threshold, else chosen. threshold <= 0: beta chosen + (1 - beta) shadow
    (release; its default beta = 0 outputs the pure shadow).
    """
    if threshold <= 0:
        blended = beta * chosen + (1.0 - beta) * shadow
        return ShadowDecision(blended, beta < 1.0, None, f"blend: {beta:.2f} x chosen + {1 - beta:.2f} x shadow")
    deviation = shadow_deviation(rule, shadow[EVALUATION_TOKEN, :2], goal_xy, chosen[EVALUATION_TOKEN, :2])
    if deviation > threshold:
        return ShadowDecision(
            shadow, True, deviation, f"shadow: deviation {deviation:.3f} > {threshold:.3f}, goal treated as unreliable"
        )
    return ShadowDecision(chosen, False, deviation, f"scorer pick: deviation {deviation:.3f} <= {threshold:.3f}")
