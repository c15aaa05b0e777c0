"""Viser GUI controllers: plan parameters, goal override, scene navigation, actions and the status panel.

Controllers own widgets and no geometry (the 3D preview lives in `interactive.preview`). Every callback only reads
widgets, validates, and calls `RequestGate.request`; the gate turns that into one latest-wins request for the
worker (`interactive.worker`). Nothing here plans, sleeps or renders. Viser does not validate programmatic assignments
(`handle.value = 5.0` on a 0..0.5 slider is accepted), so every callback clamps or refuses, writes the fixed value
back, and shows a message.

Frames: the goal override, ground clicks and the goal handle are in the current ego frame (x forward, y left, m);
the Viser world is that frame with +z up.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import viser

from goalflow_core.model.plan_limits import GOAL_LIMIT_M, LIMITS, ParamKind, ParamSpec, specs_of
from goalflow_core.model.types import GoalSource, PlanParams, PlanResult
from goalflow_viz.recording import paths
from goalflow_viz.replan import Replan

GOAL_OVERRIDE_LIMIT_M = GOAL_LIMIT_M  # |x|, |y| of a user goal, the same limit `plan` enforces


@dataclass(frozen=True)
class NumericSpec:
    """One numeric PlanParams field as a widget: its range, step and whether it is an integer."""

    field: str
    label: str
    low: float
    high: float
    step: float
    integer: bool = False
    hint: str = ""
    slider: bool = True  # False: a number box (ranges too wide for a slider)


def _inside_limit(field: str, low: float, high: float) -> bool:
    limit = LIMITS[field]
    return (limit.low is None or low >= limit.low) and (limit.high is None or high <= limit.high) and low <= high


def _numeric_spec(param: ParamSpec) -> NumericSpec:
    """The widget of one NUMBER row of the table: the limit's own range, or the narrower view of its `Widget`.
    Never wider than the limit, so the page cannot ask for a value that `plan` refuses."""
    assert param.limit is not None and param.widget is not None
    limit, widget = param.limit, param.widget
    low, high = widget.view if widget.view is not None else (limit.low, limit.high)
    if low is None or high is None or not _inside_limit(param.field, low, high):
        raise ValueError(f"widget range of {param.field} must be finite and inside {limit.range_text()}, "
                         f"got {widget.view}")
    return NumericSpec(param.field, widget.label, low, high, widget.step, limit.integer, widget.hint, not widget.box)


def widened_to(spec: NumericSpec, value: float) -> NumericSpec:
    """`spec` with its range stretched to hold `value` when the plan limits allow it (a page started from flags such
    as `--steps 80` shows 80, not a clamped 50); otherwise `spec` unchanged."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return spec
    if not math.isfinite(number) or (spec.integer and not number.is_integer()):
        return spec
    if spec.integer:  # int bounds keep the widget's value an int (a float max turns every value into a float)
        number = int(number)
    low, high = min(spec.low, number), max(spec.high, number)
    if (low, high) == (spec.low, spec.high) or not _inside_limit(spec.field, low, high):
        return spec
    return replace(spec, low=low, high=high)


# Both derived from the table in `goalflow_core.model.plan_limits`: a new slider is one row there.
NUMERIC_SPECS: tuple[NumericSpec, ...] = tuple(
    _numeric_spec(spec) for spec in specs_of(ParamKind.NUMBER) if spec.widget is not None)
BOOL_FIELDS: tuple[tuple[str, str], ...] = tuple(
    (spec.field, spec.widget.label) for spec in specs_of(ParamKind.SWITCH) if spec.widget is not None)
GOAL_SOURCE_OPTIONS: tuple[str, ...] = tuple(source.value for source in GoalSource)


# -- pure validation and geometry -------------------------------------------------------------------------------


