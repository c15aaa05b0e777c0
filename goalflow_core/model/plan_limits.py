"""The allowed range of every plan parameter, with the reason for it, and the one check every entry point uses.

Entry points: the CLI flags (`goalflow_viz.options` checks `--sigma/--steps/--samples/--seed` while parsing, `scene`
checks `--goal`), the Viser widgets (their ranges lie inside these, see `goalflow_viz.controls`) and the Python API
(`GoalFlowPlanner.plan` and `with_defaults` call `check_plan_params`). Every refusal is one InvalidParameter line
that names the value, the range and why. Torch-free and without I/O, so the CLI checks flags before it imports
torch or loads anything.

Frames: the goal override is (x, y) in metres in the current ego frame (rear axle, x forward, y left).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.types import GoalSource, PlanParams, ShadowRule

MAX_STEPS = 100
MAX_SAMPLES = 4096
GOAL_LIMIT_M = 100.0  # |x| and |y| of a goal override
OFFICIAL_WIDTH = 1024  # d_model of the released model, the widest config this tool builds
PLAN_MEMORY_BUDGET_BYTES = 8 * 2**30  # one plan's working set; a laptop still has room for the viewer beside it

# Calibrated on the CPU (peak RSS of `plan`, both flows, shadow on): ~84 KB a sample at width 128 and ~790 KB at
# width 1024 (activations of 14 tokens x width, about 14 float32 copies alive at once), and ~5 KB per kept step per
# sample for the x_t path (the (12, 30) tokens stacked, decoded and sliced).
_ACTIVATION_COPIES = 14
_TOKENS = 14  # 12 trajectory tokens + 2 condition rows
_PATH_BYTES_PER_STEP = 5040


def plan_memory_bytes(samples: int, steps: int, d_model: int, keep_path: bool) -> int:
    """Estimated peak bytes of one `plan` call with M = samples, S = steps at width `d_model` (CPU, float32)."""
    per_sample = _TOKENS * d_model * 4 * _ACTIVATION_COPIES
    if keep_path:
        per_sample += (steps + 1) * _PATH_BYTES_PER_STEP
    return samples * per_sample


def _gigabytes(n_bytes: float) -> str:
    return f"{n_bytes / 1e9:.1f} GB"


@dataclass(frozen=True)
class Limit:
    """The closed range [low, high] of one numeric PlanParams field (None: unbounded on that side; every value
    must still be finite) and why the range is what it is."""

    field: str
    low: float | None
    high: float | None
    integer: bool
    why: str

    def range_text(self, high: float | None = None) -> str:
        """'[low, high]' as a user would type the bounds (integers in full, not 1.8e+19)."""
        top = self.high if high is None else high
        return f"[{self._bound(self.low, '-inf')}, {self._bound(top, 'inf')}]"

    def _bound(self, value: float | None, unbounded: str) -> str:
        if value is None:
            return unbounded
        return str(int(value)) if self.integer else f"{value:g}"


_SAMPLES_WHY = (
    f"every sample is denoised, scored and logged; {MAX_SAMPLES} samples with {MAX_STEPS} kept steps need about "
    f"{_gigabytes(plan_memory_bytes(MAX_SAMPLES, MAX_STEPS, OFFICIAL_WIDTH, True))} at the official width"
)
_WEIGHT_WHY = "a negative goal-score weight reverses what it rewards, and only the weights' ratios matter"

LIMITS: Mapping[str, Limit] = MappingProxyType({limit.field: limit for limit in (
    Limit("sigma", 0.0, 1.0, False, "sigma scales the start noise in the normalised trajectory space, x / 60 m "
                                    "and y / 15 m: 1 is already 60 m forward, 10x the training scale 0.1"),
    Limit("steps", 1, MAX_STEPS, True, "each step is one denoiser pass per flow, and a recording keeps every x_t"),
    Limit("samples", 1, MAX_SAMPLES, True, _SAMPLES_WHY),
    Limit("seed", 0, 2**64 - 1, True, "the noise generator takes an unsigned 64-bit seed"),
    Limit("alpha", 0.01, 100.0, False, "the schedule shift; outside it every step but one crowds at t = 0 or t = 1"),
    Limit("top_k", 1, None, True, "vocabulary points averaged into the goal; at most the vocabulary size"),
    Limit("distance_weight", 0.0, 1000.0, False, _WEIGHT_WHY),
    Limit("dac_weight", 0.0, 1000.0, False, _WEIGHT_WHY),
    Limit("progress_weight", 0.0, 1000.0, False, _WEIGHT_WHY + " (a negative progress weight is ignored as 0)"),
    Limit("scorer_lambda", 0.0, 1.0, False, "the progress share of the trajectory score"),
    Limit("shadow_threshold", None, None, False, "<= 0 blends with beta, > 0 is compared with the deviation"),
    Limit("shadow_blend_beta", 0.0, 1.0, False, "the chosen trajectory's share of the blend"),
)})
GOAL_WHY = f"the goal is where the ego is at 4 s; {GOAL_LIMIT_M:g} m in 4 s is already 90 km/h"
_BOOL_FIELDS = ("shadow", "keep_denoise_steps")
_ENUM_FIELDS: Mapping[str, type] = MappingProxyType({"goal_source": GoalSource, "shadow_rule": ShadowRule})
# every PlanParams field has a rule above; a test keeps it so when a field is added
RULED_FIELDS = frozenset((*LIMITS, *_BOOL_FIELDS, *_ENUM_FIELDS, "goal_override_xy"))


def _shown(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value) if isinstance(value, str) else f"{value}"


def check_value(field: str, value: object, name: str | None = None, high: float | None = None) -> int | float:
    """`value` of the numeric PlanParams field `field`, as int or float; InvalidParameter (one line) when it is not
    a finite number of the right kind inside LIMITS[field]. `name` is how the user wrote it (e.g. "--steps");
    `high` overrides an open upper bound (top_k: the vocabulary size)."""
    limit = LIMITS[field]
    name = name or field
    kind = "an integer" if limit.integer else "a number"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidParameter(f"{name} must be {kind}, got {_shown(value)}")
    if not math.isfinite(float(value)):
        raise InvalidParameter(f"{name} must be a finite number, got {_shown(value)}")
    if limit.integer and not isinstance(value, numbers.Integral):  # 5.0 too: torch wants a real int for steps
        raise InvalidParameter(f"{name} must be an integer, got {_shown(value)}")
    number = int(value) if limit.integer else float(value)
    top = limit.high if high is None else high
    if (limit.low is not None and number < limit.low) or (top is not None and number > top):
        raise InvalidParameter(f"{name} must be in {limit.range_text(top)}, got {_shown(value)} ({limit.why})")
    return number


def check_goal_xy(value: object, name: str = "goal_override_xy") -> tuple[float, float]:
    """A goal override as (x, y) floats; InvalidParameter unless two finite numbers within +-GOAL_LIMIT_M."""
    try:
        x, y = (float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be two numbers (x, y) in metres, got {_shown(value)}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidParameter(f"{name} must be two finite numbers in metres, got ({x:g}, {y:g})")
    if max(abs(x), abs(y)) > GOAL_LIMIT_M:
        raise InvalidParameter(f"{name} must have |x|, |y| <= {GOAL_LIMIT_M:g} m, got ({x:g}, {y:g}) ({GOAL_WHY})")
    return x, y


def check_plan_params(params: PlanParams, vocabulary_size: int | None = None, d_model: int | None = None) -> None:
    """InvalidParameter (one line) for the first field of `params` that is out of its range, of the wrong type or not
    finite. With `vocabulary_size`, top_k is bounded by it; with `d_model`, the plan's memory estimate must fit
    PLAN_MEMORY_BUDGET_BYTES."""
    for field in fields(PlanParams):
        value = getattr(params, field.name)
        if field.name in LIMITS:
            check_value(field.name, value, high=vocabulary_size if field.name == "top_k" else None)
        elif field.name in _BOOL_FIELDS:
            if not isinstance(value, bool):
                raise InvalidParameter(f"{field.name} must be True or False, got {_shown(value)}")
        elif field.name in _ENUM_FIELDS:
            enum = _ENUM_FIELDS[field.name]
            if not isinstance(value, enum):
                choices = ", ".join(member.value for member in enum)
                raise InvalidParameter(f"{field.name} must be one of {choices}, got {_shown(value)}")
        elif field.name == "goal_override_xy" and value is not None:
            check_goal_xy(value)
    if d_model is not None:
        need = plan_memory_bytes(params.samples, params.steps, d_model, params.keep_denoise_steps)
        if need > PLAN_MEMORY_BUDGET_BYTES:
            kept = f" with {params.steps} kept steps" if params.keep_denoise_steps else ""
            raise InvalidParameter(
                f"{params.samples} samples{kept} at width {d_model} need about {_gigabytes(need)}, over the "
                f"{_gigabytes(PLAN_MEMORY_BUDGET_BYTES)} budget of one plan; lower samples or steps, or turn off "
                "keep_denoise_steps"
            )
