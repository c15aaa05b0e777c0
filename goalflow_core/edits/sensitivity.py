"""What the plan depends on: one what-if edit per thing the model sees, and how much each one changes the plan.

Pure (no I/O, no planner): the candidate edits of a scene, the per-edit outcome record, the ranking and the
markdown table. `goalflow_viz.whatif_sensitivity.run_sensitivity` plans and scores each candidate.

Candidates (`candidate_edits`), in this order:
- remove each agent *within the planning range*: an agent of the current frame whose box centre lies in the
  +-32 m square around the ego that the model's LiDAR histogram and BEV cover (`PLANNING_RANGE_M`, ego frame), or
  within `PATH_MARGIN_M` of a pose of the logged plan's output (a fast plan reaches past 32 m); nearest first.
  Agents the current frame does not hold (they enter later) are not tried: the model cannot see them;
- flip each *on-route* traffic light (red -> green, green -> red): a lane connector with a light in the current
  frame that is a lane of the current frame's route roadblocks, as v2.2's TLC reads them
  (`metrics.v2.inputs.route_lane_polygons`). Where the route's lanes are not known (no map), every connector with
  a light is flipped and the report says so;
- each other driving command (left / straight / right, less the current one).

Per edit (`EditOutcome`): the ADE of the edited output against the logged output (m, mean over the 8 poses), the
selected goal's shift (m), the change of the final score (PDMS, or EPDMS under v2.2: the scoring config's
version) and each sub-metric's verdict before and after ("NC fails at 2.3 s -> passes").

Ranking (`rank_outcomes`), most telling first:
1. the verdict of the failing sub-metric: tier 0: the logged plan's first failing sub-metric passes after the edit
   and no other sub-metric starts failing (the edit names the failure's cause); tier 1: it passes, but another
   sub-metric starts failing (the edit trades one failure for another); tier 2: any other verdict change (a
   sub-metric starts or stops failing); tier 3: no verdict changes but the logged first failure happens at another
   time (e.g. the ego now meets another agent); tier 4: none of these;
2. within a tier: larger ADE first; then larger |delta score|; then the candidate order (agents nearest first,
   lights, commands). Edits that could not be planned (an error, tier 5) come last.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field

import numpy as np

from goalflow_core.data.types import DrivingCommand, Scene
from goalflow_core.edits.types import Edit, RemoveAgent, SetCommand, SetLight
from goalflow_core.metrics.pdm import VERSION_V2_2, TrajectoryMetrics
from goalflow_core.model.types import PlanResult

PLANNING_RANGE_M = 32.0  # the model's LiDAR histogram / BEV: -32..32 m in x and y (model.features)
PATH_MARGIN_M = 8.0  # an agent this close to a pose of the logged plan is tried too
NO_CHANGE_ADE_M = 0.01  # below this the plan is taken as unchanged (the table says "0")
STEP_S = 0.1  # the scored states are 0.1 s apart
COMMANDS: tuple[DrivingCommand, ...] = (DrivingCommand.LEFT, DrivingCommand.STRAIGHT, DrivingCommand.RIGHT)
METRIC_LABELS = {"nc": "NC", "dac": "DAC", "ddc": "DDC", "tlc": "TLC", "ttc": "TTC", "lk": "LK", "hc": "HC",
                 "ec": "EC", "comfort": "C"}

KIND_AGENT, KIND_LIGHT, KIND_COMMAND = "agent", "light", "command"


@dataclass(frozen=True)
class Candidate:
    """One candidate edit and what it names.

    Attributes:
        edit: the edit (RemoveAgent, SetLight or SetCommand).
        kind: "agent", "light" or "command".
        target: the track token, the lane-connector id, or the new command's name.
        detail: one phrase for the table ("vehicle, 12.3 m ahead-left", "on-route light red -> green",
            "straight -> left").
        agent_class: the removed agent's class ("" for lights and commands).
        distance_m: the removed agent's distance from the ego's rear axle in the current frame (NaN otherwise).
        box_ego: (7,) the removed agent's current-frame box [x, y, z, l, w, h, yaw] in the ego frame, or None.
    """

    edit: Edit
    kind: str
    target: str
    detail: str
    agent_class: str = ""
    distance_m: float = math.nan
    box_ego: np.ndarray | None = field(default=None, compare=False)


@dataclass(frozen=True)
class PlanSummary:
    """What one plan's output did: the poses, the goal and the scores the table compares.

    Attributes:
        output: (8, 3) the output poses (ego frame).
        goal_xy: (2,) the goal that conditioned the samples, or None (goal source none).
        score: the output's PDMS (EPDMS under v2.2), or None without scores.
        failing: (metric, step) of every failing sub-metric of the output, earliest first (steps of 0.1 s).
        why: the output's "why did it fail" line ("" without scores).
    """

    output: np.ndarray
    goal_xy: np.ndarray | None
    score: float | None
    failing: tuple[tuple[str, int], ...] = ()
    why: str = ""

    @property
    def first_failure(self) -> tuple[str, int] | None:
        return self.failing[0] if self.failing else None


def plan_summary(result: PlanResult, scores: TrajectoryMetrics | None, row: int | None) -> PlanSummary:
    """The summary of `result`'s output, row `row` of `scores` (None: no scores)."""
    goal = None if result.goal_xy is None else np.asarray(result.goal_xy, dtype=np.float64)[:2].copy()
    output = np.asarray(result.output, dtype=np.float64).copy()
    if scores is None or row is None:
        return PlanSummary(output, goal, None)
    failing = tuple((metric, int(step)) for step, metric, _ in scores.failing_metrics(row))
    return PlanSummary(output, goal, float(scores.pdms[row]), failing, scores.why_failed(row))