def clamp_numeric(spec: NumericSpec, value: Any) -> tuple[float | int | None, str | None]:
    """(accepted value, message). Out of range -> clamped with a message; not a finite number -> (None, message)."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None, f"{spec.label}: {value!r} is not a number; kept the previous value"
    if not math.isfinite(number):
        return None, f"{spec.label}: {value!r} is not finite; kept the previous value"
    clamped = min(max(number, spec.low), spec.high)
    if spec.integer:
        clamped = int(round(clamped))
    message = None
    if clamped != number:
        message = f"{spec.label}: {value!r} is outside [{spec.low:g}, {spec.high:g}]; clamped to {clamped:g}"
    return (int(clamped) if spec.integer else float(clamped)), message


def clamp_goal_xy(value: Any) -> tuple[tuple[float, float] | None, str | None]:
    """A goal override (x, y) clamped to +-GOAL_OVERRIDE_LIMIT_M; (None, message) when not two finite numbers."""
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        return None, f"goal override: {value!r} is not an (x, y) pair; kept the previous value"
    if not (math.isfinite(x) and math.isfinite(y)):
        return None, f"goal override: {value!r} is not finite; kept the previous value"
    lim = GOAL_OVERRIDE_LIMIT_M
    cx, cy = min(max(x, -lim), lim), min(max(y, -lim), lim)
    message = None if (cx, cy) == (x, y) else f"goal override: ({x:g}, {y:g}) clamped to +-{lim:g} m"
    return (cx, cy), message


def ray_ground_intersection(
    ray_origin: Sequence[float], ray_direction: Sequence[float], ground_z: float = 0.0
) -> tuple[float, float] | None:
    """(x, y) where the ray hits the plane z = ground_z, or None if it is parallel to it or points away."""
    o = np.asarray(ray_origin, dtype=np.float64)
    d = np.asarray(ray_direction, dtype=np.float64)
    if abs(d[2]) < 1e-9:
        return None
    t = (ground_z - o[2]) / d[2]
    if t < 0:
        return None
    hit = o + t * d
    return float(hit[0]), float(hit[1])


def snap_to_vocabulary(xy: Sequence[float], vocabulary_xy: np.ndarray) -> tuple[int, tuple[float, float]]:
    """(index, (x, y)) of the vocabulary point nearest to `xy`. vocabulary_xy: (N, >=2) float, ego frame."""
    pts = np.asarray(vocabulary_xy, dtype=np.float64)[:, :2]
    index = int(np.argmin(np.sum((pts - np.asarray(xy, dtype=np.float64)[None, :2]) ** 2, axis=1)))
    return index, (float(pts[index, 0]), float(pts[index, 1]))


# -- the gate between widgets and the worker -------------------------------------------------------------------


class RequestGate:
    """Turns widget events into calls of `submit(reason)`; `batch()` folds several widget writes into one call.

    A batch is per thread: Viser's pool threads handling other clients' events are not held back by it.
    """

    def __init__(self, submit: Callable[[str], None]) -> None:
        self._submit = submit
        self._local = threading.local()

    def request(self, reason: str) -> None:
        if getattr(self._local, "depth", 0) > 0:
            return
        self._submit(reason)

    @contextmanager
    def batch(self, reason: str) -> Iterator[None]:
        """Widget writes inside do not request; exactly one request with `reason` is made at the end."""
        self._local.depth = getattr(self._local, "depth", 0) + 1
        try:
            yield
        finally:
            self._local.depth -= 1
        if self._local.depth == 0:
            self._submit(reason)

    @contextmanager
    def suppressed(self) -> Iterator[None]:
        """Widget writes inside make no request at all (reverting a refused value)."""
        self._local.depth = getattr(self._local, "depth", 0) + 1
        try:
            yield
        finally:
            self._local.depth -= 1


class MessageBoard:
    """One markdown line for warnings (clamped values, refused tokens, failed plans) visible to every client."""

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self._markdown = server.gui.add_markdown("")
        self.last_message = ""

    def show(self, message: str) -> None:
        self.last_message = message
        self._markdown.content = f"**note:** {message}" if message else ""
        for client in self._server.get_clients().values():
            client.add_notification("goalflow-viz", message, auto_close_seconds=4.0, color="yellow")

    def clear(self) -> None:
        self.last_message = ""
        self._markdown.content = ""


# -- controllers --------------------------------------------------------------------------------------------------


class PlanControls:
    """Plan-parameter widgets, the goal source, the goal override (input, ground click, draggable handle)."""

    latency_stage = "viser"

    def __init__(
        self, server: viser.ViserServer, gate: RequestGate, messages: MessageBoard, defaults: PlanParams
    ) -> None:
        self._server, self._gate, self._messages = server, gate, messages
        self._vocabulary_xy: np.ndarray | None = None
        self._local = threading.local()  # per callback thread: a goal write that must not switch the source
        gui = server.gui
        self.numeric: dict[str, viser.GuiInputHandle] = {}
        self.specs = {spec.field: widened_to(spec, getattr(defaults, spec.field)) for spec in NUMERIC_SPECS}
        with gui.add_folder("Plan"):
            for spec in self.specs.values():
                initial = getattr(defaults, spec.field)
                if spec.slider:
                    handle = gui.add_slider(
                        spec.label, min=spec.low, max=spec.high, step=spec.step, initial_value=initial, hint=spec.hint
                    )
                else:
                    handle = gui.add_number(
                        spec.label, initial, min=spec.low, max=spec.high, step=spec.step, hint=spec.hint
                    )
                handle.on_update(self._numeric_callback(spec, handle))
                self.numeric[spec.field] = handle
            self.toggles: dict[str, viser.GuiInputHandle] = {}
            for field, label in BOOL_FIELDS:
                toggle = gui.add_checkbox(label, bool(getattr(defaults, field)))
                toggle.on_update(lambda _e, f=field: self._gate.request(f))
                self.toggles[field] = toggle
        with gui.add_folder("Goal"):
            self.goal_source = gui.add_dropdown(
                "goal source", GOAL_SOURCE_OPTIONS, initial_value=defaults.goal_source.value
            )
            self._last_goal_source = defaults.goal_source.value
            self.goal_source.on_update(self._on_goal_source_changed)
            initial_xy = defaults.goal_override_xy or (0.0, 0.0)
            lim = GOAL_OVERRIDE_LIMIT_M
            self.goal_xy = gui.add_vector2(
                "goal override", tuple(initial_xy), min=(-lim, -lim), max=(lim, lim), step=0.1,
                hint="ego frame (x forward, y left), m; click the ground to set it",
            )
            self._last_goal_xy = tuple(float(v) for v in initial_xy)
            self.goal_xy.on_update(self._on_goal_xy_changed)
            self.keep_raw_click = gui.add_checkbox(
                "keep raw click", False, hint="off: a click snaps to the nearest vocabulary point"
            )
        self.goal_handle = server.scene.add_transform_controls(
            paths.VISER_GOAL_HANDLE, scale=2.0, disable_rotations=True, active_axes=(True, True, False),
            position=(float(initial_xy[0]), float(initial_xy[1]), 0.0),
        )
        self.goal_handle.on_update(self._on_goal_handle_moved)
        # Who else may take a ground click first (the what-if folder picks an agent under it): (x, y) -> taken.
        self.click_claims: list[Callable[[tuple[float, float]], bool]] = []
        server.scene.on_click()(self._on_scene_click)
        self._last_numeric = {spec.field: getattr(defaults, spec.field) for spec in NUMERIC_SPECS}

    # -- reading and writing the whole state

    def params(self) -> PlanParams:
        """The PlanParams the widgets show now."""
        values: dict[str, Any] = {}
        for spec in NUMERIC_SPECS:
            raw = self.numeric[spec.field].value
            values[spec.field] = int(round(raw)) if spec.integer else float(raw)
        for field, toggle in self.toggles.items():
            values[field] = bool(toggle.value)
        x, y = self.goal_xy.value
        return PlanParams(
            goal_source=GoalSource(self.goal_source.value), goal_override_xy=(float(x), float(y)), **values
        )

    def apply(self, params: PlanParams, reason: str) -> None:
        """Show `params` in every widget, then request once."""
        with self._gate.batch(reason):
            for spec in NUMERIC_SPECS:
                self.numeric[spec.field].value = getattr(params, spec.field)
            for field, toggle in self.toggles.items():
                toggle.value = bool(getattr(params, field))
            self.goal_source.value = params.goal_source.value
            if params.goal_override_xy is not None:
                self.goal_xy.value = tuple(float(v) for v in params.goal_override_xy)

    def set_vocabulary(self, vocabulary_xy: np.ndarray | None) -> None:
        """The current scene's vocabulary (N, >=2) for click snapping, or None when the scene has none."""
        self._vocabulary_xy = None if vocabulary_xy is None else np.asarray(vocabulary_xy)[:, :2].copy()

    def set_goal_override(self, xy: Sequence[float], *, snap: bool, reason: str) -> tuple[float, float]:
        """Switch the goal source to override at `xy` (snapped to the vocabulary if asked); one request."""
        target = (float(xy[0]), float(xy[1]))
        if snap and self._vocabulary_xy is not None and len(self._vocabulary_xy):
            _, target = snap_to_vocabulary(target, self._vocabulary_xy)
        clamped, message = clamp_goal_xy(target)
        assert clamped is not None
        if message:
            self._messages.show(message)
        with self._gate.batch(reason):
            self.goal_xy.value = clamped
            self.goal_source.value = GoalSource.OVERRIDE.value
        return clamped

    def on_replan(self, replan: Replan) -> None:
        """Park the draggable handle on the goal the plan used (no request)."""
        goal_xy = replan.result.goal_xy
        if goal_xy is not None:
            self.goal_handle.position = (float(goal_xy[0]), float(goal_xy[1]), 0.0)

    # -- callbacks (only validate and request)

    def _numeric_callback(self, spec: NumericSpec, handle: viser.GuiInputHandle) -> Callable[[Any], None]:
        def on_update(_event: Any) -> None:
            accepted, message = clamp_numeric(spec, handle.value)
            if message:
                self._messages.show(message)
            if accepted is None:
                with self._gate.suppressed():  # refused: back to the last valid value, nothing to re-plan
                    handle.value = self._last_numeric[spec.field]
                return
            if accepted != handle.value or type(accepted) is not type(handle.value):
                handle.value = accepted  # the nested callback sees a valid value and requests
                return
            self._last_numeric[spec.field] = accepted
            self._gate.request(spec.field)

        return on_update

    def _on_goal_source_changed(self, _event: Any) -> None:
        value = self.goal_source.value
        if value not in GOAL_SOURCE_OPTIONS:
            self._messages.show(f"goal source: {value!r} is not one of {', '.join(GOAL_SOURCE_OPTIONS)}; refused")
            with self._gate.suppressed():
                self.goal_source.value = self._last_goal_source
            return
        self._last_goal_source = value
        self._gate.request("goal_source")

    def _on_goal_xy_changed(self, _event: Any) -> None:
        accepted, message = clamp_goal_xy(self.goal_xy.value)
        if message:
            self._messages.show(message)
        if accepted is None:
            with self._gate.suppressed():
                self.goal_xy.value = self._last_goal_xy
            return
        if accepted != tuple(self.goal_xy.value):
            self.goal_xy.value = accepted
            return
        self._last_goal_xy = accepted
        self.goal_handle.position = (accepted[0], accepted[1], 0.0)
        if getattr(self._local, "keep_source", False):
            self._gate.request("goal_override")
            return
        # Typing a goal means "plan to this goal": the source follows, and both writes make one request.
        with self._gate.batch("goal_override"):
            if self.goal_source.value != GoalSource.OVERRIDE.value:
                self.goal_source.value = GoalSource.OVERRIDE.value

    def reset_goal_override(self, defaults: PlanParams) -> str:
        """Back to the checkpoint's goal (an override is in the ego frame of the scene it was set on, so it means
        nothing in another scene); the other parameters stay. Makes no request of its own (call it inside a
        batch). Returns what it did, for the page."""
        xy = tuple(float(v) for v in (defaults.goal_override_xy or (0.0, 0.0)))
        was_override = self.goal_source.value == GoalSource.OVERRIDE.value
        with self._gate.suppressed():
            if was_override:
                self.goal_source.value = defaults.goal_source.value
            self._local.keep_source = True  # this write resets the goal; it does not choose the override
            try:
                self.goal_xy.value = xy
            finally:
                self._local.keep_source = False
        source = f"; goal source back to {defaults.goal_source.value}" if was_override else ""
        return f"goal override reset to ({xy[0]:g}, {xy[1]:g}){source}; plan parameters kept"

    def _on_scene_click(self, event: viser.SceneClickEvent) -> None:
        hit = ray_ground_intersection(event.ray_origin, event.ray_direction)
        if hit is None:
            self._messages.show("click: the ray does not reach the ground; click below the horizon")
            return
        if any(claim(hit) for claim in self.click_claims):
            return  # a click on an agent's outline selects it; it does not move the goal
        self.set_goal_override(hit, snap=not self.keep_raw_click.value, reason="ground_click")

    def _on_goal_handle_moved(self, event: Any) -> None:
        if getattr(event, "phase", "update") == "start":
            return  # grabbing the handle does not move it
        x, y, _ = (float(v) for v in self.goal_handle.position)
        # A drag is continuous: keep the raw point while dragging, the worker's latest-wins slot absorbs the flood.
        self.set_goal_override((x, y), snap=False, reason="goal_handle")


