"""Every plan parameter in one table (`PARAM_SPECS`): its allowed range and why, its widget, its Re-plans plot and
whether recordings carry it; and the one check every entry point uses.

The limits, the page's sliders (`goalflow_viz.interactive.controls`), the Re-plans plots
(`goalflow_viz.recording.blueprint`), the scalars a re-plan logs and the recording properties are all derived from
the table, so a new parameter is one row. Entry points: the CLI flags (`goalflow_viz.cli.options` checks
`--sigma/--steps/--samples/--seed` while parsing, `scene` checks `--goal`), the Viser widgets (their ranges lie
inside these) and the Python API
(`GoalFlowPlanner.plan` and `with_defaults` call `check_plan_params`). Every refusal is one InvalidParameter line
that names the value, the range and why. Torch-free and without I/O, so the CLI checks flags before it imports
torch or loads anything.

Frames: the goal override is (x, y) in metres in the current ego frame (rear axle, x forward, y left).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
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

class ParamKind(StrEnum):
    """What kind of value a PlanParams field takes, and so how it is checked, shown and plotted."""

    NUMBER = "number"  # a finite int or float inside its Limit
    SWITCH = "switch"  # a bool
    CHOICE = "choice"  # a member of an enum
    GOAL = "goal"  # an (x, y) override goal, ego frame, or None


@dataclass(frozen=True)
class Widget:
    """How the control page shows a numeric or on/off field (data only: `goalflow_viz.interactive.controls` builds
    the widget from it). `view`: a slider range narrower than the limit, still inside it (a hand must be able to
    place a value, and each re-plan must stay interactive); None: the limit's own range. `box`: a number box
    instead of a slider (ranges too wide for one)."""

    label: str
    hint: str = ""
    step: float = 1.0
    view: tuple[float, float] | None = None
    box: bool = False


@dataclass(frozen=True)
class ParamSpec:
    """One PlanParams field: its rule, its widget, its Re-plans plot and whether recordings name it.

    Attributes:
        field: the PlanParams field.
        kind: how the value is checked (`check_plan_params`) and plotted (numbers and switches as scalars).
        limit: the allowed range of a NUMBER field, else None.
        choices: the enum of a CHOICE field, else None.
        widget: its slider, number box or checkbox on the page; None: set elsewhere (the goal folder) or not on
            the page.
        plot: the title of the Re-plans plot its scalar series joins (one plot per unit and scale, so a change of
            one parameter is not flattened by another's range); None: the "Other parameters" plot.
        recorded: sent in every recording's `goalflow` properties.
    """

    field: str
    kind: ParamKind
    limit: Limit | None = None
    choices: type[StrEnum] | None = None
    widget: Widget | None = None
    plot: str | None = None
    recorded: bool = True


_NOISE, _SAMPLES, _STEPS = "Noise σ", "Samples M", "Steps T, goal top-k"
_WEIGHTS, _SHADOW = "Schedule α, goal weights", "Scorer λ, shadow (on/off, threshold, β)"
GOAL_PLOT, SEED_PLOT = "Goal override (m)", "Seed"


def _number(field: str, low: float | None, high: float | None, integer: bool, why: str, widget: Widget | None,
            plot: str | None) -> ParamSpec:
    return ParamSpec(field, ParamKind.NUMBER, limit=Limit(field, low, high, integer, why), widget=widget, plot=plot)


# Every PlanParams field, in the order the page lists them. Slider views are narrower than the limits: each
# re-plan must stay interactive; the CLI and the API accept the whole limit.
PARAM_SPECS: tuple[ParamSpec, ...] = (
    _number("sigma", 0.0, 1.0, False, "sigma scales the start noise in the normalised trajectory space, x / 60 m "
            "and y / 15 m: 1 is already 60 m forward, 10x the training scale 0.1",
            Widget("noise sigma", "start-noise scale (test_scale)", 0.01, (0.0, 0.5)), _NOISE),
    _number("steps", 1, MAX_STEPS, True, "each step is one denoiser pass per flow, and a recording keeps every x_t",
            Widget("steps T", "Euler steps of the flow", 1, (1, 50)), _STEPS),
    _number("samples", 1, MAX_SAMPLES, True, _SAMPLES_WHY,
            Widget("samples M", "trajectories sampled per plan", 1, (1, 512)), _SAMPLES),
    _number("seed", 0, 2**64 - 1, True, "the noise generator takes an unsigned 64-bit seed",
            Widget("seed", "start-noise seed", 1, (0, 2**31 - 1), box=True), SEED_PLOT),  # JS numbers end at 2^53
    _number("alpha", 0.01, 100.0, False, "the schedule shift; outside it every step but one crowds at t = 0 or t = 1",
            Widget("schedule alpha", "time-schedule shift", 0.1, (0.1, 10.0)), _WEIGHTS),
    ParamSpec("goal_source", ParamKind.CHOICE, choices=GoalSource),
    ParamSpec("goal_override_xy", ParamKind.GOAL, plot=GOAL_PLOT),
    _number("top_k", 1, None, True, "vocabulary points averaged into the goal; at most the vocabulary size",
            Widget("goal top-k", "vocabulary points averaged into the goal", 1, (1, 256)), _STEPS),
    _number("distance_weight", 0.0, 1000.0, False, _WEIGHT_WHY,
            Widget("w distance", "weight of log softmax(im)", 0.05, (0.0, 10.0)), _WEIGHTS),
    _number("dac_weight", 0.0, 1000.0, False, _WEIGHT_WHY,
            Widget("w DAC", "weight of log sigmoid(dac) (theta)", 0.1, (0.0, 10.0)), _WEIGHTS),
    _number("progress_weight", 0.0, 1000.0, False, _WEIGHT_WHY + " (a negative progress weight is ignored as 0)",
            Widget("w progress", "goal progress bonus (ep_point_weight)", 0.05, (0.0, 5.0)), _WEIGHTS),
    _number("scorer_lambda", 0.0, 1.0, False, "the progress share of the trajectory score",
            Widget("scorer lambda", "progress share of the trajectory score", 0.05), _SHADOW),
    ParamSpec("shadow", ParamKind.SWITCH, widget=Widget("shadow trajectory"), plot=_SHADOW),
    _number("shadow_threshold", None, None, False, "<= 0 blends with beta, > 0 is compared with the deviation",
            Widget("shadow threshold", "cond_threshold; <= 0 blends", 0.05, (0.0, 5.0)), _SHADOW),
    ParamSpec("shadow_rule", ParamKind.CHOICE, choices=ShadowRule),
    _number("shadow_blend_beta", 0.0, 1.0, False, "the chosen trajectory's share of the blend", None, _SHADOW),
    ParamSpec("keep_denoise_steps", ParamKind.SWITCH, widget=Widget("keep x_t steps")),
)
SPEC_OF: Mapping[str, ParamSpec] = MappingProxyType({spec.field: spec for spec in PARAM_SPECS})
LIMITS: Mapping[str, Limit] = MappingProxyType(
    {spec.field: spec.limit for spec in PARAM_SPECS if spec.limit is not None})
GOAL_WHY = f"the goal is where the ego is at 4 s; {GOAL_LIMIT_M:g} m in 4 s is already 90 km/h"


def specs_of(kind: ParamKind) -> tuple[ParamSpec, ...]:
    """The rows of one kind, in table order."""
    return tuple(spec for spec in PARAM_SPECS if spec.kind is kind)


def param_scalars(params: PlanParams) -> dict[str, float]:
    """Every numeric and on/off field as a float (switches 0/1), plus the override goal's x and y when set: the
    series a re-plan logs (`plot_of` names each one's plot)."""
    out = {spec.field: float(getattr(params, spec.field)) for spec in PARAM_SPECS
           if spec.kind in (ParamKind.NUMBER, ParamKind.SWITCH)}
    if params.goal_override_xy is not None:
        out["goal_override_x"], out["goal_override_y"] = (float(v) for v in params.goal_override_xy)
    return out


def plot_of(series: str) -> str | None:
    """The Re-plans plot title of one `param_scalars` series (None: "Other parameters")."""
    if series in ("goal_override_x", "goal_override_y"):
        return SPEC_OF["goal_override_xy"].plot
    return SPEC_OF[series].plot


def recorded_properties(params: PlanParams) -> dict[str, str | int | float | bool]:
    """Every `recorded` field as a recording property: numbers and switches as they are, choices by value, the
    override goal as goal_override_x / _y (absent when there is none)."""
    props: dict[str, str | int | float | bool] = {}
    for spec in PARAM_SPECS:
        value = getattr(params, spec.field)
        if not spec.recorded:
            continue
        if spec.kind is ParamKind.CHOICE:
            props[spec.field] = value.value
        elif spec.kind is ParamKind.GOAL:
            if value is not None:
                props["goal_override_x"], props["goal_override_y"] = (float(v) for v in value)
        elif spec.kind is ParamKind.SWITCH:
            props[spec.field] = bool(value)
        else:
            props[spec.field] = int(value) if spec.limit is not None and spec.limit.integer else float(value)
    return props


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
    for spec in PARAM_SPECS:
        value = getattr(params, spec.field)
        if spec.kind is ParamKind.NUMBER:
            check_value(spec.field, value, high=vocabulary_size if spec.field == "top_k" else None)
        elif spec.kind is ParamKind.SWITCH:
            if not isinstance(value, bool):
                raise InvalidParameter(f"{spec.field} must be True or False, got {_shown(value)}")
        elif spec.kind is ParamKind.CHOICE:
            assert spec.choices is not None
            if not isinstance(value, spec.choices):
                choices = ", ".join(member.value for member in spec.choices)
                raise InvalidParameter(f"{spec.field} must be one of {choices}, got {_shown(value)}")
        elif value is not None:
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


# every PlanParams field has a row; a test keeps it so when a field is added
RULED_FIELDS = frozenset(SPEC_OF)