@dataclass(frozen=True)
class EditOutcome:
    """One candidate edit, planned and scored, against the logged plan.

    Attributes:
        candidate: the edit and what it names.
        plan: the edited scene's plan (None when it could not be planned: see `error`).
        ade_m: mean distance of the edited output's 8 poses from the logged output's (m); NaN on error.
        goal_shift_m: distance between the two selected goals (m); None when either plan has no goal.
        delta_score: edited - logged PDMS (EPDMS); None without scores.
        verdict: the sub-metric verdicts before -> after ("NC fails at 2.3 s -> passes"; "all pass" when nothing
            fails either side).
        tier: the ranking tier (0: the logged first failure passes, nothing starts failing; 1: it passes, another
            sub-metric starts failing; 2: another verdict change; 3: the first failure moves in time; 4: none;
            5: error).
        seconds: wall time of this edit (apply + re-render, encode, plan, score).
        error: why the edit could not be planned, or None.
    """

    candidate: Candidate
    plan: PlanSummary | None
    ade_m: float
    goal_shift_m: float | None
    delta_score: float | None
    verdict: str
    tier: int
    seconds: float
    error: str | None = None

    @property
    def verdict_changed(self) -> bool:
        return self.tier in (0, 1, 2)

    @property
    def changes_plan(self) -> bool:
        return self.error is None and (self.ade_m >= NO_CHANGE_ADE_M or self.verdict_changed)


# ---------------------------------------------------------------------------------------------- candidates
def _direction(x: float, y: float) -> str:
    along = "ahead" if x >= 0 else "behind"
    if abs(y) < 1.5:
        return along
    return f"{along}-{'left' if y > 0 else 'right'}"


def agents_in_range(scene: Scene, path: np.ndarray | None = None, range_m: float = PLANNING_RANGE_M,
                    path_margin_m: float = PATH_MARGIN_M) -> list[Candidate]:
    """RemoveAgent candidates of the current frame's agents within the planning range (see the module docstring),
    nearest first (ties: the log's order)."""
    ann = scene.current_frame.annotations
    boxes = np.asarray(ann.boxes_ego, dtype=np.float64).reshape(-1, 7)
    poses = None if path is None else np.asarray(path, dtype=np.float64).reshape(-1, 3)[:, :2]
    found = []
    for i, (track, box) in enumerate(zip(ann.track_tokens, boxes, strict=True)):
        x, y = float(box[0]), float(box[1])
        in_square = abs(x) <= range_m and abs(y) <= range_m
        near_path = poses is not None and len(poses) and \
            float(np.min(np.hypot(poses[:, 0] - x, poses[:, 1] - y))) <= path_margin_m
        if not (in_square or near_path):
            continue
        distance = float(math.hypot(x, y))
        name = str(ann.names[i])
        found.append((distance, i, Candidate(RemoveAgent(str(track)), KIND_AGENT, str(track),
                                             f"{name}, {distance:.1f} m {_direction(x, y)}", name, distance,
                                             box.copy())))
    return [c for _, _, c in sorted(found, key=lambda f: (f[0], f[1]))]


def light_states(scene: Scene) -> dict[str, bool]:
    """connector -> is red, as the current frame has it (connectors only other frames hold: their first state)."""
    states: dict[str, bool] = {}
    frames = [scene.current_frame, *scene.frames]
    for frame in frames:
        for connector, red in frame.traffic_lights:
            states.setdefault(str(connector), bool(red))
    return states