class SceneNavigator:
    """Previous/next buttons and a token box over a fixed list of scene tokens."""

    def __init__(
        self, server: viser.ViserServer, gate: RequestGate, messages: MessageBoard, tokens: Sequence[str],
        initial_token: str, on_switch: Callable[[str], None] | None = None,
    ) -> None:
        self._gate, self._messages = gate, messages
        self._on_switch = on_switch  # runs inside the switch's one request (resets what is scene-specific)
        self.tokens = list(tokens)
        self._index_of = {token: i for i, token in enumerate(self.tokens)}
        gui = server.gui
        with gui.add_folder("Scene"):
            self.token_box = gui.add_text("token", initial_token)
            with gui.add_folder("browse", expand_by_default=True):
                self.prev_button = gui.add_button("previous scene", icon=viser.Icon.ARROW_LEFT)
                self.next_button = gui.add_button("next scene", icon=viser.Icon.ARROW_RIGHT)
            self.position = gui.add_markdown(self._position_text(initial_token))
        self._token = initial_token
        self.token_box.on_update(self._on_token_changed)
        self.prev_button.on_click(lambda _e: self.step(-1))
        self.next_button.on_click(lambda _e: self.step(+1))

    @property
    def token(self) -> str:
        return self._token

    def step(self, delta: int) -> None:
        index = self._index_of.get(self._token, 0)
        if not self.tokens:
            return
        self.token_box.value = self.tokens[(index + delta) % len(self.tokens)]

    def revert_to(self, token: str) -> None:
        """Show `token` again without requesting (a scene that failed to load)."""
        self._token = token
        self.position.content = self._position_text(token)
        with self._gate.suppressed():
            self.token_box.value = token

    def set_tokens(self, tokens: Sequence[str], token: str) -> None:
        """Walk only `tokens` from now on (e.g. a filtered list) and move to `token`, one of them."""
        self.tokens = list(tokens)
        self._index_of = {t: i for i, t in enumerate(self.tokens)}
        self.position.content = self._position_text(self._token)
        self.token_box.value = token

    def _position_text(self, token: str) -> str:
        index = self._index_of.get(token)
        return f"scene {index + 1} of {len(self.tokens)}" if index is not None else f"{len(self.tokens)} scenes"

    def _on_token_changed(self, _event: Any) -> None:
        token = self.token_box.value.strip()
        if token not in self._index_of:
            self._messages.show(f"token {token!r} is not in this split; pick one with previous/next")
            with self._gate.suppressed():
                self.token_box.value = self._token
            return
        if token != self.token_box.value:
            self.token_box.value = token
            return
        if token == self._token:
            return  # the scene shown (a refused token written back, or the same one typed again)
        with self._gate.batch("scene"):
            self._token = token
            self.position.content = self._position_text(token)
            if self._on_switch is not None:
                self._on_switch(token)


