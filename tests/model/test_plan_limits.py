"""One validation of plan parameters: every field has a rule; out-of-range, non-finite and mistyped values are one
InvalidParameter line that names the value, the range and why; the planner checks before it does any work; the
memory estimate bounds samples so that any flag value that passes fits the budget at the shipped widths."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.goalflow import GoalFlowTrajModel
from goalflow_core.model.plan_limits import (
    LIMITS,
    MAX_SAMPLES,
    MAX_STEPS,
    OFFICIAL_WIDTH,
    PLAN_MEMORY_BUDGET_BYTES,
    RULED_FIELDS,
    check_goal_xy,
    check_plan_params,
    check_value,
    plan_memory_bytes,
)
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import GoalSource, PlanParams, SceneEncoding

NAN, INF = float("nan"), float("inf")
VOCABULARY_SIZE = 1024


def test_every_plan_params_field_has_a_rule() -> None:
    assert {f.name for f in dataclasses.fields(PlanParams)} == RULED_FIELDS


@pytest.mark.parametrize("config", [GoalFlowConfig.demo(), GoalFlowConfig.official()], ids=lambda c: c.name)
def test_shipped_defaults_pass(config: GoalFlowConfig) -> None:
    check_plan_params(config.plan, config.goal.vocabulary_size, config.d_model)


BAD = [
    ("sigma", 1e9, "must be in [0, 1]"), ("sigma", NAN, "finite"), ("sigma", INF, "finite"),
    ("sigma", -0.1, "must be in [0, 1]"),
    ("steps", 10000, "must be in [1, 100]"), ("steps", 0, "must be in [1, 100]"), ("steps", 5.0, "integer"),
    ("steps", True, "integer"),
    ("samples", 100000, "must be in [1, 4096]"), ("samples", 0, "must be in [1, 4096]"),
    ("seed", -1, "must be in [0, 18446744073709551615]"), ("seed", 2**64, "must be in"),
    ("alpha", 0.0, "must be in [0.01, 100]"), ("alpha", INF, "finite"), ("alpha", 1e6, "must be in"),
    ("top_k", 0, f"must be in [1, {VOCABULARY_SIZE}]"), ("top_k", VOCABULARY_SIZE + 1, "must be in"),
    ("distance_weight", -1.0, "must be in [0, 1000]"), ("dac_weight", NAN, "finite"),
    ("progress_weight", -0.5, "ignored as 0"), ("scorer_lambda", 1.5, "must be in [0, 1]"),
    ("shadow_threshold", NAN, "finite"), ("shadow_blend_beta", 2.0, "must be in [0, 1]"),
    ("goal_override_xy", (INF, 0.0), "finite"), ("goal_override_xy", (NAN, NAN), "finite"),
    ("goal_override_xy", (101.0, 0.0), "<= 100 m"), ("goal_override_xy", "ab", "two numbers"),
    ("goal_source", "predicted", "one of predicted, ground_truth, override, none"),
    ("shadow_rule", None, "one of code_goal_deviation"), ("shadow", "yes", "True or False"),
    ("keep_denoise_steps", 1, "True or False"),
]


@pytest.mark.parametrize(("field", "value", "says"), BAD, ids=[f"{f}={v!r}" for f, v, _ in BAD])
def test_bad_values_are_one_line_naming_field_range_and_why(field: str, value: object, says: str) -> None:
    params = dataclasses.replace(PlanParams(), **{field: value})
    with pytest.raises(InvalidParameter) as info:
        check_plan_params(params, VOCABULARY_SIZE)
    message = str(info.value)
    assert "\n" not in message and message.startswith(field) and says in message
    if "must be in" in says and field in LIMITS:
        assert LIMITS[field].why in message  # a range refusal says why the range is what it is


def test_limits_themselves_are_accepted() -> None:
    edges = PlanParams(sigma=1.0, steps=MAX_STEPS, samples=MAX_SAMPLES, seed=2**64 - 1, alpha=0.01,
                       top_k=VOCABULARY_SIZE, goal_override_xy=(100.0, -100.0), shadow_threshold=-3.0,
                       dac_weight=1000, keep_denoise_steps=True)
    check_plan_params(edges, VOCABULARY_SIZE, OFFICIAL_WIDTH)
    check_plan_params(dataclasses.replace(edges, sigma=0.0, steps=1, samples=1, seed=np.int64(0)), VOCABULARY_SIZE)


def test_check_value_names_the_flag_and_converts() -> None:
    assert check_value("steps", np.int64(7), "--steps") == 7 and type(check_value("steps", 7)) is int
    assert type(check_value("sigma", 1)) is float
    with pytest.raises(InvalidParameter, match=r"^--steps must be in \[1, 100\], got 10000 \(each step"):
        check_value("steps", 10000, "--steps")
    assert check_goal_xy([3, -4]) == (3.0, -4.0)
    with pytest.raises(InvalidParameter, match=r"^--goal must be two finite numbers in metres, got \(inf, 0\)"):
        check_goal_xy((INF, 0.0), "--goal")


def test_memory_estimate_bounds_samples() -> None:
    # flags that pass the static limits fit the budget at the widest shipped config, kept path and all
    assert plan_memory_bytes(MAX_SAMPLES, MAX_STEPS, OFFICIAL_WIDTH, True) <= PLAN_MEMORY_BUDGET_BYTES
    # the estimate grows with each of samples, kept steps and width
    base = plan_memory_bytes(128, 5, 128, True)
    assert plan_memory_bytes(256, 5, 128, True) == 2 * base
    assert plan_memory_bytes(128, 50, 128, True) > base > plan_memory_bytes(128, 5, 128, False)
    assert plan_memory_bytes(128, 5, 1024, True) > base
    # a wider model than we ship: the static limits pass, the estimate refuses and says what to lower
    wide = PlanParams(samples=MAX_SAMPLES, steps=MAX_STEPS, keep_denoise_steps=True)
    with pytest.raises(InvalidParameter, match=r"^4096 samples with 100 kept steps at width 8192 need about .* GB"):
        check_plan_params(wide, VOCABULARY_SIZE, d_model=8192)
    check_plan_params(dataclasses.replace(wide, samples=64), VOCABULARY_SIZE, d_model=8192)


@pytest.fixture(scope="module")
def planner() -> GoalFlowPlanner:
    torch.manual_seed(0)
    config = GoalFlowConfig.demo()
    vocabulary = np.zeros((config.goal.vocabulary_size, 3), np.float32)
    vocabulary[:, 0] = np.linspace(1.0, 50.0, config.goal.vocabulary_size)
    return GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary)


def _encoding(d_model: int) -> SceneEncoding:
    return SceneEncoding("t", np.zeros((1, 8, 8)), torch.zeros(64, d_model), np.zeros((7, 1, 1)), np.zeros((0, 5)),
                         np.zeros(0), torch.zeros(d_model), None, None)


def test_planner_checks_before_any_work(planner: GoalFlowPlanner) -> None:
    for change in ({"steps": 10000}, {"samples": 100000}, {"sigma": 1e9}, {"sigma": NAN},
                   {"goal_source": GoalSource.OVERRIDE, "goal_override_xy": (INF, 0.0)},
                   {"top_k": planner.vocabulary.shape[0] + 1}):
        with pytest.raises(InvalidParameter):
            planner.with_defaults(**change)
        with pytest.raises(InvalidParameter):  # the API path: PlanParams built by hand go through the same check
            planner.plan(_encoding(planner.config.d_model), dataclasses.replace(planner.config.plan, **change))
    ok = planner.with_defaults(samples=2, steps=MAX_STEPS, goal_source=GoalSource.OVERRIDE,
                               goal_override_xy=(20.0, 0.0), keep_denoise_steps=True)
    result = planner.plan(_encoding(planner.config.d_model), ok)
    assert result.denoise_steps.shape == (MAX_STEPS + 1, 2, 8, 3) and np.isfinite(result.output).all()
