"""What several commands share: option aliases declared once (Annotated types for Typer parameters), the plan flags
as PlanParams changes, and the loud warning frame.

The plan flags are checked against `goalflow_core.model.plan_limits` while the command line is parsed, so a bad value
is one line before anything is loaded (the same limits bound the sliders and the Python API).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.plan_limits import LIMITS, check_goal_xy, check_value
from goalflow_core.model.types import GoalSource


def plan_flag_check(field: str, flag: str) -> Callable[[float | None], float | None]:
    """A Typer callback that refuses `flag`'s value (InvalidParameter, one line) when it is outside LIMITS[field]."""

    def check(value: float | None) -> float | None:
        return None if value is None else check_value(field, value, flag)

    return check


def _range(field: str) -> str:
    return LIMITS[field].range_text()


def plan_changes_from_flags(
    *, sigma: float | None, steps: int | None, samples: int | None, seed: int | None,
    goal_xy: tuple[float, float] | None, goal_source: GoalSource | None, keep_denoise_steps: bool | None,
) -> dict[str, object]:
    """PlanParams field -> value for the plan flags that were given (None = keep the config default);
    `--goal X,Y` means an override goal. Each value is checked against `plan_limits` (InvalidParameter naming the
    flag), whoever calls this: the parsers check too, but an API caller may not have gone through them."""
    changes: dict[str, object] = {}
    if keep_denoise_steps is not None:
        changes["keep_denoise_steps"] = keep_denoise_steps
    for name, value in (("sigma", sigma), ("steps", steps), ("samples", samples), ("seed", seed)):
        if value is not None:
            changes[name] = check_value(name, value, f"--{name}")
    if goal_xy is not None:
        changes["goal_source"] = GoalSource.OVERRIDE
        changes["goal_override_xy"] = check_goal_xy(goal_xy, "--goal")
    elif goal_source is not None:
        changes["goal_source"] = goal_source
    return changes


COMPARE_SWITCHES: tuple[str, ...] = ("shadow",)  # on/off fields a --compare set may change
COMPARE_EXAMPLE = "--compare sigma=0.2,steps=1"


def _compare_number(field: str, text: str, flag: str) -> int | float:
    try:
        value: int | float = int(text) if LIMITS[field].integer else float(text)
    except ValueError:
        kind = "an integer" if LIMITS[field].integer else "a number"
        raise InvalidParameter(f"{flag}: {field} must be {kind}, got {text!r} (e.g. {COMPARE_EXAMPLE})") from None
    return check_value(field, value, f"{flag} {field}")


def parse_compare_params(text: str, flag: str = "--compare") -> dict[str, object]:
    """`FIELD=VALUE,...` (plan B's parameter changes from plan A's) -> PlanParams field -> value, each checked by
    the same limits as the plan flags (InvalidParameter, one line, naming the field). Fields: the numeric plan
    fields (sigma, steps, samples, seed, alpha, top_k, the weights, scorer_lambda, shadow_threshold ...), shadow
    (on/off), goal_source (predicted, ground_truth, none) and goal=X;Y (an override goal, metres)."""
    changes: dict[str, object] = {}
    for item in (part.strip() for part in text.split(",")):
        field, sep, raw = item.partition("=")
        field, raw = field.strip().replace("-", "_"), raw.strip()
        if not sep or not field or not raw:
            raise InvalidParameter(f"{flag} {text!r}: expected FIELD=VALUE pairs separated by commas, e.g. "
                                   f"{COMPARE_EXAMPLE}")
        if field in changes or (field == "goal" and "goal_override_xy" in changes):
            raise InvalidParameter(f"{flag}: {field} is given twice")
        if field in LIMITS:
            changes[field] = _compare_number(field, raw, flag)
        elif field in COMPARE_SWITCHES:
            if raw.lower() not in ("on", "off", "true", "false", "1", "0"):
                raise InvalidParameter(f"{flag}: {field} must be on or off, got {raw!r}")
            changes[field] = raw.lower() in ("on", "true", "1")
        elif field == "goal_source":
            options = [s.value for s in GoalSource if s is not GoalSource.OVERRIDE]
            if raw not in options:
                raise InvalidParameter(f"{flag}: goal_source must be one of {', '.join(options)} (an override is "
                                       f"goal=X;Y), got {raw!r}")
            changes[field] = GoalSource(raw)
        elif field == "goal":
            try:
                xy = tuple(float(v) for v in raw.split(";"))
            except ValueError:
                xy = ()
            if len(xy) != 2:
                raise InvalidParameter(f"{flag}: goal must be X;Y in metres, e.g. goal=25;-3.5, got {raw!r}")
            changes["goal_source"] = GoalSource.OVERRIDE
            changes["goal_override_xy"] = check_goal_xy(xy, f"{flag} goal")
        else:
            known = ", ".join([*LIMITS, *COMPARE_SWITCHES, "goal_source", "goal"])
            raise InvalidParameter(f"{flag}: {field!r} is not a plan parameter; use one of {known}")
    if "goal_override_xy" in changes and changes.get("goal_source") is not GoalSource.OVERRIDE:
        raise InvalidParameter(f"{flag}: goal=X;Y sets an override goal; it contradicts goal_source")
    return changes