class ActionButtons:
    """Re-run, reset to the checkpoint defaults, and save the current state as a downloadable .rrd."""

    def __init__(
        self, server: viser.ViserServer, gate: RequestGate, plan_controls: PlanControls, defaults: PlanParams,
        on_save: Callable[[viser.ClientHandle | None], None],
    ) -> None:
        gui = server.gui
        with gui.add_folder("Actions"):
            self.rerun_button = gui.add_button("re-run", icon=viser.Icon.REFRESH)
            self.reset_button = gui.add_button("reset to checkpoint defaults", icon=viser.Icon.RESTORE)
            self.save_button = gui.add_button("save .rrd", icon=viser.Icon.DOWNLOAD)
        self.rerun_button.on_click(lambda _e: gate.request("re-run"))
        self.reset_button.on_click(lambda _e: plan_controls.apply(defaults, "reset"))
        self.save_button.on_click(lambda event: on_save(event.client))


METRICS_VERSION_LABELS: dict[str, str] = {
    "v1.1": "NAVSIM v1.1 PDMS, the paper's",
    "v1.0": "NAVSIM v1.0 PDMS, GoalFlow's scorer",
    "v2.2": "NAVSIM v2.2 EPDMS",
}
RESCORE_REASON = "metrics version"  # the reason of a re-score: the same plan, scored under another version


