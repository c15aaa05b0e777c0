"""The page's "What if" folder: edit the scene the model sees and re-plan (issue 26).

`WhatIfControls` owns the widgets and the selected agent's drag handle, and no other scene geometry (the preview's
agent outlines and ghosts live in `interactive.preview`). It keeps the *desired* edits, a `SceneEdits` of the
logged scene, and every change only validates them against that scene (`check_edits`) and asks the `RequestGate`
for a re-plan; the session reads `edits` into its one latest-wins request, and the worker applies them
(`LoadedScene.with_edits`). A refused value writes the last good one back and shows one line, as the other
controllers do.

Each control states an absolute target, so its edit replaces the earlier one of the same kind (`replace_edit`): a
dragged agent holds one `MoveAgent` from its logged pose, the speed slider one `SetEgoSpeed`, each light one
`SetLight`; a value back at the logged one drops its edit (`drop_logged`), so undoing every change by hand is the
logged scene again, bit for bit.

Agents are picked by a click on their footprint in the 3D preview (`pick_at`: the page's ground click asks here
first, so a click on an agent selects it and a click on free ground still sets the goal) or in the "agent"
dropdown. Frames: the current ego frame of the logged scene (x forward, y left, metres), the Viser world.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from goalflow_core.data.types import DrivingCommand, Scene
from goalflow_core.edits.apply import check_edits, light_connectors
from goalflow_core.edits.types import (
    COMMAND_NAMES,
    Edit,
    EditError,
    MoveAgent,
    RemoveAgent,
    SceneEdits,
    SetCommand,
    SetEgoSpeed,
    SetLight,
    ShiftAgent,
    parse_edit,
)
from goalflow_core.geometry import boxes_global_to_local, boxes_local_to_global
from goalflow_viz.interactive.controls import MessageBoard, RequestGate
from goalflow_viz.recording import paths
from goalflow_viz.replan import Replan

AGENT_HANDLE = paths.VISER_AGENT_HANDLE  # the selected agent's drag handle (a Viser transform control)
NO_AGENT = "none"
SPEED_RANGE_MPS = (0.0, 30.0)  # the slider's range; `SetEgoSpeed` itself allows 0..60 m/s (the `--edit` limit)
PICK_MARGIN_M = 0.5  # a click this close to an agent's footprint picks it (outlines are thin on screen)
REASON = "what-if"  # every what-if request's reason starts with this
EDIT_TEXT_HINT = ("an --edit text: remove=TRACK, move=TRACK:DX,DY[,DYAW], shift=TRACK:SECONDS, add=X,Y,YAW_DEG,SPEED, "
                  "light=CONNECTOR:red|green, command=left|straight|right, ego_speed=M_S, ego_start=DX,DY[,DYAW]")
NO_EDITS_TEXT = "scene: **as logged** (no edits)"
SENSITIVITY_LABEL = "What does the plan depend on?"


# -- pure helpers ------------------------------------------------------------------------------------------------


def _same_target(a: Edit, b: Edit) -> bool:
    """Whether `b` states a new value of what `a` set (so `b` replaces `a` instead of stacking on it)."""
    if isinstance(a, SetCommand | SetEgoSpeed):
        return type(a) is type(b)
    if isinstance(a, SetLight):
        return isinstance(b, SetLight) and a.connector == b.connector
    if isinstance(a, MoveAgent):
        return isinstance(b, MoveAgent) and a.track == b.track
    return False


def replace_edit(edits: SceneEdits, edit: Edit) -> SceneEdits:
    """`edits` with `edit` in place of the edit it supersedes (the same setting, or the same agent's move), else
    appended. Removing an agent also drops its earlier moves and shifts: the agent is gone either way."""
    kept = list(edits.edits)
    if isinstance(edit, RemoveAgent):
        kept = [e for e in kept if not (isinstance(e, MoveAgent | ShiftAgent) and e.track == edit.track)]
    for i, old in enumerate(kept):
        if _same_target(old, edit):
            kept[i] = edit
            return SceneEdits(tuple(kept))
    return SceneEdits((*kept, edit))


def is_logged_value(scene: Scene, edit: Edit) -> bool:
    """Whether `edit` sets what the logged current frame already has (an edit that changes nothing)."""
    frame = scene.current_frame
    if isinstance(edit, SetCommand):
        return edit.command == frame.ego.command
    if isinstance(edit, SetEgoSpeed):
        return edit.acceleration is None and math.isclose(edit.speed, frame.ego.speed, abs_tol=1e-9)
    if isinstance(edit, SetLight):
        return logged_light_states(scene).get(edit.connector) == edit.red
    if isinstance(edit, MoveAgent):
        return edit.dx == 0.0 and edit.dy == 0.0 and edit.dyaw_deg == 0.0
    return False


def drop_logged(scene: Scene, edits: SceneEdits) -> SceneEdits:
    """`edits` without the edits that set the logged values."""
    return SceneEdits(tuple(e for e in edits if not is_logged_value(scene, e)))


def logged_light_states(scene: Scene) -> dict[str, bool]:
    """connector -> red, for every connector with a light in the scene (`light_connectors`): its state in the
    current frame, else in the nearest frame that has it."""
    states: dict[str, bool] = {}
    order = sorted(range(len(scene.frames)), key=lambda i: abs(i - scene.current_index))
    for i in order:
        for connector, red in scene.frames[i].traffic_lights:
            states.setdefault(str(connector), bool(red))
    return {c: states.get(c, False) for c in light_connectors(scene)}


def agent_at(xy: Sequence[float], boxes: np.ndarray, margin: float = PICK_MARGIN_M) -> int | None:
    """The row of the agent box (N, 7) whose footprint, grown by `margin` metres, holds the ground point `xy`
    (the nearest centre among several), or None."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if not len(boxes):
        return None
    grown = boxes.copy()
    grown[:, 3:5] += 2 * margin
    offset = np.asarray(xy, dtype=np.float64)[:2] - grown[:, :2]
    c, s = np.cos(grown[:, 6]), np.sin(grown[:, 6])
    along, across = offset[:, 0] * c + offset[:, 1] * s, -offset[:, 0] * s + offset[:, 1] * c
    inside = (np.abs(along) <= grown[:, 3] / 2) & (np.abs(across) <= grown[:, 4] / 2)
    if not inside.any():
        return None
    rows = np.flatnonzero(inside)
    return int(rows[np.argmin(np.hypot(offset[rows, 0], offset[rows, 1]))])


def yaw_of(wxyz: Sequence[float]) -> float:
    """The heading (rad) of a quaternion (w, x, y, z) about +z."""
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def wrap_degrees(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


def edits_markdown(replan: Replan) -> str:
    """What the page's what-if summary says of the plan shown: the logged scene, or each applied edit and how the
    sensors the model saw were made ("cameras not edited" where the images are the logged ones)."""
    edited = replan.planned.loaded.edited
    if edited is None or not edited.edits:
        return NO_EDITS_TEXT
    lines = [f"scene: **what-if, {len(edited.edits)} edit{'s' if len(edited.edits) != 1 else ''}**"]
    lines += [f"- {text}" for text in edited.edits.describe()]
    lines.append(f"- sensors: {edited.sensor_note}")
    if not edited.cameras_edited:
        lines.append("- **cameras not edited**: the model sees the logged images of an edited scene")
    return "\n".join(lines)


@dataclass(frozen=True)
class AgentRow:
    """One agent of the logged current frame: its track, class and box (ego frame)."""

    track: str
    name: str
    box: np.ndarray  # (7,) [x, y, z, length, width, height, yaw]

    def describe(self) -> str:
        return f"{self.name} `{self.track}` at ({self.box[0]:.1f}, {self.box[1]:.1f}) m"


def agent_rows(scene: Scene) -> list[AgentRow]:
    ann = scene.current_frame.annotations
    boxes = np.asarray(ann.boxes_ego, dtype=np.float64).reshape(-1, 7)
    return [AgentRow(str(t), str(n), boxes[i]) for i, (t, n) in enumerate(zip(ann.track_tokens, ann.names,
                                                                               strict=True))]


# -- the controller ------------------------------------------------------------------------------------------------


class WhatIfControls:
    """Pick, remove and drag agents, flip lights, set the command and the ego speed, type any `--edit`, reset.

    Args:
        server: the page.
        gate: where a change asks for a re-plan (the session reads `edits` into the request).
        messages: the page's one-line warnings.
        on_sensitivity: runs the sensitivity pass of the shown plan ("What does the plan depend on?"), or None
            for a page without one.
    """

    latency_stage = "viser"

    def __init__(self, server: viser.ViserServer, gate: RequestGate, messages: MessageBoard,
                 on_sensitivity: Callable[[], None] | None = None) -> None:
        self._server, self._gate, self._messages = server, gate, messages
        self._lock = threading.RLock()  # Viser's pool threads and the worker both read and write the edits
        self._local = threading.local()  # programmatic widget writes on this thread make no edit
        self._scene: Scene | None = None
        self._agents: dict[str, AgentRow] = {}
        self._shown_boxes = np.zeros((0, 7))  # the shown plan's current-frame agents (moved ones where they are)
        self._shown_tracks: list[str] = []
        self._edits = SceneEdits()
        self._lights: dict[str, viser.GuiInputHandle] = {}
        self._logged_lights: dict[str, bool] = {}
        self.selected: str | None = None
        self._sensitivity: tuple[int, str] | None = None  # (re-plan index, table) of the last pass
        gui = server.gui
        with gui.add_folder("What if") as self.folder:
            self.hint = gui.add_markdown("click an agent in the 3D view (or pick it below) to remove or drag it")
            self.agent = gui.add_dropdown("agent", (NO_AGENT,), initial_value=NO_AGENT,
                                          hint="the agent to edit; a click on its outline in the 3D view picks it")
            self.agent_info = gui.add_markdown("selected: none")
            self.remove_button = gui.add_button("Remove agent", icon=viser.Icon.TRASH, disabled=True)
            self.command = gui.add_dropdown("driving command", tuple(COMMAND_NAMES), initial_value="straight")
            self.speed = gui.add_slider("ego speed (m/s)", min=SPEED_RANGE_MPS[0], max=SPEED_RANGE_MPS[1], step=0.1,
                                        initial_value=0.0, hint="the model's ego status and the scorer's start")
            with gui.add_folder("traffic lights", expand_by_default=False) as self.lights_folder:
                self.lights_note = gui.add_markdown("no traffic lights in this scene")
            self.edit_text = gui.add_text("add an edit", "", hint=EDIT_TEXT_HINT)
            self.reset_button = gui.add_button("Reset edits", icon=viser.Icon.RESTORE, disabled=True)
            self.summary = gui.add_markdown(NO_EDITS_TEXT)
            self.sensitivity_button = gui.add_button(
                SENSITIVITY_LABEL, icon=viser.Icon.LIST_SEARCH, visible=on_sensitivity is not None,
                hint="plan and score one what-if edit after another (each agent removed, each light flipped, each "
                     "other command) and rank them by how much they change the plan; takes a while")
            self.sensitivity = gui.add_markdown("")
        if on_sensitivity is not None:
            self.sensitivity_button.on_click(lambda _e: on_sensitivity())
        self.handle = server.scene.add_transform_controls(
            AGENT_HANDLE, scale=2.5, active_axes=(True, True, False), disable_sliders=True,
            rotation_limits=((0.0, 0.0), (0.0, 0.0), (-1000.0, 1000.0)), visible=False)
        self.agent.on_update(self._on_agent_picked)
        self.remove_button.on_click(lambda _e: self.remove_selected())
        self.command.on_update(self._on_command)
        self.speed.on_update(self._on_speed)
        self.edit_text.on_update(self._on_edit_text)
        self.reset_button.on_click(lambda _e: self.reset())
        self.handle.on_update(self._on_handle_moved)

    # -- the state the session reads ---------------------------------------------------------------------------

    @property
    def edits(self) -> SceneEdits:
        """The edits the page asks for now (of the logged scene)."""
        with self._lock:
            return self._edits

    @contextmanager
    def _quiet(self) -> Iterator[None]:
        """Widget writes inside make no edit and no request (showing a state, not choosing one)."""
        self._local.quiet = getattr(self._local, "quiet", 0) + 1
        try:
            yield
        finally:
            self._local.quiet -= 1

    @property
    def _is_quiet(self) -> bool:
        return getattr(self._local, "quiet", 0) > 0

    def set_scene(self, scene: Scene) -> None:
        """A newly loaded (logged) scene: its agents, lights, command and speed in the widgets; no edits."""
        with self._lock, self._quiet():
            self._scene, self._edits = scene, SceneEdits()
            self._agents = {row.track: row for row in agent_rows(scene)}
            self._shown_tracks = list(self._agents)
            self._shown_boxes = np.array([row.box for row in self._agents.values()]).reshape(-1, 7)
            self.agent.options = (NO_AGENT, *self._agents)
            self._select(None)
            self.agent.value = NO_AGENT
            command = scene.current_frame.ego.command
            logged = command.name.lower()
            self.command.options = tuple(COMMAND_NAMES) if logged in COMMAND_NAMES else (*COMMAND_NAMES, logged)
            self.command.value = logged
            self.speed.value = float(scene.current_frame.ego.speed)
            self._rebuild_lights(scene)
            self.reset_button.disabled = True
            self._sensitivity = None  # a pass is of its own scene
            self.sensitivity.content = ""

    def forget(self) -> str:
        """Drop every edit without a request (a scene change: edits belong to the scene they were made on);
        returns what it did, for the page ("" when there were none)."""
        with self._lock:
            had = len(self._edits)
            self._edits = SceneEdits()
        return f"{had} what-if edit{'s' if had != 1 else ''} dropped" if had else ""

    def revert_to(self, edits: SceneEdits) -> None:
        """Show `edits` again without requesting (the worker refused newer ones)."""
        with self._lock:
            self._edits = edits
            self._show_edit_widgets()

    # -- callbacks: validate, set the desired edits, request ----------------------------------------------------

    def _change(self, edits: SceneEdits, reason: str) -> bool:
        """Make `edits` (of the logged scene) the desired ones and request a re-plan; False (one line on the page)
        when they do not fit the scene."""
        with self._lock:
            scene = self._scene
            if scene is None:
                self._messages.show("what if: wait for the first plan")
                return False
            edits = drop_logged(scene, edits)
            try:
                check_edits(scene, edits)
            except EditError as exc:
                self._messages.show(f"what if: {exc}")
                self._show_edit_widgets()
                return False
            if edits == self._edits:
                return True
            self._edits = edits
            self.reset_button.disabled = not edits
        self._gate.request(f"{REASON}: {reason}")
        return True

    def apply(self, edit: Edit, reason: str = "edit") -> bool:
        """Add `edit` (replacing the edit it supersedes) and re-plan; False when it does not fit the scene."""
        return self._change(replace_edit(self.edits, edit), reason)

    def reset(self) -> None:
        """Back to the logged scene: every widget shows the logged state; one re-plan."""
        with self._lock:
            had = bool(self._edits)
            self._edits = SceneEdits()
            self._show_edit_widgets()
            self.reset_button.disabled = True
        if had:
            self._gate.request(f"{REASON}: reset")

    def pick(self, track: str | None) -> bool:
        """Select an agent of the logged current frame (None: none); False with one line for an unknown one."""
        with self._lock:
            if track is not None and track not in self._agents:
                self._messages.show(f"what if: no agent {track!r} in the current frame; pick one from the list")
                return False
            if any(isinstance(e, RemoveAgent) and e.track == track for e in self._edits):
                self._messages.show(f"what if: agent {track} is removed; Reset edits brings it back")
                track = None
            self._select(track)
            with self._quiet():
                self.agent.value = track or NO_AGENT
        return True

    def pick_at(self, xy: Sequence[float]) -> bool:
        """A ground click at `xy`: select the agent whose outline holds it and return True; False (the click is
        not an agent's) otherwise."""
        with self._lock:
            row = agent_at(xy, self._shown_boxes)
            if row is None:
                return False
            track = self._shown_tracks[row]
        if track not in self._agents:
            return False  # an added vehicle: edited through its --edit text
        self.pick(track)
        return True

    def remove_selected(self) -> bool:
        track = self.selected
        if track is None:
            self._messages.show("what if: pick an agent first (click its outline or choose it in the list)")
            return False
        if not self.apply(RemoveAgent(track), "remove"):
            return False
        self.pick(None)
        return True

    def move_selected(self, x: float, y: float, yaw: float) -> bool:
        """Place the selected agent at (x, y, yaw) of the ego frame (a `MoveAgent` from its logged pose)."""
        track = self.selected
        if track is None:
            return False
        box = self._agents[track].box
        dyaw = wrap_degrees(math.degrees(yaw - float(box[6])))
        move = MoveAgent(track, round(x - float(box[0]), 3), round(y - float(box[1]), 3), round(dyaw, 2))
        return self.apply(move, "move")

    def _select(self, track: str | None) -> None:
        self.selected = track
        self.remove_button.disabled = track is None
        if track is None:
            self.agent_info.content = "selected: none"
            self.handle.visible = False
            return
        row = self._agents[track]
        move = next((e for e in self._edits if isinstance(e, MoveAgent) and e.track == track), None)
        x, y, yaw = float(row.box[0]), float(row.box[1]), float(row.box[6])
        if move is not None:
            x, y, yaw = x + move.dx, y + move.dy, yaw + math.radians(move.dyaw_deg)
        self.agent_info.content = f"selected: {row.describe()}; drag the handle to move it"
        self.handle.position = (x, y, float(row.box[2]))
        self.handle.wxyz = yaw_wxyz(yaw)
        self.handle.visible = True

    def _on_agent_picked(self, _event: Any) -> None:
        if self._is_quiet:
            return
        value = str(self.agent.value)
        if not self.pick(None if value == NO_AGENT else value):
            with self._quiet():
                self.agent.value = self.selected or NO_AGENT

    def _on_handle_moved(self, event: Any) -> None:
        if self._is_quiet or getattr(event, "phase", "update") == "start":
            return  # grabbing the handle does not move the agent
        x, y, _ = (float(v) for v in self.handle.position)
        # A drag is continuous: each pose is the whole desired edit, the worker's latest-wins slot absorbs the flood.
        self.move_selected(x, y, yaw_of(self.handle.wxyz))

    def _on_command(self, _event: Any) -> None:
        if self._is_quiet:
            return
        value = str(self.command.value)
        if value not in COMMAND_NAMES and not self._is_logged_command(value):
            self._messages.show(f"driving command: {value!r} is not one of {', '.join(COMMAND_NAMES)}; refused")
            self._show_edit_widgets()
            return
        command = COMMAND_NAMES.get(value, DrivingCommand.UNKNOWN)
        self._change(replace_edit(self.edits, SetCommand(command)), "command")

    def _is_logged_command(self, value: str) -> bool:
        return self._scene is not None and self._scene.current_frame.ego.command.name.lower() == value

    def _on_speed(self, _event: Any) -> None:
        if self._is_quiet:
            return
        low, high = SPEED_RANGE_MPS
        try:
            speed = float(self.speed.value)
        except (TypeError, ValueError):
            speed = float("nan")
        if not math.isfinite(speed):
            self._messages.show(f"ego speed: {self.speed.value!r} is not a number; kept the previous value")
            self._show_edit_widgets()
            return
        if not low <= speed <= high:
            clamped = min(max(speed, low), high)
            self._messages.show(f"ego speed: {speed:g} m/s is outside [{low:g}, {high:g}]; clamped to {clamped:g}")
            with self._quiet():
                self.speed.value = clamped
            speed = clamped
        self._change(replace_edit(self.edits, SetEgoSpeed(speed)), "ego speed")

    def _light_callback(self, connector: str) -> Callable[[Any], None]:
        def on_update(_event: Any) -> None:
            if self._is_quiet:
                return
            red = bool(self._lights[connector].value)
            self._change(replace_edit(self.edits, SetLight(connector, red)), f"light {connector}")

        return on_update

    def _on_edit_text(self, _event: Any) -> None:
        if self._is_quiet:
            return
        text = str(self.edit_text.value).strip()
        if not text:
            return
        try:
            edit = parse_edit(text)
        except EditError as exc:
            self._messages.show(f"what if: {exc}")
            return
        if self.apply(edit, edit.text.split("=")[0]):
            with self._quiet():
                self.edit_text.value = ""

    # -- showing state ------------------------------------------------------------------------------------------

    def _rebuild_lights(self, scene: Scene) -> None:
        for handle in self._lights.values():
            handle.remove()
        self._lights = {}
        self._logged_lights = logged_light_states(scene)
        self.lights_note.content = (f"{len(self._logged_lights)} lane connectors with a light; ticked = red"
                                    if self._logged_lights else "no traffic lights in this scene")
        with self.lights_folder:
            for connector, red in self._logged_lights.items():
                handle = self._server.gui.add_checkbox(f"connector {connector} red", red)
                handle.on_update(self._light_callback(connector))
                self._lights[connector] = handle

    def _show_edit_widgets(self) -> None:
        """Every setting widget at the value the desired edits give it (the logged value where none)."""
        scene = self._scene
        if scene is None:
            return
        edits = self._edits
        with self._quiet():
            command = next((e.command for e in edits if isinstance(e, SetCommand)), scene.current_frame.ego.command)
            self.command.value = command.name.lower()
            speed = next((e.speed for e in edits if isinstance(e, SetEgoSpeed)), scene.current_frame.ego.speed)
            self.speed.value = float(speed)
            for connector, handle in self._lights.items():
                red = next((e.red for e in edits if isinstance(e, SetLight) and e.connector == connector),
                           self._logged_lights[connector])
                handle.value = red
            self.reset_button.disabled = not edits
            selected = self.selected
            if selected is not None and any(isinstance(e, RemoveAgent) and e.track == selected for e in edits):
                selected = None
            self._select(selected)
            self.agent.value = selected or NO_AGENT

    def show_sensitivity(self, markdown: str) -> None:
        """How far the sensitivity pass got, below the edits (its table comes with the plan, `on_replan`)."""
        self.sensitivity.content = markdown

    def on_replan(self, replan: Replan) -> None:
        """The summary of the edits the shown plan was made with, the sensitivity table (marked as an earlier
        plan's once the plan changed), and the plan's agents for click picking."""
        self.summary.content = edits_markdown(replan)
        if replan.sensitivity is not None:
            self._sensitivity = (replan.index, replan.sensitivity.markdown())
            self.sensitivity.content = self._sensitivity[1]
        elif self._sensitivity is not None and self._sensitivity[0] != replan.index:
            index, table = self._sensitivity
            self.sensitivity.content = (f"*of re-plan #{index}, not the plan shown: press "
                                        f"**{SENSITIVITY_LABEL}** again for it*\n\n{table}")
        ann = replan.scene.current_frame.annotations
        boxes = np.asarray(ann.boxes_ego, dtype=np.float64).reshape(-1, 7)
        edited = replan.planned.loaded.edited
        if edited is not None and edited.change.ego_moved:  # picking happens in the logged ego frame
            boxes = logged_frame_boxes(boxes, replan.scene.current_frame.ego.pose_global,
                                       edited.original.current_frame.ego.pose_global)
        with self._lock:
            self._shown_boxes, self._shown_tracks = boxes, [str(t) for t in ann.track_tokens]


def logged_frame_boxes(boxes: np.ndarray, pose: np.ndarray, logged_pose: np.ndarray) -> np.ndarray:
    """(N, 7) boxes of the ego frame at global `pose` in the ego frame at `logged_pose` (an edit that moved the
    ego's start moved the frame its scene's boxes are in)."""
    return boxes_global_to_local(boxes_local_to_global(boxes, pose), logged_pose)
