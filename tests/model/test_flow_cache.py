"""FlowCache: re-plans reuse exactly the flows whose inputs did not change, and give the uncached result."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.flow_cache import FlowCache, FlowKey, FlowRun
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import GoalSource, ModelInputs, PlanResult
from goalflow_core.model.vocabulary import synthetic_vocabulary


@pytest.fixture(scope="module")
def planner_and_encodings():
    torch.manual_seed(0)
    config = GoalFlowConfig.demo()
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size, seed=0)
    planner = GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary, GoalFlowNaviModel(config, vocabulary))
    h, w = config.perception.camera_size
    encodings = []
    for seed in (1, 2):
        gen = torch.Generator().manual_seed(seed)
        inputs = ModelInputs(
            camera=torch.rand(1, 3, h, w, generator=gen),
            lidar=(torch.rand(1, 1, 256, 256, generator=gen) > 0.97).float(),
            status=torch.tensor([[0.0, 1.0, 0.0, 0.0, 6.0, 0.1, 0.2, 0.0]]),
        )
        encodings.append(planner.encode(inputs, token=f"{seed:016x}"))
    return planner, encodings


def _same(a: PlanResult, b: PlanResult) -> None:
    for name in ("samples", "chosen", "output", "selection_scores", "shadow", "shadow_samples"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)
    assert (a.chosen_index, a.used_shadow, a.output_reason) == (b.chosen_index, b.used_shadow, b.output_reason)


def test_each_slider_reuses_only_the_flows_it_leaves_unchanged(planner_and_encodings) -> None:
    planner, (encoding, _) = planner_and_encodings
    base = replace(planner.config.plan, samples=16, goal_source=GoalSource.OVERRIDE, goal_override_xy=(12.0, 1.0))
    cache = FlowCache(capacity=64)  # room for every move below: eviction is tested separately
    assert planner.plan(encoding, base, cache).reused_flows == ()
    moves = [  # (params, flows a cache must reuse)
        (base, ("flow", "shadow_flow")),
        (replace(base, scorer_lambda=0.7), ("flow", "shadow_flow")),
        (replace(base, shadow_threshold=0.05), ("flow", "shadow_flow")),
        (replace(base, shadow=False), ("flow",)),
        (replace(base, goal_override_xy=(20.0, -3.0)), ("shadow_flow",)),
        (replace(base, sigma=0.2), ()),
        (replace(base, steps=3), ()),
        (replace(base, seed=4), ()),
        (replace(base, samples=12), ()),
        (replace(base, alpha=1.0), ()),
        (replace(base, keep_denoise_steps=True), ("shadow_flow",)),  # stored without x_t steps: integrate again
        (replace(base, keep_denoise_steps=True, scorer_lambda=0.5), ("flow", "shadow_flow")),
        (replace(base, goal_source=GoalSource.PREDICTED), ("shadow_flow",)),
        (replace(base, goal_source=GoalSource.PREDICTED, top_k=15, dac_weight=4.5), ("flow", "shadow_flow")),
        (replace(base, goal_source=GoalSource.NONE), ("flow",)),  # the goal-free flow is the shadow flow
    ]
    for params, expected in moves:
        cached = planner.plan(encoding, params, cache)
        assert cached.reused_flows == expected, params
        _same(cached, planner.plan(encoding, params))  # exactly what an uncached plan gives


def test_cache_is_tied_to_one_encoding_and_bounded(planner_and_encodings) -> None:
    planner, (first, second) = planner_and_encodings
    params = replace(planner.config.plan, samples=8)
    cache = FlowCache(capacity=3)
    planner.plan(first, params, cache)
    other = planner.plan(second, params, cache)
    assert other.reused_flows == ()  # another scene's flows are never reused
    _same(other, planner.plan(second, params))
    assert planner.plan(first, params, cache).reused_flows == ()  # switching back re-integrates
    for seed in range(1, 4):
        planner.plan(first, replace(params, seed=seed, shadow=False), cache)
    assert len(cache) == 3  # least recently used entries dropped
    assert planner.plan(first, replace(params, seed=3, shadow=False), cache).reused_flows == ("flow",)
    assert planner.plan(first, params, cache).reused_flows == ()


def test_cached_arrays_are_read_only_and_results_are_copies(planner_and_encodings) -> None:
    planner, (encoding, _) = planner_and_encodings
    params = replace(planner.config.plan, samples=8, keep_denoise_steps=True)
    cache = FlowCache()
    result = planner.plan(encoding, params, cache)
    result.output[:] = 0.0  # results are the caller's to change
    result.samples[:] = 0.0
    again = planner.plan(encoding, params, cache)
    assert again.reused_flows == ("flow", "shadow_flow") and np.abs(again.samples).sum() > 0
    with pytest.raises(ValueError):
        again.denoise_steps[0, 0, 0, 0] = 1.0
    key = FlowKey(8, 0.1, 0, 5, 3.0, None)
    run = FlowRun(decoded=np.zeros((8, 12, 3), np.float32), steps=None)
    cache.put(encoding, key, run)
    assert cache.get(encoding, key, need_steps=False) is run and cache.get(encoding, key, need_steps=True) is None
    with pytest.raises(ValueError, match="capacity"):
        FlowCache(0)