def scores_label(replan: Replan) -> str:
    """How the page names the scores it shows: "NAVSIM v2.2 EPDMS, human filter recompute, lqr_bicycle states"."""
    scores = replan.scores
    if scores is None:
        return "no scores"
    table = scores.scores
    label = METRICS_VERSION_LABELS.get(table.version, table.version)
    filtered = f", human filter {table.human_filter}" if table.human_filter else ""
    return f"{label}{filtered}, {table.state_mode} states"


class ScoringControls:
    """Which NAVSIM version scores everything the page and its recording show. A switch re-scores the shown plan
    without re-planning (and every later re-plan scores with it); the panel says what the last scores cost."""

    latency_stage = "viser"

    def __init__(self, server: viser.ViserServer, initial_version: str, on_change: Callable[[str], None]) -> None:
        gui = server.gui
        with gui.add_folder("Scoring"):
            self.version = gui.add_dropdown(
                "metrics version", options=tuple(METRICS_VERSION_LABELS), initial_value=initial_version,
                hint="v1.1: the paper's PDMS; v1.0: GoalFlow's bundled scorer; v2.2: EPDMS (TLC, LK, HC, EC; "
                     "EC plans the frame 0.5 s earlier too). Switching re-scores without re-planning.")
            self.note = gui.add_markdown(f"scores: {METRICS_VERSION_LABELS[initial_version]}")
        self.version.on_update(lambda _event: on_change(str(self.version.value)))

    def on_replan(self, replan: Replan) -> None:
        ms = replan.latency.stages_ms.get("metrics")
        cost = "" if ms is None else f" ({ms:.1f} ms"
        if cost and replan.reason == RESCORE_REASON:
            cost += ", re-scored without re-planning"
        self.note.content = f"scores: **{scores_label(replan)}**{cost + ')' if cost else ''}"


