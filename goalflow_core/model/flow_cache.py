"""Reuse of flow integrations between re-plans of one encoded scene.

A re-plan runs up to two flows: the conditioned one and the goal-free shadow one. Each is a deterministic function of
the scene encoding, the start noise (samples M, sigma, seed), the time grid (steps T, alpha) and its goal token, and
nothing else: the goal weights, top-k, the scorer's lambda and the shadow threshold act only before (choosing the goal)
or after (selection). So a slider that leaves a flow's inputs unchanged can take that flow from here: moving the goal
override re-runs only the conditioned flow, moving lambda or the shadow threshold re-runs neither.

Entries are exact results, not approximations; the cache is opt-in (`GoalFlowPlanner.plan(..., cache=)`), owned by
the caller and tied to one encoding object (a different encoding empties it).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from goalflow_core.model.types import SceneEncoding


@dataclass(frozen=True)
class FlowKey:
    """Everything one flow integration depends on, given the planner and the encoding.

    Attributes:
        samples, sigma, seed: the start noise.
        steps, alpha: the shifted time grid.
        goal_xy: the goal token's point (metres, ego frame), or None for the goal-free (shadow / goal source none)
            flow.
    """

    samples: int
    sigma: float
    seed: int
    steps: int
    alpha: float
    goal_xy: tuple[float, float] | None


@dataclass(frozen=True)
class FlowRun:
    """One integrated flow, decoded.

    Attributes:
        decoded: (M, 12, 3) float32 x_1 decoded to poses (x, y, heading), ego frame; token 0 is the start pose.
        steps: (S+1, M, 8, 3) float32 decoded x_t at every grid time (x_0 first), or None when not kept.
    """

    decoded: np.ndarray
    steps: np.ndarray | None


class FlowCache:
    """Least-recently-used store of FlowRuns for one encoding.

    Args:
        capacity: entries kept (a conditioned and a shadow flow per parameter set: 8 keeps the last four sets).
    """

    def __init__(self, capacity: int = 8) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._encoding: SceneEncoding | None = None
        self._runs: OrderedDict[FlowKey, FlowRun] = OrderedDict()

    def __len__(self) -> int:
        return len(self._runs)

    def get(self, encoding: SceneEncoding, key: FlowKey, need_steps: bool) -> FlowRun | None:
        """The stored run for `key` (with its x_t steps when `need_steps`), or None."""
        if encoding is not self._encoding:
            return None
        run = self._runs.get(key)
        if run is None or (need_steps and run.steps is None):
            return None
        self._runs.move_to_end(key)
        return run

    def contains(self, encoding: SceneEncoding, key: FlowKey, need_steps: bool) -> bool:
        """Whether `get` would return a run (without touching the recency order)."""
        run = self._runs.get(key) if encoding is self._encoding else None
        return run is not None and not (need_steps and run.steps is None)

    def put(self, encoding: SceneEncoding, key: FlowKey, run: FlowRun) -> None:
        """Store `run`; a new encoding first empties the cache."""
        if encoding is not self._encoding:
            self._encoding = encoding
            self._runs.clear()
        self._runs[key] = run
        self._runs.move_to_end(key)
        while len(self._runs) > self.capacity:
            self._runs.popitem(last=False)
