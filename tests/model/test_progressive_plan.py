"""Progressive plans: a provisional stage from the first K rows of the seeded noise, then exactly `plan`'s result;
the cost estimate that decides K, and how both use a FlowCache."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.flow_cache import FlowCache
from goalflow_core.model.plan_cost import (
    MIN_PROVISIONAL_SAMPLES,
    PlanCostModel,
    denoiser_flops_per_row,
    provisional_sample_count,
)
from goalflow_core.model.types import GoalSource
from tests.model.planner_fixtures import assert_same_plan, random_inputs, small_planner


@pytest.fixture(scope="module")
def setup():
    planner = small_planner()
    encoding = planner.encode(random_inputs(planner.config, 1), token="0123456789abcdef")
    params = planner.with_defaults(samples=32, steps=3)
    return planner, encoding, params


def test_final_result_equals_plan_and_provisional_uses_the_first_rows(setup) -> None:
    planner, encoding, params = setup
    plain = planner.plan(encoding, params)
    results = list(planner.plan_progressive(encoding, params, provisional_samples=8))
    assert [r.provisional for r in results] == [True, False]
    provisional, final = results
    assert_same_plan(final, plain)
    assert final.stage_label == "32 samples" and provisional.stage_label == "provisional: 8 of 32 samples"
    assert provisional.samples.shape == (8, 8, 3) and provisional.shadow_samples.shape == (8, 8, 3)
    assert provisional.params == params and 0 <= provisional.chosen_index < 8
    # the same start noise rows: equal to the full run's first rows up to matmul rounding at another batch size
    np.testing.assert_allclose(provisional.samples, plain.samples[:8], atol=1e-4, rtol=0)
    np.testing.assert_allclose(provisional.shadow_samples, plain.shadow_samples[:8], atol=1e-4, rtol=0)


def test_every_goal_source_and_denoise_steps_stay_exact(setup) -> None:
    planner, encoding, params = setup
    for changes in ({"goal_source": GoalSource.NONE}, {"shadow": False}, {"keep_denoise_steps": True},
                    {"goal_source": GoalSource.OVERRIDE, "goal_override_xy": (12.0, -2.0)}):
        p = replace(params, **changes)
        *_, final = planner.plan_progressive(encoding, p, provisional_samples=8)
        assert_same_plan(final, planner.plan(encoding, p))
    first = next(planner.plan_progressive(encoding, replace(params, keep_denoise_steps=True), provisional_samples=8))
    assert first.provisional and first.denoise_steps.shape == (params.steps + 1, 8, 8, 3)


def test_flow_cache_interplay(setup) -> None:
    planner, encoding, params = setup
    cache = FlowCache()
    stream = planner.plan_progressive(encoding, params, cache, provisional_samples=8)
    provisional = next(stream)
    assert provisional.provisional and len(cache) == 0  # partial runs are never stored
    final = next(stream)
    assert len(cache) == 2 and final.reused_flows == ()
    assert_same_plan(final, planner.plan(encoding, params))

    estimate = planner.estimate_plan(encoding, params, cache)
    assert estimate.flows_to_run == 0 and estimate.full_ms == 0 and not estimate.progressive
    again = list(planner.plan_progressive(encoding, params, cache))  # all cached: no provisional stage
    assert len(again) == 1 and again[0].reused_flows == ("flow", "shadow_flow")
    assert_same_plan(again[0], final)

    forced = next(planner.plan_progressive(encoding, params, cache, provisional_samples=8))
    assert forced.provisional and np.array_equal(forced.samples, final.samples[:8])  # sliced from the cached run
    moved = replace(params, goal_source=GoalSource.OVERRIDE, goal_override_xy=(9.0, 1.0))
    assert planner.estimate_plan(encoding, moved, cache).flows_to_run == 1  # the shadow flow is cached


def test_stream_is_lazy_and_bad_params_raise_before_it(setup) -> None:
    planner, encoding, params = setup
    with pytest.raises(InvalidParameter):
        planner.plan_progressive(encoding, replace(params, samples=0))
    with pytest.raises(InvalidParameter, match="provisional_samples"):
        planner.plan_progressive(encoding, params, provisional_samples=-1)
    assert len(list(planner.plan_progressive(encoding, params, provisional_samples=0))) == 1
    assert len(list(planner.plan_progressive(encoding, params, provisional_samples=32))) == 1  # K >= M: one stage
    cache = FlowCache()
    stream = planner.plan_progressive(encoding, params, cache, provisional_samples=8)
    assert len(cache) == 0
    next(stream)
    stream.close()  # a newer slider value arrived: the full plan never runs
    assert len(cache) == 0


def test_estimate_decides_k_from_the_measured_cost(setup) -> None:
    planner, encoding, params = setup
    planner.plan(encoding, params)
    assert planner.cost_model.measured
    estimate = planner.estimate_plan(encoding, params)
    assert estimate.flows_to_run == 2 and estimate.full_ms > 0
    assert estimate.ms_per_sample == pytest.approx(estimate.full_ms / params.samples)
    slow = PlanCostModel(denoiser_flops_per_row(1024, 8, 1024), prior_gflops=200.0)
    official = slow.estimate(samples=128, steps=5, flows_to_run=2)  # the official denoiser on a 2-core CPU
    assert official.full_ms > 5000 and official.provisional_samples == MIN_PROVISIONAL_SAMPLES
    assert official.provisional_ms == pytest.approx(official.full_ms * 8 / 128)


def test_provisional_sample_rule() -> None:
    assert provisional_sample_count(32, ms_per_sample=1.0, full_ms=32.0) is None  # under the threshold
    # the demo config at ~0.8 ms per sample (100 ms per plan): a first stage of 8, within 12 ms of samples
    assert provisional_sample_count(128, ms_per_sample=0.8, full_ms=102.4) == 8
    assert provisional_sample_count(1024, ms_per_sample=0.1, full_ms=102.4) == 120  # 12 ms of samples, x8
    assert provisional_sample_count(1024, ms_per_sample=0.001, full_ms=40.0) == 256  # capped at M / 4
    assert provisional_sample_count(128, ms_per_sample=50.0, full_ms=6400.0) == 8  # at least 8
    assert provisional_sample_count(16, ms_per_sample=50.0, full_ms=800.0) is None  # too few samples to split
    model = PlanCostModel(flops_per_row=1e9, prior_gflops=100.0)
    assert model.ms_per_row_call() == pytest.approx(10.0) and not model.measured
    model.observe(rows=10, calls=2, elapsed_ms=400.0)  # 20 GFLOP in 0.4 s
    assert model.measured and model.gflops == pytest.approx(50.0)
