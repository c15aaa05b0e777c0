"""A small real planner with GoalFlow's interface, and an in-memory scene source, for the interactive tests.

`TinyPlanner` is not a mock: it computes real goal scores over a small vocabulary, picks a goal the way GoalFlow
does (top-k mean of `goal.final_goal_score` under the weights; ground truth, override or none), samples M
straight-ish trajectories towards it with seeded noise of scale sigma, selects by the official
(1 - lambda) mm(dist) - lambda mm(prog) score and applies the shadow rule. It records every call, so tests can count
encodes and re-plans.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import torch

from goalflow_core.data.types import Scene
from goalflow_core.model.goal import final_goal_score
from goalflow_core.model.scorer import minmax
from goalflow_core.model.types import GoalScores, GoalSource, PlanParams, PlanResult, SceneEncoding
from tests.viz.scene_fixture import make_scene

NUM_POSES = 8


def grid_vocabulary() -> np.ndarray:
    """(96, 3) float32 (x, y, heading): x 4..48 m by 4, y -10..10 m by 4 (12 x 6 points)."""
    xs, ys = np.meshgrid(np.arange(4.0, 49.0, 4.0), np.arange(-10.0, 11.0, 4.0), indexing="ij")
    vocab = np.zeros((xs.size, 3), np.float32)
    vocab[:, 0], vocab[:, 1] = xs.ravel(), ys.ravel()
    return vocab


class TinyPlanner:
    """encode: goal scores from the scene's human 4 s endpoint and a |y| < 6 m road; plan: see module docstring."""

    def __init__(self, plan_delay_s: float = 0.0) -> None:
        self.plan_delay_s = plan_delay_s
        self.encoded_tokens: list[str] = []
        self.planned: list[PlanParams] = []
        self._lock = threading.Lock()
        self.concurrent_calls = 0
        self.max_concurrent_calls = 0

    def encode(self, scene: Scene) -> SceneEncoding:
        self.encoded_tokens.append(scene.token)
        vocab = grid_vocabulary()
        gt = scene.future_trajectory(NUM_POSES)[-1].astype(np.float32)
        distance_logits = -np.sum((vocab[:, :2] - gt[:2]) ** 2, axis=1) / 50.0
        dac_logits = np.where(np.abs(vocab[:, 1]) < 6.0, 3.0, -3.0).astype(np.float32)
        distance_score = distance_logits - np.log(np.sum(np.exp(distance_logits)))
        dac_score = -np.log1p(np.exp(-dac_logits))
        scores = GoalScores(vocab, distance_logits.astype(np.float32), dac_logits, distance_score.astype(np.float32),
                            dac_score.astype(np.float32),
                            (0.1 * distance_score + 4.5 * dac_score).astype(np.float32))
        return SceneEncoding(
            token=scene.token, bev_feature=np.zeros((4, 8, 8), np.float32), bev_tokens=torch.zeros(64, 8),
            bev_semantic_logits=np.zeros((7, 128, 256), np.float32), agent_states=np.zeros((0, 5), np.float32),
            agent_logits=np.zeros((0,), np.float32), env_token=torch.zeros(8), goal_scores=scores,
            ground_truth_goal=gt,
        )

    @staticmethod
    def final_score(encoding: SceneEncoding, params: PlanParams) -> np.ndarray | None:
        """(N,) float32 final goal score under the params' weights (what `plan` returns as `goal_final_score`)."""
        scores = encoding.goal_scores
        if scores is None:
            return None
        final = final_goal_score(torch.as_tensor(scores.distance_logits), torch.as_tensor(scores.dac_logits),
                                 torch.as_tensor(scores.vocabulary), params.distance_weight, params.dac_weight,
                                 params.progress_weight)
        return final.numpy().astype(np.float32)

    def _goal(self, encoding: SceneEncoding, params: PlanParams) -> tuple[np.ndarray | None, np.ndarray]:
        empty = np.zeros((0,), np.int64)
        if params.goal_source is GoalSource.NONE:
            return None, empty
        if params.goal_source is GoalSource.OVERRIDE:
            assert params.goal_override_xy is not None
            return np.asarray(params.goal_override_xy, np.float32), empty
        if params.goal_source is GoalSource.GROUND_TRUTH:
            assert encoding.ground_truth_goal is not None
            return encoding.ground_truth_goal[:2].copy(), empty
        assert encoding.goal_scores is not None
        final = self.final_score(encoding, params)
        top = np.argsort(-final)[: params.top_k].astype(np.int64)
        return encoding.goal_scores.vocabulary[top, :2].mean(axis=0).astype(np.float32), top

    def plan(self, encoding: SceneEncoding, params: PlanParams, cache: object | None = None) -> PlanResult:
        with self._lock:
            self.concurrent_calls += 1
            self.max_concurrent_calls = max(self.max_concurrent_calls, self.concurrent_calls)
        try:
            if self.plan_delay_s:
                time.sleep(self.plan_delay_s)
            return self._plan(encoding, params)
        finally:
            with self._lock:
                self.concurrent_calls -= 1
                self.planned.append(params)

    def _plan(self, encoding: SceneEncoding, params: PlanParams) -> PlanResult:
        rng = np.random.default_rng(params.seed)
        noise = rng.normal(size=(params.samples, NUM_POSES, 2)).astype(np.float32) * params.sigma * 10.0
        goal, top = self._goal(encoding, params)
        fraction = (np.arange(1, NUM_POSES + 1, dtype=np.float32) / NUM_POSES)[None, :, None]
        straight = np.array([32.0, 0.0], np.float32)
        shadow_xy = fraction * straight + noise  # goal-free pass, same noise
        target = straight if goal is None else goal
        samples = np.zeros((params.samples, NUM_POSES, 3), np.float32)
        samples[:, :, :2] = fraction * target + noise / params.steps
        if goal is None:
            chosen, chosen_index, scores = samples.mean(axis=0), None, np.zeros(params.samples, np.float32)
        else:
            dist = np.linalg.norm(samples[:, -1, :2] - goal, axis=1)
            prog = np.linalg.norm(samples[:, -1, :2], axis=1)
            scores = ((1 - params.scorer_lambda) * minmax(dist) - params.scorer_lambda * minmax(prog)).astype(
                np.float32)
            chosen_index = int(np.argmin(scores))
            chosen = samples[chosen_index]
        shadow = shadow_samples = deviation = None
        used_shadow, output, reason = False, chosen, "shadow off: output the scorer's pick"
        if params.shadow:
            shadow_samples = np.zeros_like(samples)
            shadow_samples[:, :, :2] = shadow_xy
            shadow = shadow_samples.mean(axis=0)
            if goal is not None:
                end = shadow[-1, :2]
                deviation = float(np.linalg.norm(end - goal) / max(np.linalg.norm(end), 1e-6))
                used_shadow = deviation > params.shadow_threshold
                output = shadow if used_shadow else chosen
                verdict = ">" if used_shadow else "<="
                what = "output the shadow" if used_shadow else "output the scorer's pick"
                reason = f"shadow deviation {deviation:.3f} {verdict} threshold {params.shadow_threshold:.3f}: {what}"
        return PlanResult(
            samples=samples, chosen_index=chosen_index, chosen=chosen, shadow=shadow, shadow_samples=shadow_samples,
            used_shadow=used_shadow, shadow_deviation=deviation, output=output, output_reason=reason,
            goal_xy=goal, goal_source=params.goal_source, top_k_indices=top, selection_scores=scores,
            denoise_steps=None, time_grid=np.linspace(0, 1, params.steps + 1).astype(np.float32), params=params,
            timings_ms={"selection": 0.01}, goal_final_score=self.final_score(encoding, params),
        )


class DictSource:
    """`tokens()` and `load_scene(token)` over scenes built in a temp folder."""

    def __init__(self, folder: Path, tokens: tuple[str, ...] = ("00000000000000a1", "00000000000000b2")) -> None:
        self._scenes = {token: make_scene(folder / token, token=token) for token in tokens}
        self.loads: list[str] = []

    def tokens(self) -> list[str]:
        return list(self._scenes)

    def load_scene(self, token: str) -> Scene:
        self.loads.append(token)
        return self._scenes[token]