PIN_LABEL = "Pin as reference"
ORIGINAL_LABEL = "original"  # the reference the first what-if edit pins: "original #3", the logged scene's plan
UNPIN_LABEL = "Unpin"
NO_PIN_TEXT = ("reference: none. **Pin as reference** keeps the current plan (magenta) and compares every later "
               "re-plan with it; a scene change unpins.")


class PinControls:
    """Pin the current plan as the reference of an A/B comparison, unpin it, and the comparison table."""

    latency_stage = "viser"

    def __init__(
        self, server: viser.ViserServer, on_pin: Callable[[], None], on_unpin: Callable[[], None]
    ) -> None:
        gui = server.gui
        with gui.add_folder("Compare (A/B)"):
            self.pin_button = gui.add_button(PIN_LABEL, icon=viser.Icon.PIN,
                                             hint="keep the current plan and compare later re-plans with it")
            self.unpin_button = gui.add_button(UNPIN_LABEL, icon=viser.Icon.PINNED_OFF, disabled=True)
            self.table = gui.add_markdown(NO_PIN_TEXT)
        self.pin_button.on_click(lambda _e: on_pin())
        self.unpin_button.on_click(lambda _e: on_unpin())
        self._comparing = False

    def on_replan(self, replan: Replan) -> None:
        """The reference against this plan (full plans only: a provisional stage is not compared), or the
        unpinned text once the reference is gone."""
        reference = replan.reference
        if reference is None:
            if self._comparing:
                self.show_unpinned()
            return
        if replan.provisional:
            return
        what = f"re-plan **#{reference.index}**" if reference.index else f"**{reference.label}**"
        if reference.label.startswith(ORIGINAL_LABEL):  # pinned by the first what-if edit
            what = f"**{reference.label}**, the logged scene's plan"
        self.table.content = f"reference: {what} (magenta in both viewers)\n\n" + replan.comparison()
        self.unpin_button.disabled = False
        self._comparing = True

    def show_pending(self, label: str) -> None:
        """A reference set before the scene's first plan."""
        self.table.content = f"reference: **{label}**; compared with the first plan once it is made"
        self.unpin_button.disabled = False

    def show_unpinned(self, note: str = "") -> None:
        self.table.content = NO_PIN_TEXT + (f" ({note})" if note else "")
        self.unpin_button.disabled = True
        self._comparing = False


