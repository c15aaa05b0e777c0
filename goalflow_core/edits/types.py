"""What-if edits of a scene, as data: one small frozen value per edit, and `SceneEdits`, an ordered list of them.

An edit says what to change in the scene the model sees; `goalflow_core.edits.apply` checks it against a scene and
applies it. Poses are in the *current* frame's ego frame (rear axle, x forward, y left), metres and degrees, as a
reviewer reads them off the BEV. Agents are named by their annotation track token as the log has it (OpenScene's
`track_tokens`), lights by their lane-connector id (OpenScene's `traffic_lights`).

Every edit has one text form, the `--edit` value of `goalflow-viz scene` (`Edit.text`), and `parse_edit` reads it
back: the saved page state stores edits in that form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from goalflow_core.data.types import DrivingCommand
from goalflow_core.errors import InvalidParameter


class EditError(InvalidParameter):
    """An edit that does not parse, or does not fit the scene (an unknown track, a connector without a light)."""


COMMAND_NAMES: dict[str, DrivingCommand] = {
    "left": DrivingCommand.LEFT, "straight": DrivingCommand.STRAIGHT, "right": DrivingCommand.RIGHT,
}


def _num(value: float) -> str:
    return f"{value:g}"


@dataclass(frozen=True)
class RemoveAgent:
    """Take one agent out of every frame of the scene (observation, metrics and, where possible, sensors)."""

    track: str

    @property
    def text(self) -> str:
        return f"remove={self.track}"

    def describe(self) -> str:
        return f"remove agent {self.track}"


@dataclass(frozen=True)
class MoveAgent:
    """Move one agent's whole track rigidly: rotate it by `dyaw_deg` about the agent's current-frame centre, then
    translate it by (dx, dy) metres (current ego frame)."""

    track: str
    dx: float
    dy: float
    dyaw_deg: float = 0.0

    @property
    def text(self) -> str:
        yaw = f",{_num(self.dyaw_deg)}" if self.dyaw_deg else ""
        return f"move={self.track}:{_num(self.dx)},{_num(self.dy)}{yaw}"

    def describe(self) -> str:
        yaw = f", {_num(self.dyaw_deg)}°" if self.dyaw_deg else ""
        return f"move agent {self.track} by ({_num(self.dx)} m, {_num(self.dy)} m{yaw})"


@dataclass(frozen=True)
class ShiftAgent:
    """Shift one agent in time along its own track: in each frame it is where the log has it `seconds` later
    (linear between annotated frames, constant velocity past the track's ends)."""

    track: str
    seconds: float

    @property
    def text(self) -> str:
        return f"shift={self.track}:{_num(self.seconds)}"

    def describe(self) -> str:
        return f"shift agent {self.track} by {self.seconds:+g} s along its track"


CAR_SIZE: tuple[float, float, float] = (4.6, 1.9, 1.5)  # length, width, height (m): the demo world's car


@dataclass(frozen=True)
class AddVehicle:
    """Add a vehicle at (x, y, yaw) of the current ego frame, driving straight on at `speed` m/s (0: parked), present
    in every frame of the scene.

    Attributes:
        x / y: metres; yaw: radians (the text form is in degrees); speed: m/s along yaw.
        size: (length, width, height) metres; the demo world's car by default.
        token: its track token; None: one derived from the edit (the same edit names the same car). Naming an
            agent the demo world knows draws it as that agent (what "remove it, then add it back" needs).
    """

    x: float
    y: float
    yaw: float
    speed: float = 0.0
    size: tuple[float, float, float] = CAR_SIZE
    token: str | None = None

    @property
    def text(self) -> str:
        size = "" if self.size == CAR_SIZE else "," + ",".join(_num(v) for v in self.size)
        return f"add={_num(self.x)},{_num(self.y)},{_num(math.degrees(self.yaw))},{_num(self.speed)}{size}"

    @property
    def track(self) -> str:
        """The track token of the added vehicle (16 hex)."""
        from goalflow_core.data.writer import deterministic_token

        return self.token if self.token is not None else deterministic_token(f"what-if/{self.text}")

    def describe(self) -> str:
        motion = f"at {_num(self.speed)} m/s" if self.speed else "parked"
        return (f"add a vehicle {self.track} at ({_num(self.x)} m, {_num(self.y)} m, "
                f"{math.degrees(self.yaw):.0f}°), {motion}")


@dataclass(frozen=True)
class SetLight:
    """Set one lane connector's traffic light red or green in every frame of the scene."""

    connector: str
    red: bool

    @property
    def text(self) -> str:
        return f"light={self.connector}:{'red' if self.red else 'green'}"

    def describe(self) -> str:
        return f"light {self.connector} → {'red' if self.red else 'green'}"


@dataclass(frozen=True)
class SetCommand:
    """Replace the current frame's driving command (the model's input)."""

    command: DrivingCommand

    @property
    def text(self) -> str:
        return f"command={self.command.name.lower()}"

    def describe(self) -> str:
        return f"command → {self.command.name.lower()}"


@dataclass(frozen=True)
class SetEgoSpeed:
    """Replace the current frame's ego speed (m/s, along its velocity's direction) and, when given, its
    longitudinal acceleration (m/s^2): the model's ego status and the scorer's start state."""

    speed: float
    acceleration: float | None = None

    @property
    def text(self) -> str:
        return f"ego_speed={_num(self.speed)}" + ("" if self.acceleration is None else f",{_num(self.acceleration)}")

    def describe(self) -> str:
        accel = "" if self.acceleration is None else f", acceleration {_num(self.acceleration)} m/s²"
        return f"ego speed → {_num(self.speed)} m/s{accel}"


@dataclass(frozen=True)
class ShiftEgoStart:
    """Move the ego's start pose by (dx, dy) metres and dyaw degrees in its own frame; its logged past moves with
    it (the same rigid motion), its logged future (the human trajectory) stays where the log has it."""

    dx: float
    dy: float
    dyaw_deg: float = 0.0

    @property
    def text(self) -> str:
        yaw = f",{_num(self.dyaw_deg)}" if self.dyaw_deg else ""
        return f"ego_start={_num(self.dx)},{_num(self.dy)}{yaw}"

    def describe(self) -> str:
        yaw = f", {_num(self.dyaw_deg)}°" if self.dyaw_deg else ""
        return f"ego start moved by ({_num(self.dx)} m, {_num(self.dy)} m{yaw})"


Edit = RemoveAgent | MoveAgent | ShiftAgent | AddVehicle | SetLight | SetCommand | SetEgoSpeed | ShiftEgoStart
AGENT_EDITS = (RemoveAgent, MoveAgent, ShiftAgent)
EDIT_SYNTAX = ("remove=TRACK, move=TRACK:DX,DY[,DYAW_DEG], shift=TRACK:SECONDS, add=X,Y,YAW_DEG,SPEED[,L,W,H], "
               "light=CONNECTOR:red|green, command=left|straight|right, ego_speed=M_S[,ACCEL], "
               "ego_start=DX,DY[,DYAW_DEG]")


@dataclass(frozen=True)
class SceneEdits:
    """An ordered list of edits, applied in order (a later edit of the same agent acts on the earlier result)."""

    edits: tuple[Edit, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.edits)

    def __len__(self) -> int:
        return len(self.edits)

    def __iter__(self):  # noqa: ANN204 - an iterator of Edit
        return iter(self.edits)

    def plus(self, edit: Edit) -> SceneEdits:
        return SceneEdits((*self.edits, edit))

    def texts(self) -> list[str]:
        """Each edit's `--edit` form (what a saved page state stores)."""
        return [e.text for e in self.edits]

    def describe(self) -> list[str]:
        return [e.describe() for e in self.edits]

    @staticmethod
    def parse(texts: list[str] | tuple[str, ...]) -> SceneEdits:
        return SceneEdits(tuple(parse_edit(t) for t in texts))


def _numbers(text: str, what: str, low: int, high: int, edit: str) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if not values or not low <= len(values) <= high or not all(abs(v) < 1e6 for v in values):
        raise EditError(f"--edit {edit}: {what} must be {low}{'' if low == high else f' to {high}'} numbers "
                        f"separated by commas, not {text!r}")
    return values


def _split_track(value: str, edit: str) -> tuple[str, str]:
    track, sep, rest = value.partition(":")
    if not sep or not track or not rest:
        raise EditError(f"--edit {edit}: expected TRACK:VALUES (e.g. {edit.split('=')[0]}=1a2b3c4d5e6f7a8b:2,0)")
    return track, rest


def parse_edit(text: str) -> Edit:
    """One edit from its `--edit` text; EditError (exit 9) naming the syntax when it does not parse."""
    key, sep, value = text.strip().partition("=")
    key = key.strip().lower()
    value = value.strip()
    if not sep or not value:
        raise EditError(f"--edit {text!r}: expected KEY=VALUE, one of {EDIT_SYNTAX}")
    if key == "remove":
        return RemoveAgent(value)
    if key == "move":
        track, rest = _split_track(value, text)
        numbers = _numbers(rest, "DX,DY[,DYAW_DEG]", 2, 3, text)
        return MoveAgent(track, numbers[0], numbers[1], numbers[2] if len(numbers) > 2 else 0.0)
    if key == "shift":
        track, rest = _split_track(value, text)
        return ShiftAgent(track, _numbers(rest, "SECONDS", 1, 1, text)[0])
    if key == "add":
        numbers = _numbers(value, "X,Y,YAW_DEG,SPEED[,LENGTH,WIDTH,HEIGHT]", 4, 7, text)
        if len(numbers) not in (4, 7):
            raise EditError(f"--edit {text}: add takes X,Y,YAW_DEG,SPEED or X,Y,YAW_DEG,SPEED,LENGTH,WIDTH,HEIGHT")
        x, y, yaw, speed = numbers[:4]
        if speed < 0:
            raise EditError(f"--edit {text}: SPEED must be >= 0 m/s (the car drives along YAW_DEG)")
        size = CAR_SIZE if len(numbers) == 4 else (numbers[4], numbers[5], numbers[6])
        if min(size) <= 0:
            raise EditError(f"--edit {text}: LENGTH, WIDTH and HEIGHT must be > 0 m")
        return AddVehicle(x, y, math.radians(yaw), speed, size)
    if key == "light":
        connector, sep, state = value.rpartition(":")
        if not sep or not connector or state.lower() not in ("red", "green"):
            raise EditError(f"--edit {text}: expected light=CONNECTOR:red or light=CONNECTOR:green")
        return SetLight(connector, state.lower() == "red")
    if key == "command":
        if value.lower() not in COMMAND_NAMES:
            raise EditError(f"--edit {text}: the command must be one of {', '.join(COMMAND_NAMES)}")
        return SetCommand(COMMAND_NAMES[value.lower()])
    if key == "ego_speed":
        numbers = _numbers(value, "M_S[,ACCEL]", 1, 2, text)
        if not 0.0 <= numbers[0] <= 60.0:
            raise EditError(f"--edit {text}: the ego speed must be within 0..60 m/s")
        return SetEgoSpeed(numbers[0], numbers[1] if len(numbers) > 1 else None)
    if key == "ego_start":
        numbers = _numbers(value, "DX,DY[,DYAW_DEG]", 2, 3, text)
        return ShiftEgoStart(numbers[0], numbers[1], numbers[2] if len(numbers) > 2 else 0.0)
    raise EditError(f"--edit {text!r}: unknown edit {key!r}; use one of {EDIT_SYNTAX}")