def light_candidates(scene: Scene, route_connectors: Collection[str] | None) -> list[Candidate]:
    """SetLight candidates: each on-route connector with a light flipped; every connector with a light when
    `route_connectors` is None (the route's lanes are unknown)."""
    out = []
    for connector, red in light_states(scene).items():
        if route_connectors is not None and connector not in route_connectors:
            continue
        where = "on-route light" if route_connectors is not None else "light (route unknown)"
        before, after = ("red", "green") if red else ("green", "red")
        out.append(Candidate(SetLight(connector, not red), KIND_LIGHT, connector, f"{where} {before} → {after}"))
    return out


def command_candidates(scene: Scene) -> list[Candidate]:
    """SetCommand candidates: each of left / straight / right but the current command."""
    current = scene.current_frame.ego.command
    return [Candidate(SetCommand(c), KIND_COMMAND, c.name.lower(), f"{current.name.lower()} → {c.name.lower()}")
            for c in COMMANDS if c is not current]


def candidate_edits(scene: Scene, route_connectors: Collection[str] | None, path: np.ndarray | None = None,
                    range_m: float = PLANNING_RANGE_M, path_margin_m: float = PATH_MARGIN_M) -> list[Candidate]:
    """Every candidate edit of `scene`: agents within the planning range (nearest first), on-route lights,
    other commands (see the module docstring). `path`: the logged plan's (8, 3) output."""
    return [*agents_in_range(scene, path, range_m, path_margin_m), *light_candidates(scene, route_connectors),
            *command_candidates(scene)]


# ---------------------------------------------------------------------------------------------- outcomes
def ade(a: np.ndarray, b: np.ndarray) -> float:
    """Mean Euclidean distance (m) between two (P, 3) trajectories' positions."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.mean(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])))


def _label(metric: str) -> str:
    return METRIC_LABELS.get(metric, metric.upper())


def _fails(step: int) -> str:
    return f"fails at {step * STEP_S:.1f} s"


def verdict_text(before: PlanSummary, after: PlanSummary) -> tuple[str, int]:
    """(the verdicts before -> after, the ranking tier 0..4) of two plans' failing sub-metrics."""
    if before.score is None or after.score is None:
        return "no scores", 4
    was, now = dict(before.failing), dict(after.failing)
    if not was and not now:
        return "all pass", 4
    parts = []
    for metric, step in before.failing:  # what failed before, in its order
        after_text = "passes" if metric not in now else ("still " + _fails(now[metric])) if now[metric] == step \
            else _fails(now[metric])
        parts.append(f"{_label(metric)} {_fails(step)} → {after_text}")
    parts += [f"{_label(metric)} passes → {_fails(step)}" for metric, step in after.failing if metric not in was]
    first = before.first_failure
    if first is not None and first[0] not in now:
        tier = 0 if set(now) <= set(was) else 1
    elif set(was) != set(now):
        tier = 2
    elif first is not None and now[first[0]] != first[1]:
        tier = 3
    else:
        tier = 4
    return "; ".join(parts), tier


def edit_outcome(candidate: Candidate, before: PlanSummary, after: PlanSummary, seconds: float) -> EditOutcome:
    """The outcome of one planned edit against the logged plan."""
    shift = None
    if before.goal_xy is not None and after.goal_xy is not None:
        shift = float(np.hypot(*(after.goal_xy - before.goal_xy)))
    delta = None if before.score is None or after.score is None else after.score - before.score
    verdict, tier = verdict_text(before, after)
    return EditOutcome(candidate, after, ade(after.output, before.output), shift, delta, verdict, tier, seconds)


def failed_outcome(candidate: Candidate, error: str, seconds: float) -> EditOutcome:
    """An edit that could not be applied or planned: ranked last, with its error."""
    return EditOutcome(candidate, None, math.nan, None, None, f"not planned: {error}", 5, seconds, error)


def rank_key(outcome: EditOutcome, order: int) -> tuple[int, float, float, int]:
    """The ranking key (smaller first): tier, then -ADE, then -|delta score|, then the candidate order."""
    ade_m = -outcome.ade_m if not math.isnan(outcome.ade_m) else math.inf
    delta = -abs(outcome.delta_score) if outcome.delta_score is not None else 0.0
    return outcome.tier, ade_m, delta, order


def rank_outcomes(outcomes: Sequence[EditOutcome]) -> list[EditOutcome]:
    """`outcomes` (in candidate order) ranked by `rank_key`: the module docstring's order."""
    return [o for _, o in sorted(((rank_key(o, i), o) for i, o in enumerate(outcomes)), key=lambda p: p[0])]


