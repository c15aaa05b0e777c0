"""`serve --triage DIR`: walk only the triaged scenes of a triage, worst first, with the cause on the page.

`TriageWalk` is the scene list the session walks (`TriageSource`: the ranked tokens of triage.json that the split
holds) and a page panel (`TriagePanel`): the triage's cause, first failure and scores of the scene on show (plan B's
beside A's for an A/B triage), and two dropdowns that filter the walk by cause and by driving command. Choosing a
filter moves to the worst scene it keeps. The causes and scores are those of the triage's version: a v2.2 triage
(or a both-versions one) offers v2.2's causes (red light, lane departure, history and extended comfort, ...) and
shows its EPDMS sub-metrics, a both-versions one v1.1's cause and PDMS beside them. The scores shown are the
triage's own (what the report lists); the page's live metrics are those of the plan on show.

For an A/B triage, `PlanB` makes B's plan of each scene as it loads (B's parameter set, on B's own checkpoint when
the triage compared checkpoints) and the session installs it as the pinned reference, labelled "B (...)": drawn in
magenta beside A's plan in both viewers, with the Δ table comparing A's current plan against it. Unpin and Pin work
as on any page; the next scene brings its own B.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from goalflow_core.data.types import Scene
from goalflow_core.errors import InvalidParameter
from goalflow_core.model.types import GoalSource, PlanResult
from goalflow_core.triage import FailureCause, TriageRecord, TriageResults
from goalflow_core.triage.causes import cause_order
from goalflow_core.triage.planners import PlannerSpec, plan_params
from goalflow_core.triage.ranking import COMMANDS
from goalflow_core.triage.records import PlanOutcome, score_label
from goalflow_core.triage.report import SCORE_LABELS
from goalflow_viz.interactive.session import InteractiveSession, SceneReferenceFn, SceneSource
from goalflow_viz.interactive.threads import single_threaded_torch
from goalflow_viz.model_source import LoadedPlanner, ModelSpec, load_planner
from goalflow_viz.planned_scene import LoadedScene

ALL = "all"
SHOWN_SCORES = ("nc", "dac", "ttc", "ep", "comfort", "pdms")
SHOWN_SCORES_V22 = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "pdms")


@dataclass(frozen=True)
class TriageSource:
    """The triaged scenes of a split in rank order (worst or most regressed first)."""

    dataset: SceneSource
    results: TriageResults

    def tokens(self) -> list[str]:
        known = set(self.dataset.tokens())
        return [r.token for r in self.results.records if r.token in known]

    def load_scene(self, token: str) -> Scene:
        return self.dataset.load_scene(token)


def triage_source(dataset: SceneSource, results: TriageResults) -> TriageSource:
    """The walk over `results` in `dataset`; one line when none of its scenes is in the split."""
    source = TriageSource(dataset, results)
    if not source.tokens():
        split = getattr(dataset, "split", "this split")
        raise InvalidParameter(f"none of the {len(results.records)} triaged scenes is in split {split!r}; pass the "
                               "--data-root / --split the triage ran on")
    return source


def cause_options(results: TriageResults) -> list[str]:
    """The cause filter's choices (besides "all"): the causes of the triage's version that its scenes have, in
    report order (v2.2's for a v2.2 or both-versions triage)."""
    present = {r.cause for r in results.records}
    return [c.value for c in cause_order(results.version) if c in present]


def filtered_tokens(results: TriageResults, cause: str, command: str, known: set[str]) -> list[str]:
    """The ranked tokens of `cause` and `command` ("all" = any) that the split holds (pure)."""
    causes = None if cause == ALL else [FailureCause(cause)]
    commands = None if command == ALL else [command]
    return [r.token for r in results.select(causes, commands) if r.token in known]


def scene_line(record: TriageRecord, rank: int, total: int) -> str:
    """The page's triage line of one scene: rank, cause, first failure, command and scores (B's beside A's)."""
    plan = record.plan
    first = "nothing failed" if plan.first_failure is None else \
        f"first failure {SCORE_LABELS[plan.first_failure]} at step {plan.first_failure_step} " \
        f"({plan.first_failure_s:.1f} s)"
    lines = [f"triage rank **{rank} of {total}** · cause **{record.cause.label}** ({plan.version}) · {first} · "
             f"command {record.command}"]
    if record.compare is None:
        lines.append("scores: " + _scores(plan))
    else:
        drop = record.regression("pdms") or 0.0
        lines += [f"A: {_scores(plan)}", f"B: {_scores(record.compare)} (cause {record.compare.cause.label}; "
                  f"B − A {score_label('pdms', plan.version)} {-drop:+.3f})"]
    other = record.other_version
    if other is not None:
        changed = "same verdict" if other.cause is plan.cause else "verdict changes"
        lines.append(f"{other.version}: cause {other.cause.label}, {score_label('pdms', other.version)} "
                     f"{other.pdms:.3f} ({changed})")
    lines.append(f"why: {plan.why_failed}")
    return "  \n".join(lines)


def _scores(outcome: PlanOutcome) -> str:
    names = SHOWN_SCORES_V22 if outcome.version == "v2.2" else SHOWN_SCORES
    return ", ".join(f"{score_label(name, outcome.version)} {_value(outcome.score(name))}" for name in names)


def _value(value: float) -> str:
    return "n/a" if value != value else f"{value:.3f}"  # NaN: EC without a previous frame


class TriagePanel:
    """The Triage folder of the page: the scene's triage line and the cause / command filters."""

    def __init__(self, session: InteractiveSession, results: TriageResults, known: Sequence[str]) -> None:
        self.session, self.results = session, results
        self._known = set(known)
        self._records = {r.token: r for r in results.records}
        self._rank = {r.token: i for i, r in enumerate(results.records, 1)}
        causes = cause_options(results)
        commands = [c for c in COMMANDS if any(r.command == c for r in results.records)]
        gui = session.server.gui
        with gui.add_folder("Triage"):
            self.line = gui.add_markdown("")
            self.cause = gui.add_dropdown("cause", (ALL, *causes), initial_value=ALL)
            self.command = gui.add_dropdown("command", (ALL, *commands), initial_value=ALL)
            self.count = gui.add_markdown("")
        self.cause.on_update(self._on_filter)
        self.command.on_update(self._on_filter)
        session.navigator.token_box.on_update(lambda _event: self.show(session.navigator.token))
        self._shown = list(session.navigator.tokens)
        self.show(session.navigator.token)

    def show(self, token: str) -> None:
        record = self._records.get(token)
        if record is None:
            self.line.content = f"`{token}` was not triaged"
        else:
            self.line.content = scene_line(record, self._rank[token], len(self.results.records))
        self.count.content = f"{len(self._shown)} of {len(self.results.records)} triaged scenes shown"

    def _on_filter(self, _event: Any) -> None:
        tokens = filtered_tokens(self.results, self.cause.value, self.command.value, self._known)
        if not tokens:
            self.session.messages.show(f"no triaged scene has cause {self.cause.value} and command "
                                       f"{self.command.value}; the walk is unchanged")
            return
        self._shown = tokens
        self.session.navigator.set_tokens(tokens, tokens[0])  # the worst scene the filter keeps
        self.show(self.session.navigator.token)


@dataclass(frozen=True)
class PlanB:
    """Plan B of an A/B triage, made again on each scene `serve --triage` loads.

    Attributes:
        label: how the views and the Δ table name it: "B (<the triage's label of B>)".
        plan_changes: B's PlanParams changes from its checkpoint config's defaults, as (name, value) pairs (enum
            fields may hold their string values, as triage.json does).
        model: B's own planner (the triage compared checkpoints), or None: B is planned by the page's planner,
            on the page's encoding of the scene.
    """

    label: str
    plan_changes: tuple[tuple[str, object], ...]
    model: LoadedPlanner | None = None

    def plan(self, loaded: LoadedScene) -> tuple[PlanResult, str]:
        """B's plan of the scene `loaded` holds (A's), and its label."""
        if self.model is None:
            planner, encoding = loaded.model.planner, loaded.encoding
        else:
            planner = self.model.planner
            encoding = planner.encode(loaded.scene)
        params = plan_params(planner, PlannerSpec(plan_changes=self.plan_changes))
        return planner.plan(encoding, params), self.label


def plan_b_of(run: TriageRun, spec: ModelSpec) -> PlanB | None:
    """Plan B of an A/B triage (None for a plain one). B's checkpoint, when the triage compared checkpoints, loads
    here once with `spec`'s other model flags and cache folder; a parameter-set B reuses the page's planner."""
    if run.compare_checkpoint is None:
        return None
    model = None
    if run.compare_checkpoint != run.checkpoint:
        with single_threaded_torch():  # the re-plan worker is to be the only thread with an OpenMP team
            model = load_planner(dataclasses.replace(spec, checkpoint=run.compare_checkpoint))
    return PlanB(f"B ({run.label_b or run.compare_checkpoint})", tuple(sorted(run.compare_changes.items())), model)


@dataclass(frozen=True)
class TriageWalk:
    """What `serve_split` needs to walk a triage instead of the whole split (and, for an A/B triage, B's plan of
    each scene as the pinned reference)."""

    results: TriageResults
    plan_b: PlanB | None = None

    def source(self, dataset: SceneSource) -> TriageSource:
        return triage_source(dataset, self.results)

    def first_token(self, dataset: SceneSource) -> str:
        return self.source(dataset).tokens()[0]

    def add_to_page(self, session: InteractiveSession) -> TriagePanel:
        return TriagePanel(session, self.results, session.navigator.tokens)

    @property
    def reference_for_scene(self) -> SceneReferenceFn | None:
        """Each scene's plan B, pinned as its reference (an A/B triage), else None."""
        return None if self.plan_b is None else self.plan_b.plan


@dataclass(frozen=True)
class TriageRun:
    """What a triage ran on, from triage.json's "run" (None where it is not recorded): the defaults of
    `serve --triage` for the flags not given, so the page opens on the data, checkpoint and plan the triage scored."""

    data_root: str | None
    maps_root: str | None
    split: str | None
    checkpoint: str | None
    plan_changes: dict[str, object]
    compare_checkpoint: str | None = None  # an A/B triage's B: its checkpoint, all its plan changes, its label
    compare_changes: dict[str, object] = field(default_factory=dict)
    label_b: str | None = None

    @staticmethod
    def of(results: TriageResults) -> TriageRun:
        run = results.run
        changes = run.get("plan_changes")

        def text(name: str) -> str | None:
            value = run.get(name)
            return None if value is None else str(value)

        plan_changes = dict(changes) if isinstance(changes, dict) else {}
        if isinstance(plan_changes.get("goal_source"), str):  # JSON holds the enum's value
            plan_changes["goal_source"] = GoalSource(plan_changes["goal_source"])
        compare = run.get("compare_changes")
        return TriageRun(text("data_root"), text("maps_root"), text("split"), text("checkpoint"), plan_changes,
                         text("compare_checkpoint"), dict(compare) if isinstance(compare, dict) else {},
                         text("label_b"))
