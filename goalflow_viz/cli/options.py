"""What several commands share: option aliases declared once (Annotated types for Typer parameters), the option
bundles built from them (`DataOptions`, `ModelOptions`, `PlanOptions`, `WorkerOptions`, `ScoringOptions` and
`AnyScoringOptions`, spread into a command's parameters by `with_option_bundles`), the plan flags as PlanParams
changes, and the loud warning frame.

The plan flags are checked against `goalflow_core.model.plan_limits` while the command line is parsed, so a bad value
is one line before anything is loaded (the same limits bound the sliders and the Python API).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Self, TypeVar, get_type_hints

import typer

from goalflow_core.data.fileio import check_output_folder
from goalflow_core.errors import InvalidParameter
from goalflow_core.model.plan_limits import LIMITS, check_goal_xy, check_value
from goalflow_core.model.types import GoalSource, PlanParams, ShadowRule

if TYPE_CHECKING:  # the data and model layers load when a command runs, not when the CLI parses
    from goalflow_core.batch import Backend
    from goalflow_core.metrics import MetricsConfig
    from goalflow_viz.data_source import DataSpec
    from goalflow_viz.model_source import ModelSpec

CommandT = TypeVar("CommandT", bound=Callable[..., Any])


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


# The plan parameters a second parameter set (plan B) may change, by the kind of value they take.
COMPARE_SWITCHES: tuple[str, ...] = tuple(  # on/off fields (keeping every x_t is how a plan is logged, not planned)
    f.name for f in dataclasses.fields(PlanParams) if f.type == "bool" and f.name != "keep_denoise_steps")
COMPARE_CHOICES: dict[str, tuple[str, ...]] = {  # enum fields and their values (an override goal is goal=X;Y)
    "goal_source": tuple(s.value for s in GoalSource if s is not GoalSource.OVERRIDE),
    "shadow_rule": tuple(r.value for r in ShadowRule),
}
COMPARE_EXAMPLE = "--compare sigma=0.2,steps=1"
_ON, _OFF = ("on", "true", "1"), ("off", "false", "0")


def _compare_number(field: str, text: str, flag: str) -> int | float:
    try:
        value: int | float = int(text) if LIMITS[field].integer else float(text)
    except ValueError:
        kind = "an integer" if LIMITS[field].integer else "a number"
        raise InvalidParameter(f"{flag}: {field} must be {kind}, got {text!r} (e.g. {COMPARE_EXAMPLE})") from None
    return check_value(field, value, f"{flag} {field}")


def _compare_setting(field: str, raw: str, flag: str, changes: dict[str, object]) -> None:
    """One FIELD=VALUE of a parameter set into `changes` (checked; InvalidParameter naming the flag)."""
    if field in LIMITS:
        changes[field] = _compare_number(field, raw, flag)
    elif field in COMPARE_SWITCHES:
        if raw.lower() not in (*_ON, *_OFF):
            raise InvalidParameter(f"{flag}: {field} must be on or off, got {raw!r}")
        changes[field] = raw.lower() in _ON
    elif field in COMPARE_CHOICES:
        options = COMPARE_CHOICES[field]
        if raw not in options:
            extra = " (an override is goal=X;Y)" if field == "goal_source" else ""
            raise InvalidParameter(f"{flag}: {field} must be one of {', '.join(options)}{extra}, got {raw!r}")
        changes[field] = GoalSource(raw) if field == "goal_source" else ShadowRule(raw)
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
        known = ", ".join([*LIMITS, *COMPARE_SWITCHES, *COMPARE_CHOICES, "goal"])
        raise InvalidParameter(f"{flag}: {field!r} is not a plan parameter; use one of {known}")


def parse_plan_settings(items: Iterable[str], flag: str = "--compare") -> dict[str, object]:
    """A second parameter set (plan B's changes from plan A's) -> PlanParams field -> value, each checked by the
    same limits as the plan flags (InvalidParameter, one line, naming the flag and the field).

    `items`: `FIELD=VALUE` settings, each of which may hold several separated by commas (`scene --compare
    sigma=0.2,steps=1` gives one item, `triage --compare-set sigma=0.2 --compare-set steps=1` two; both mean the
    same). Fields: the numeric plan fields (sigma, steps, samples, seed, alpha, top_k, the weights, scorer_lambda,
    shadow_threshold ...), shadow (on/off), goal_source (predicted, ground_truth,
    none), shadow_rule, and goal=X;Y (an override goal, metres)."""
    changes: dict[str, object] = {}
    for text in items:
        for item in (part.strip() for part in text.split(",")):
            field, sep, raw = item.partition("=")
            field, raw = field.strip().replace("-", "_"), raw.strip()
            if not sep or not field or not raw:
                raise InvalidParameter(f"{flag} {text!r}: expected FIELD=VALUE pairs separated by commas, e.g. "
                                       f"{COMPARE_EXAMPLE}")
            if field in changes or (field == "goal" and "goal_override_xy" in changes):
                raise InvalidParameter(f"{flag}: {field} is given twice")
            _compare_setting(field, raw, flag, changes)
    if "goal_override_xy" in changes and changes.get("goal_source") is not GoalSource.OVERRIDE:
        raise InvalidParameter(f"{flag}: goal=X;Y sets an override goal; it contradicts goal_source")
    return changes


def parse_compare_params(text: str, flag: str = "--compare") -> dict[str, object]:
    """`FIELD=VALUE,...` -> PlanParams changes (`parse_plan_settings` of one item)."""
    return parse_plan_settings([text], flag)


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
    help="Run on Ray (the optional \\[cluster] extra): 'auto' joins a running Ray or starts a local one, 'local' "
         "always starts a local one, else a cluster address (HOST:6379 or ray://HOST:10001).")]
CacheDirOption = Annotated[Path | None, typer.Option(
    "--cache-dir", metavar="DIR",
    help="Where the navi model's vocabulary-decoder cache lives (exact: a pure function of the weights and the "
         "vocabulary, computed once per checkpoint); default $GOALFLOW_VIZ_CACHE_DIR, else "
         "$XDG_CACHE_HOME/goalflow-viz, else ~/.cache/goalflow-viz.")]
NoCacheOption = Annotated[bool, typer.Option(
    "--no-cache", help="Keep the vocabulary-decoder cache in memory only (nothing read from or written to disk).")]
WriteGoalScoresOption = Annotated[Path | None, typer.Option(
    "--write-goal-scores", metavar="DIR",
    help="After encoding each scene, write its navi logits as the release's per-token goal-score files "
         "(DIR/im/<token>.npy, DIR/dac/<token>.npy), which a later run reads with --goal-scores DIR.")]


def vocabulary_cache_dir(cache_dir: Path | None, no_cache: bool) -> Path | None:
    """The disk cache folder the flags ask for: `--cache-dir`, else the default one; None with `--no-cache`."""
    if no_cache:
        if cache_dir is not None:
            raise InvalidParameter("--cache-dir and --no-cache contradict each other; give one")
        return None
    from goalflow_core.model.vocabulary_cache import default_cache_dir

    return cache_dir if cache_dir is not None else default_cache_dir()


WorkersOption = Annotated[int | None, typer.Option(
    help="Worker processes (default 1, in this process); with --ray, actors (default one per CPU of the cluster).")]
ProvisionalSamplesOption = Annotated[int | None, typer.Option(
    "--provisional-samples", min=0, metavar="K",
    help="Show a slow re-plan first as the plan of the first K samples of the same seeded noise (labelled "
         "provisional on the page and in Rerun), then the exact full plan. Default: K from the plan's measured cost, "
         "whenever a re-plan would take over 35 ms (the demo config's sigma slider, the official model); 0: one "
         "stage, always.")]
METRICS_VERSIONS = ("v1.1", "v1.0", "v2.2")  # every version a command may take (ScoringOptions.ACCEPTED says which)
BOTH_VERSIONS = "both"  # triage only: every scene scored under v2.2 and v1.1 in one pass
TRIAGE_METRICS_VERSIONS = (*METRICS_VERSIONS, BOTH_VERSIONS)


def metrics_version_check(accepted: tuple[str, ...]) -> Callable[[str], str]:
    """The --metrics-version check of a command that takes `accepted`: one line naming them otherwise."""
    def check(value: str) -> str:
        if value not in accepted:
            raise InvalidParameter(f"--metrics-version must be {' or '.join(accepted)}, got {value!r}")
        return value

    return check


MetricsVersionOption = Annotated[str, typer.Option(
    help="Scores: PDMS v1.1 or v1.0, or NAVSIM v2.2's EPDMS (columns NC DAC DDC TLC EP TTC LK HC EC EPDMS; EC "
         "against the previous frame's plan, see --extended-comfort).",
    callback=metrics_version_check(METRICS_VERSIONS))]
TriageMetricsVersionOption = Annotated[str, typer.Option(
    help="Scores and causes: PDMS v1.1 or v1.0, NAVSIM v2.2's EPDMS (causes in v2.2 terms: red light TLC, wrong "
         "way DDC, lane departure LK, history comfort HC, extended comfort EC, besides collision, off-road, TTC and "
         "progress), or 'both': each scene's one plan scored under v2.2 and under v1.1 (two scoring contexts, "
         "one pass); causes, ranking and worst scenes are then v2.2's and triage.md lists the scenes whose "
         "verdict changes between the two (pass -> fail, fail -> pass, another cause) with the v2.2 sub-metric "
         "responsible.",
    callback=metrics_version_check(TRIAGE_METRICS_VERSIONS))]
ExtendedComfortOption = Annotated[bool, typer.Option(
    help="v2.2 only: score EC (extended comfort) against the previous frame's plan: the scene 0.5 s earlier in "
         "the same log, planned by the same planner and parameters, which roughly doubles the planning cost. "
         "--no-extended-comfort leaves EC undefined (EPDMS / 14, as NAVSIM scores a scene without predecessor).")]
AnyMetricsVersionOption = Annotated[str, typer.Option(
    help="Scores: PDMS v1.1 or v1.0, or NAVSIM v2.2's EPDMS.",
    callback=metrics_version_check(METRICS_VERSIONS))]
InterpolatedStatesOption = Annotated[bool, typer.Option(
    "--interpolated-states", help="Deviation from NAVSIM, for speed: score the poses interpolated at 10 Hz instead "
    "of simulating them with NAVSIM's LQR tracker + kinematic bicycle (the default).")]


HUMAN_FILTERS = ("recompute", "columns_only", "off")


def _check_human_filter(value: str) -> str:
    if value not in HUMAN_FILTERS:
        raise InvalidParameter(f"--human-filter must be {', '.join(HUMAN_FILTERS)}, got {value!r}")
    return value


HumanFilterOption = Annotated[str, typer.Option(
    help="v2.2 only: NAVSIM's human filter. recompute: the v2.2 tag (after NAVSIM #151, the filtered columns change "
         "the EPDMS); columns_only: before #151, as 2025 papers scored (only the shown columns change); off.",
    callback=_check_human_filter)]
ReactiveTrafficOption = Annotated[bool, typer.Option(
    "--reactive-traffic", help="v2.2 only: NAVSIM's reactive traffic (navsim_IDM: every candidate gets its own IDM "
    "rollout of the vehicles) instead of log replay, the one-stage default. Slow: about 0.1-0.2 s per trajectory.")]


# ---------------------------------------------------------------------------------------------------- option bundles


class OptionBundle:
    """Options several commands share, declared once: a frozen dataclass whose fields are Typer parameters
    (Annotated option aliases with their defaults). A command takes the bundle as one parameter and
    `with_option_bundles` spreads it into the options Typer sees."""

    @classmethod
    def typer_parameters(cls) -> list[inspect.Parameter]:
        """The bundle's fields as the keyword parameters Typer reads (name, Annotated type, default)."""
        hints = get_type_hints(cls, include_extras=True)
        return [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default, annotation=hints[f.name])
                for f in dataclasses.fields(cls)]  # type: ignore[arg-type]

    def with_defaults(self, given: Callable[[str], bool], **defaults: object) -> Self:
        """This bundle with each flag that was not given on the command line (`given(name)` false) set to
        `defaults[name]`; a None default keeps the flag's own."""
        unknown = set(defaults) - {f.name for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        assert not unknown, f"{type(self).__name__} has no {sorted(unknown)}"
        return dataclasses.replace(self, **{name: value for name, value in defaults.items()  # type: ignore[type-var]
                                            if value is not None and not given(name)})


def with_option_bundles(command: CommandT) -> CommandT:
    """`command` as Typer is to see it: each parameter typed with an `OptionBundle` class stands, in its place, for
    the bundle's options (same flags, help texts and defaults), and `command` is called with the bundle built from
    them. Every other parameter passes through unchanged."""
    hints = get_type_hints(command, include_extras=True)
    parameters: list[inspect.Parameter] = []
    bundles: dict[str, tuple[type[OptionBundle], tuple[str, ...]]] = {}
    for param in inspect.signature(command).parameters.values():
        kind = hints.get(param.name, param.annotation)
        if isinstance(kind, type) and issubclass(kind, OptionBundle):
            spread = kind.typer_parameters()
            bundles[param.name] = (kind, tuple(p.name for p in spread))
            parameters += spread
        else:
            parameters.append(param.replace(kind=inspect.Parameter.KEYWORD_ONLY, annotation=kind))
    names = [p.name for p in parameters]
    clashes = sorted({n for n in names if names.count(n) > 1})
    assert not clashes, f"{command.__name__}: parameters {clashes} are declared twice (once by a bundle)"

    @functools.wraps(command)
    def typer_command(**kwargs: Any) -> Any:
        for name, (kind, fields) in bundles.items():
            kwargs[name] = kind(**{field: kwargs.pop(field) for field in fields})
        return command(**kwargs)

    typer_command.__signature__ = inspect.Signature(parameters, return_annotation=hints.get("return"))  # type: ignore[attr-defined]
    typer_command.__annotations__ = {p.name: p.annotation for p in parameters}
    return typer_command  # type: ignore[return-value]


def absolute(path: Path | None) -> Path | None:
    """`path` made absolute (workers, and a Ray actor that may run in another folder, read the same files)."""
    return None if path is None else Path(path).absolute()


def check_output_folders(*folders: tuple[str, Path | None]) -> None:
    """Refuse, before anything loads, each given (flag, folder) that could not be written (one line naming it)."""
    for flag, folder in folders:
        if folder is not None:
            check_output_folder(folder, flag)


@dataclasses.dataclass(frozen=True)
class DataOptions(OptionBundle):
    """`--data-root`, `--maps-root`, `--split`: where scenes come from (see `goalflow_viz.data_source`)."""

    data_root: DataRootOption = None
    maps_root: MapsRootOption = None
    split: SplitOption = None

    def spec(self, filter_yaml: Path | None = None, log_names: Iterable[str] | None = None,
             max_scenes: int | None = None, *, absolute_paths: bool = False) -> DataSpec:
        """The `DataSpec` of these flags and a command's own selection flags; `absolute_paths` for workers."""
        from goalflow_viz.data_source import DataSpec

        fix = absolute if absolute_paths else (lambda path: path)
        return DataSpec(fix(self.data_root), fix(self.maps_root), self.split, fix(filter_yaml),
                        tuple(log_names) if log_names else None, max_scenes)


@dataclasses.dataclass(frozen=True)
class ModelOptions(OptionBundle):
    """`--checkpoint`, `--navi-checkpoint`, `--vocabulary`, `--trust-checkpoint`, `--cache-dir`, `--no-cache`:
    which planner runs (see `goalflow_viz.model_source`)."""

    checkpoint: CheckpointOption = "demo"
    navi_checkpoint: NaviCheckpointOption = None
    vocabulary: VocabularyOption = None
    trust_checkpoint: TrustCheckpointOption = False
    cache_dir: CacheDirOption = None
    no_cache: NoCacheOption = False

    def spec(self) -> ModelSpec:
        """The `ModelSpec` of these flags (InvalidParameter when --cache-dir and --no-cache contradict); the cache
        folder is absolute, so workers share it."""
        from goalflow_viz.model_source import ModelSpec

        return ModelSpec(self.checkpoint, self.navi_checkpoint, self.vocabulary, self.trust_checkpoint,
                         absolute(vocabulary_cache_dir(self.cache_dir, self.no_cache)))

    def with_checkpoint(self, checkpoint: str | None) -> ModelOptions:
        """The same flags with another `--checkpoint` (plan B's); None keeps this one."""
        return self if checkpoint is None else dataclasses.replace(self, checkpoint=checkpoint)


@dataclasses.dataclass(frozen=True)
class PlanOptions(OptionBundle):
    """`--sigma`, `--steps`, `--samples`, `--seed`: the plan flags every planning command takes."""

    sigma: SigmaOption = None
    steps: StepsOption = None
    samples: SamplesOption = None
    seed: SeedOption = None

    def changes(self, *, goal_xy: tuple[float, float] | None = None, goal_source: GoalSource | None = None,
                keep_denoise_steps: bool | None = None) -> dict[str, object]:
        """PlanParams field -> value for these flags and a command's goal flags (`plan_changes_from_flags`)."""
        return plan_changes_from_flags(sigma=self.sigma, steps=self.steps, samples=self.samples, seed=self.seed,
                                       goal_xy=goal_xy, goal_source=goal_source,
                                       keep_denoise_steps=keep_denoise_steps)


@dataclasses.dataclass(frozen=True)
class WorkerOptions(OptionBundle):
    """`--workers`, `--ray`: where a batch command runs its scenes."""

    workers: WorkersOption = None
    ray: RayOption = None

    @property
    def parallel(self) -> bool:
        """Whether scenes run outside this process (several workers, or Ray)."""
        return self.ray is not None or (self.workers or 1) > 1

    @property
    def torch_threads(self) -> int | None:
        """Intra-op threads per worker: 1 when workers share the CPUs, else torch's default (None)."""
        return 1 if self.parallel else None

    def backend(self) -> Backend:
        """The batch backend; a bad --workers or a missing Ray is one line, before anything loads."""
        from goalflow_core.batch import make_backend

        return make_backend(self.workers, self.ray)


@dataclasses.dataclass(frozen=True)
class ScoringOptions(OptionBundle):
    """`--metrics-version`, `--interpolated-states`: how trajectories are scored (eval's: v1.1, v1.0 or v2.2).
    `ACCEPTED`: the versions the command taking this bundle scores (`TriageScoringOptions`: "both" too)."""

    ACCEPTED: ClassVar[tuple[str, ...]] = METRICS_VERSIONS
    metrics_version: MetricsVersionOption = "v1.1"
    interpolated_states: InterpolatedStatesOption = False
    human_filter: HumanFilterOption = "recompute"
    reactive_traffic: ReactiveTrafficOption = False

    @property
    def state_mode(self) -> str:
        return "interpolated" if self.interpolated_states else "lqr_bicycle"

    @property
    def description(self) -> str:
        """e.g. `v1.1, lqr_bicycle` or `v2.2, lqr_bicycle, human filter columns_only, reactive traffic`."""
        extras = [] if self.human_filter == "recompute" else [f"human filter {self.human_filter}"]
        return ", ".join([self.metrics_version, self.state_mode, *extras,
                          *(["reactive traffic"] if self.reactive_traffic else [])])

    def v22_settings(self, version: str) -> dict[str, str]:
        """The v2.2-only MetricsConfig fields of the flags; one line where a v2.2-only flag meets a v1.x version."""
        if version != "v2.2":
            if self.reactive_traffic or self.human_filter != "recompute":
                raise InvalidParameter("--reactive-traffic and --human-filter are NAVSIM v2.2's; add "
                                       "--metrics-version v2.2 (v1.x replays the log and has no human filter)")
            return {}
        return {"human_filter": self.human_filter, "traffic": "reactive" if self.reactive_traffic else "log_replay"}

    def config(self) -> MetricsConfig:
        from goalflow_core.metrics import MetricsConfig

        version = metrics_version_check(self.ACCEPTED)(self.metrics_version)
        return MetricsConfig(version=version, state_mode=self.state_mode, **self.v22_settings(version))


@dataclasses.dataclass(frozen=True)
class TriageScoringOptions(ScoringOptions):
    """`ScoringOptions` of `triage`: v1.1, v1.0, v2.2, or "both" (v2.2 for the causes, v1.1 beside it)."""

    ACCEPTED: ClassVar[tuple[str, ...]] = TRIAGE_METRICS_VERSIONS
    metrics_version: TriageMetricsVersionOption = "v1.1"
    interpolated_states: InterpolatedStatesOption = False

    @property
    def both(self) -> bool:
        return self.metrics_version == BOTH_VERSIONS

    def config(self) -> MetricsConfig:
        """The scoring the causes and the ranking speak (v2.2 for "both")."""
        from goalflow_core.metrics import MetricsConfig

        version = metrics_version_check(self.ACCEPTED)(self.metrics_version)
        version = "v2.2" if version == BOTH_VERSIONS else version
        return MetricsConfig(version=version, state_mode=self.state_mode, **self.v22_settings(version))

    def other_config(self) -> MetricsConfig | None:
        """A both-versions triage's second scoring (v1.1), else None."""
        from goalflow_core.metrics import MetricsConfig

        return MetricsConfig(version="v1.1", state_mode=self.state_mode) if self.both else None


@dataclasses.dataclass(frozen=True)
class AnyScoringOptions(ScoringOptions):
    """`ScoringOptions` of the commands that record (record, scene): v1.1, v1.0 or v2.2 (EPDMS)."""

    ACCEPTED: ClassVar[tuple[str, ...]] = METRICS_VERSIONS
    metrics_version: AnyMetricsVersionOption = "v1.1"
    interpolated_states: InterpolatedStatesOption = False