class StatusPanel:
    """Read-only text: the last re-plan's latency, what was output and why, and the output's metrics."""

    latency_stage = "viser"

    def __init__(self, server: viser.ViserServer) -> None:
        with server.gui.add_folder("Status"):
            self.stage = server.gui.add_markdown("starting ...")  # loading a scene / which plan stage is shown
            self.latency = server.gui.add_markdown("latency: -")
            self.output = server.gui.add_markdown("output: -")
            self.metrics = server.gui.add_markdown("metrics: -")

    def show_loading(self, token: str, line: str) -> None:
        """A scene load in progress: "loading scene T: encoding: navi perception (3/6) 4.1 s"."""
        self.stage.content = f"loading scene `{token}`: {line}"

    def on_replan(self, replan: Replan) -> None:
        """The plan's stage, latency (total = widget event -> this panel) and the shown trajectories' metrics."""
        latency = {**replan.latency.stages_ms, "total": replan.latency.since_submitted_ms()}
        threads = None if replan.latency.threads is None else replan.latency.threads.describe()
        self.show_plan(replan.index, replan.result, latency, threads)
        self.show_metrics(replan.metric_rows(("output", "chosen")) or None, scores_label(replan))

    def show_plan(self, replan_index: int, result: PlanResult, latency_ms: Mapping[str, float],
                  threads: str | None = None) -> None:
        """threads: what the plan ran on ("2 threads", or why fewer: `ThreadChoice.describe`)."""
        parts = ", ".join(f"{name} {ms:.1f}" for name, ms in latency_ms.items() if name != "total")
        reused = f"; reused unchanged: {', '.join(result.reused_flows)}" if result.reused_flows else ""
        on = f"; on {threads}" if threads else ""
        total = latency_ms.get("total", 0.0)
        self.latency.content = f"re-plan #{replan_index}: **{total:.1f} ms** ({parts}{reused}{on})"
        which = "shadow" if result.used_shadow else f"chosen (sample {result.chosen_index})"
        self.output.content = f"output: **{which}**, {result.output_reason}"
        if result.provisional:
            self.output.content = f"**{result.stage_label}** (the full plan follows) | " + self.output.content
            self.stage.content = (f"showing re-plan #{replan_index}: **{result.stage_label}**; the full plan "
                                  "follows")
        else:
            self.stage.content = f"showing re-plan #{replan_index}: final, {result.stage_label}"

    def show_metrics(self, metrics: Mapping[str, Mapping[str, float]] | None, label: str) -> None:
        """metrics: trajectory name ("output", "chosen", ...) -> metric name -> value, or None (no map); label:
        which scorer made them (`scores_label`)."""
        if not metrics:
            self.metrics.content = "metrics: - (needs a map)"
            return
        lines = [f"{name}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()) for name, row in metrics.items()]
        self.metrics.content = f"metrics ({label}, EP vs PDM-Closed): " + "; ".join(lines)