def compare_flag_check(value: str | None) -> str | None:
    """The Typer callback of `--compare`: refuse a bad parameter set while the command line is parsed."""
    if value is not None:
        parse_compare_params(value)
    return value


def loud_warning(text: str) -> str:
    """A warning framed so it cannot be missed in a terminal."""
    bar = "!" * 100
    return f"{bar}\nWARNING: {text}\n{bar}"


DataRootOption = Annotated[
    Path | None,
    typer.Option(help="OpenScene data root (navsim_logs/, sensor_blobs/); default $OPENSCENE_DATA_ROOT, "
                      "else the embedded demo world."),
]
MapsRootOption = Annotated[
    Path | None, typer.Option(help="nuPlan maps root; default $NUPLAN_MAPS_ROOT, else <data-root>/maps.")
]
SplitOption = Annotated[
    str | None, typer.Option(help="Split folder under navsim_logs/; default mini (or the only split).")
]
CheckpointOption = Annotated[
    str,
    typer.Option(help="'demo', one of our checkpoint files, or the official Lightning traj checkpoint "
                      "(with --vocabulary)."),
]
NaviCheckpointOption = Annotated[Path | None, typer.Option(help="Official goal-point (navi) checkpoint.")]
VocabularyOption = Annotated[Path | None, typer.Option(help="Goal vocabulary .npy (N, 3) for official files.")]
TrustCheckpointOption = Annotated[
    bool, typer.Option(help="Allow pickled objects in official Lightning checkpoints (only for files you trust).")
]
SigmaOption = Annotated[float | None, typer.Option(
    help=f"Start-noise scale sigma in {_range('sigma')} (config default 0.1).",
    callback=plan_flag_check("sigma", "--sigma"))]
StepsOption = Annotated[int | None, typer.Option(
    help=f"Euler steps T in {_range('steps')} (config default 5).", callback=plan_flag_check("steps", "--steps"))]
SamplesOption = Annotated[int | None, typer.Option(
    help=f"Sampled trajectories M in {_range('samples')} (config default 128).",
    callback=plan_flag_check("samples", "--samples"))]
SeedOption = Annotated[int | None, typer.Option(
    help="Noise seed, 0 .. 2^64 - 1 (config default 0).", callback=plan_flag_check("seed", "--seed"))]
MetricsOption = Annotated[bool, typer.Option(help="Score every trajectory with the PDM-style metrics (needs a map).")]
RayOption = Annotated[str | None, typer.Option(
    "--ray", metavar="auto|local|ADDRESS",
    help="Run on Ray (the optional [cluster] extra): 'auto' joins a running Ray or starts a local one, 'local' "
         "always starts a local one, else a cluster address (HOST:6379 or ray://HOST:10001).")]