# ---------------------------------------------------------------------------------------------- report
@dataclass(frozen=True)
class SensitivityReport:
    """A sensitivity pass over one scene.

    Attributes:
        token: the scene.
        version: the scoring version ("v1.1", "v1.0", "v2.2"); score_name: "PDMS" or "EPDMS".
        baseline: the logged scene's plan.
        outcomes: one per candidate edit, ranked (`rank_outcomes`).
        seconds: wall time of the whole pass (the baseline plan and every edit).
        baseline_seconds: of that, the logged scene's own plan and score (0 when it was given).
        route_known: whether the lights tried are the on-route ones (False: every connector with a light).
        sensors_note: how the edited frames' sensors were made ("cameras and LiDAR re-rendered ...").
        edits_before: the `--edit` texts the scene already had (a what-if of a what-if), else ().
        range_m: the planning range the agents were tried within (m, the square around the ego).
    """

    token: str
    version: str
    score_name: str
    baseline: PlanSummary
    outcomes: tuple[EditOutcome, ...]
    seconds: float
    baseline_seconds: float = 0.0
    route_known: bool = True
    sensors_note: str = ""
    edits_before: tuple[str, ...] = ()
    range_m: float = PLANNING_RANGE_M

    @property
    def per_edit_seconds(self) -> float:
        """Mean wall time of one edit (apply + re-render, encode, plan, score)."""
        return float(np.mean([o.seconds for o in self.outcomes])) if self.outcomes else 0.0

    def agent_outcomes(self) -> dict[str, EditOutcome]:
        """track -> the outcome of removing it."""
        return {o.candidate.target: o for o in self.outcomes if o.candidate.kind == KIND_AGENT}

    def top(self, count: int) -> list[EditOutcome]:
        return list(self.outcomes[:count])

    def headline(self) -> str:
        """One line: the top edit and what it does, or that nothing changes the plan."""
        changing = [o for o in self.outcomes if o.changes_plan]
        if not changing:
            return f"no candidate edit changes the plan ({len(self.outcomes)} tried)"
        best = changing[0]
        return f"top edit: {best.candidate.edit.describe()} ({best.candidate.detail}): ADE {best.ade_m:.2f} m; " \
               f"{best.verdict}"

    def markdown(self, top: int | None = None, heading: str = "## What the plan depends on") -> str:
        """The ranked table (the first `top` rows, all when None) with how the pass was run."""
        rows = self.outcomes if top is None else self.outcomes[:top]
        baseline = self.baseline
        score = "n/a" if baseline.score is None else f"{baseline.score:.3f}"
        lines = [heading, "",
                 f"{len(self.outcomes)} what-if edits of scene `{self.token}`, each planned and scored on its own "
                 f"against the logged plan ({self.score_name} {self.version} {score}; "
                 f"{baseline.why or 'no scores'}).",
                 f"Pass: {self.seconds:.1f} s, {self.per_edit_seconds:.2f} s per edit"
                 + (f" (logged plan {self.baseline_seconds:.1f} s)" if self.baseline_seconds else "") + ".",
                 f"Agents within ±{self.range_m:g} m of the ego (the BEV / LiDAR range: ±{PLANNING_RANGE_M:g} m) or "
                 f"{PATH_MARGIN_M:g} m "
                 "of the plan; " + ("on-route lights" if self.route_known else
                                    "every light (the route's lanes are unknown)") + "; other commands."
                 + (f" Sensors: {self.sensors_note}." if self.sensors_note else ""),
                 "Ranked: the logged first failure passes (with nothing newly failing, then with), then any other "
                 "verdict change, then the first failure moving in time, then ADE.", ""]
        if self.edits_before:
            lines[2:2] = [f"The scene is already edited: {', '.join(self.edits_before)}.", ""]
        lines += [f"| rank | edit | names | what | ADE m | goal shift m | Δ {self.score_name} | "
                  "sub-metrics before → after | s |", "|---|---|---|---|---|---|---|---|---|"]
        for rank, outcome in enumerate(rows, 1):
            lines.append(table_row(rank, outcome))
        if top is not None and len(self.outcomes) > top:
            lines.append(f"\n({len(self.outcomes) - top} more edits not shown)")
        return "\n".join(lines) + "\n"


def _number(value: float | None, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, fmt)


def table_row(rank: int, outcome: EditOutcome) -> str:
    """One markdown row of the ranked table."""
    c = outcome.candidate
    kind = {KIND_AGENT: "remove", KIND_LIGHT: "light", KIND_COMMAND: "command"}[c.kind]
    ade_text = "0" if not math.isnan(outcome.ade_m) and outcome.ade_m < NO_CHANGE_ADE_M else \
        _number(outcome.ade_m, ".2f")
    verdict = outcome.verdict.replace("|", "\\|")
    return (f"| {rank} | {kind} | `{c.target}` | {c.detail} | {ade_text} | {_number(outcome.goal_shift_m, '.2f')} "
            f"| {_number(outcome.delta_score, '+.3f')} | {verdict} | {outcome.seconds:.2f} |")


def score_name(version: str) -> str:
    return "EPDMS" if version == VERSION_V2_2 else "PDMS"
