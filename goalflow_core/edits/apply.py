"""Apply `SceneEdits` to a loaded scene: the annotations of every frame, the lights, the ego status, and (through a
`SensorEditor`) the current frame's sensors. The model reads only the current frame's cameras, LiDAR and ego status
(`model.features`), so that is the frame whose sensors are edited; the metrics read the edited annotations of every
frame (the observation), the edited lights (PDM-Closed's red lights, v2.2's TLC) and the edited ego state.

Agent edits are worked in the global frame and written back into each frame's own ego frame; rows no edit touched
keep their logged values bit for bit, and an empty edit list returns the scene itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from goalflow_core.data.types import Annotations, Camera, EgoState, Frame, Lidar, Scene
from goalflow_core.edits.types import (
    AddVehicle,
    EditError,
    MoveAgent,
    RemoveAgent,
    SceneEdits,
    SetCommand,
    SetEgoSpeed,
    SetLight,
    ShiftAgent,
    ShiftEgoStart,
)
from goalflow_core.geometry import (
    boxes_global_to_local,
    boxes_local_to_global,
    global_to_local,
    local_to_global,
    wrap_angle,
)


@dataclass(frozen=True)
class CurrentFrameChange:
    """What the edits change in the current frame, for whoever re-makes its sensors (global frame).

    Attributes:
        ego_pose_global: (3,) the edited ego pose (x, y, heading); `ego_moved` says whether it differs from the log.
        logged_ego_pose_global: (3,) the logged one (the frame the logged sensors are in).
        removed: track -> (7,) logged global box [x, y, z, l, w, h, yaw] of each agent taken out of the frame.
        placed: track -> (7,) edited global box of each moved, shifted or added agent in the frame.
        moved_from: track -> (7,) logged global box of each placed agent the log had in the frame.
        names: track -> class name of each placed agent.
        removed_tracks: every track removed from the scene (some may be absent from the current frame).
        lights_changed: a light edit changes what a camera of a real road would see (the lamp's colour).
    """

    ego_pose_global: np.ndarray
    logged_ego_pose_global: np.ndarray
    ego_moved: bool = False
    removed: dict[str, np.ndarray] = field(default_factory=dict)
    placed: dict[str, np.ndarray] = field(default_factory=dict)
    moved_from: dict[str, np.ndarray] = field(default_factory=dict)
    names: dict[str, str] = field(default_factory=dict)
    removed_tracks: frozenset[str] = frozenset()
    lights_changed: bool = False

    @property
    def changes_sensors(self) -> bool:
        return self.ego_moved or bool(self.removed or self.placed or self.removed_tracks)


@dataclass(frozen=True)
class SensorEdit:
    """The current frame's sensors after an edit.

    Attributes:
        cameras: camera name -> Camera (re-rendered images in memory), or None: the logged cameras, unedited.
        lidar: the edited cloud, or None: the logged one.
        note: one line saying how they were made ("re-rendered by the demo world", "cameras not edited", ...).
    """

    cameras: dict[str, Camera] | None
    lidar: Lidar | None
    note: str

    @property
    def cameras_edited(self) -> bool:
        return self.cameras is not None


class SensorEditor(Protocol):
    """Re-makes the current frame's sensors for an edited scene (the demo world's renderer, or LiDAR surgery)."""

    def edit_sensors(self, scene: Scene, change: CurrentFrameChange) -> SensorEdit: ...

    def only_cameras(self, names: tuple[str, ...]) -> SensorEditor:
        """This editor drawing only the cameras `names` (the others keep their logged images)."""
        ...


@dataclass(frozen=True)
class EditedScene:
    """A scene with edits applied.

    Attributes:
        scene: the edited scene (the same object as `original` when there are no edits).
        original: the scene as loaded.
        edits: what was applied.
        change: what changed in the current frame (global frame).
        sensors: how the current frame's sensors were made; None when no edit touches them (the logged ones).
    """

    scene: Scene
    original: Scene
    edits: SceneEdits
    change: CurrentFrameChange
    sensors: SensorEdit | None = None

    @property
    def cameras_edited(self) -> bool:
        """Whether the camera images show the edited scene: False where an edit changes what they would see but
        they could not be drawn again (a real log): say "cameras not edited" there. True when no edit changes
        what a camera sees (a light, the command, the ego's speed), as the logged images then stand."""
        return self.sensors is None or self.sensors.cameras_edited

    @property
    def sensor_note(self) -> str:
        return "sensors as logged (no edit changes what they see)" if self.sensors is None else self.sensors.note

    def boxes_in_current_frame(self, boxes_global: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """track -> (7,) box in the edited scene's current ego frame (the frame its plan, LiDAR and map are drawn
        in; the logged one unless the ego start moved)."""
        tracks = list(boxes_global)
        local = boxes_global_to_local(np.array([boxes_global[t] for t in tracks]), self.change.ego_pose_global)
        return dict(zip(tracks, local, strict=True))


# ---------------------------------------------------------------------------------------------- agent tables
@dataclass
class _FrameAgents:
    """One frame's agents, global frame, while edits are applied. `touched` rows no longer hold logged values."""

    boxes: np.ndarray  # (N, 7) global [x, y, z, l, w, h, yaw]
    velocities: np.ndarray  # (N, 3) global m/s
    names: list[str]
    tracks: list[str]
    instances: list[str]
    touched: list[bool]
    removed_any: bool = False

    def index(self, track: str) -> int | None:
        try:
            return self.tracks.index(track)
        except ValueError:
            return None

    def drop(self, track: str) -> np.ndarray | None:
        i = self.index(track)
        if i is None:
            return None
        box = self.boxes[i].copy()
        keep = np.arange(len(self.tracks)) != i
        self.boxes, self.velocities = self.boxes[keep], self.velocities[keep]
        for name in ("names", "tracks", "instances", "touched"):
            values = getattr(self, name)
            setattr(self, name, [v for j, v in enumerate(values) if j != i])
        self.removed_any = True
        return box

    def add(self, box: np.ndarray, velocity: np.ndarray, name: str, track: str) -> None:
        self.boxes = np.concatenate([self.boxes, box[None]])
        self.velocities = np.concatenate([self.velocities, velocity[None]])
        self.names.append(name)
        self.tracks.append(track)
        self.instances.append(track)
        self.touched.append(True)


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _to_global(frame: Frame) -> _FrameAgents:
    ann = frame.annotations
    pose = frame.ego.pose_global
    boxes = boxes_local_to_global(ann.boxes_ego, pose)
    velocities = np.array(ann.velocities_ego, dtype=np.float64, copy=True).reshape(-1, 3)
    velocities[:, :2] = velocities[:, :2] @ _rotation(float(pose[2])).T
    return _FrameAgents(boxes, velocities, [str(n) for n in ann.names], list(ann.track_tokens),
                        list(ann.instance_tokens), [False] * len(boxes))


def _to_frame(agents: _FrameAgents, frame: Frame, pose: np.ndarray, pose_changed: bool) -> Annotations:
    """The edited agents in the ego frame of `pose`; untouched rows keep the logged values when the pose is the
    logged one."""
    ann = frame.annotations
    if not pose_changed and not agents.removed_any and not any(agents.touched):
        return ann
    boxes = boxes_global_to_local(agents.boxes, pose)
    velocities = agents.velocities.copy()
    velocities[:, :2] = velocities[:, :2] @ _rotation(-float(pose[2])).T
    if not pose_changed:
        logged = {t: i for i, t in enumerate(ann.track_tokens)}
        for row, (track, touched) in enumerate(zip(agents.tracks, agents.touched, strict=True)):
            if not touched and track in logged:
                boxes[row] = ann.boxes_ego[logged[track]]
                velocities[row] = ann.velocities_ego[logged[track]]
    names = np.array(agents.names, dtype=object) if ann.names.dtype == object else np.array(agents.names, dtype=str)
    return Annotations(boxes, names, velocities, list(agents.tracks), list(agents.instances))


def _frame_times(scene: Scene) -> np.ndarray:
    now = scene.current_frame.timestamp_us
    return np.array([(f.timestamp_us - now) * 1e-6 for f in scene.frames])


def _track_samples(frames: list[_FrameAgents], times: np.ndarray, track: str
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (K,), boxes (K, 7), velocities (K, 3)) of one track over the frames it is in."""
    rows = [(times[i], f.boxes[j], f.velocities[j]) for i, f in enumerate(frames)
            if (j := f.index(track)) is not None]
    return (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]).reshape(-1, 7),
            np.array([r[2] for r in rows]).reshape(-1, 3))


def track_pose_at(times: np.ndarray, boxes: np.ndarray, velocities: np.ndarray, t: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(box (7,), velocity (3,)) of a track at time `t`: linear between its samples (heading along the shorter
    arc), constant velocity past either end."""
    if t <= times[0] or t >= times[-1] or len(times) == 1:
        end = 0 if t <= times[0] else len(times) - 1
        box = boxes[end].copy()
        box[:2] += velocities[end, :2] * (t - times[end])
        return box, velocities[end].copy()
    k = int(np.searchsorted(times, t, side="right")) - 1
    w = (t - times[k]) / (times[k + 1] - times[k])
    box = boxes[k] + w * (boxes[k + 1] - boxes[k])
    box[6] = boxes[k, 6] + w * float(wrap_angle(boxes[k + 1, 6] - boxes[k, 6]))
    box[3:6] = boxes[k, 3:6]
    return box, velocities[k] + w * (velocities[k + 1] - velocities[k])


# ---------------------------------------------------------------------------------------------- checks
def known_tracks(scene: Scene) -> list[str]:
    """Every track token annotated in any frame of the scene, in order of first appearance."""
    seen: dict[str, None] = {}
    for frame in scene.frames:
        for track in frame.annotations.track_tokens:
            seen.setdefault(track, None)
    return list(seen)


def light_connectors(scene: Scene) -> list[str]:
    """Every lane connector with a traffic light in any frame of the scene."""
    seen: dict[str, None] = {}
    for frame in scene.frames:
        for connector, _ in frame.traffic_lights:
            seen.setdefault(str(connector), None)
    return list(seen)


def _examples(values: list[str]) -> str:
    if not values:
        return "it has none"
    shown = ", ".join(values[:5])
    return f"it has {len(values)}: {shown}{', ...' if len(values) > 5 else ''}"


def check_edits(scene: Scene, edits: SceneEdits) -> None:
    """EditError (exit 9) for the first edit that does not fit `scene`: an unknown track, a connector without a
    light, an agent edited after it was removed."""
    tracks = set(known_tracks(scene))
    removed: set[str] = set()
    connectors = light_connectors(scene)
    for edit in edits:
        if isinstance(edit, RemoveAgent | MoveAgent | ShiftAgent):
            if edit.track in removed:
                raise EditError(f"--edit {edit.text}: agent {edit.track} was removed by an earlier edit")
            if edit.track not in tracks:
                raise EditError(f"--edit {edit.text}: scene {scene.token} has no agent with track token "
                                f"{edit.track} ({_examples(known_tracks(scene))}); hover an agent in a recording of "
                                "the scene to read its track token")
            if isinstance(edit, RemoveAgent):
                removed.add(edit.track)
                tracks.discard(edit.track)
        elif isinstance(edit, AddVehicle):
            if edit.track in tracks:
                raise EditError(f"--edit {edit.text}: track {edit.track} is already in the scene; remove it first")
            tracks.add(edit.track)
            removed.discard(edit.track)
        elif isinstance(edit, SetLight) and edit.connector not in connectors:
            raise EditError(f"--edit {edit.text}: lane connector {edit.connector} has no traffic light in scene "
                            f"{scene.token} ({_examples(connectors)})")


# ---------------------------------------------------------------------------------------------- apply
def _apply_agent_edit(edit: RemoveAgent | MoveAgent | ShiftAgent | AddVehicle, frames: list[_FrameAgents],
                      times: np.ndarray, ego_pose: np.ndarray) -> None:
    if isinstance(edit, RemoveAgent):
        for f in frames:
            f.drop(edit.track)
    elif isinstance(edit, MoveAgent):
        t, boxes, _ = _track_samples(frames, times, edit.track)
        pivot = boxes[int(np.argmin(np.abs(t)))][:2]  # its current-frame centre (the nearest frame's if absent)
        rot = _rotation(math.radians(edit.dyaw_deg))
        shift = _rotation(float(ego_pose[2])) @ np.array([edit.dx, edit.dy])
        for f in frames:
            j = f.index(edit.track)
            if j is None:
                continue
            f.boxes[j, :2] = pivot + rot @ (f.boxes[j, :2] - pivot) + shift
            f.boxes[j, 6] = float(wrap_angle(f.boxes[j, 6] + math.radians(edit.dyaw_deg)))
            f.velocities[j, :2] = rot @ f.velocities[j, :2]
            f.touched[j] = True
    elif isinstance(edit, ShiftAgent):
        t, boxes, velocities = _track_samples(frames, times, edit.track)
        for i, f in enumerate(frames):
            j = f.index(edit.track)
            if j is None:
                continue
            f.boxes[j], f.velocities[j] = track_pose_at(t, boxes, velocities, float(times[i] + edit.seconds))
            f.touched[j] = True
    else:
        length, width, height = edit.size
        start = local_to_global(np.array([edit.x, edit.y, edit.yaw]), ego_pose)
        direction = np.array([math.cos(start[2]), math.sin(start[2])])
        for i, f in enumerate(frames):
            xy = start[:2] + edit.speed * float(times[i]) * direction
            box = np.array([xy[0], xy[1], height / 2, length, width, height, start[2]])
            f.add(box, np.array([*(edit.speed * direction), 0.0]), "vehicle", edit.track)


def _moved_pose(pose: np.ndarray, logged_current: np.ndarray, edited_current: np.ndarray) -> np.ndarray:
    """`pose` moved by the rigid motion that takes the logged current pose to the edited one."""
    return local_to_global(global_to_local(pose, logged_current), edited_current)


def _edited_ego(ego: EgoState, edits: SceneEdits) -> EgoState:
    for edit in edits:
        if isinstance(edit, SetCommand):
            ego = replace(ego, driving_command=edit.command.one_hot())
        elif isinstance(edit, SetEgoSpeed):
            velocity = np.array(ego.velocity_ego, dtype=np.float64, copy=True)
            norm = float(np.hypot(*velocity[:2]))
            velocity[:2] = velocity[:2] * (edit.speed / norm) if norm > 1e-6 else (edit.speed, 0.0)
            acceleration = np.array(ego.acceleration_ego, dtype=np.float64, copy=True)
            if edit.acceleration is not None:
                acceleration[0] = edit.acceleration
            ego = replace(ego, velocity_ego=velocity, acceleration_ego=acceleration)
    return ego


def _edited_lights(lights: list[tuple[str, bool]], edits: SceneEdits) -> list[tuple[str, bool]]:
    for edit in edits:
        if isinstance(edit, SetLight):
            lights = [(c, edit.red if str(c) == edit.connector else red) for c, red in lights]
    return lights


def apply_edits(scene: Scene, edits: SceneEdits, sensors: SensorEditor | None = None) -> EditedScene:
    """`scene` with `edits` applied (checked first: EditError, exit 9). `sensors` re-makes the current frame's
    sensors when an edit changes what they see; None keeps the logged ones (the result then says so)."""
    cur = scene.current_index
    logged_pose = scene.current_frame.ego.pose_global
    if not edits:
        pose = np.array(logged_pose, dtype=np.float64)
        return EditedScene(scene, scene, edits, CurrentFrameChange(pose, pose))
    check_edits(scene, edits)
    times = _frame_times(scene)
    agent_edits = [e for e in edits if isinstance(e, RemoveAgent | MoveAgent | ShiftAgent | AddVehicle)]
    frames = [_to_global(f) for f in scene.frames] if agent_edits else []
    logged_current = _to_global(scene.current_frame) if agent_edits else None
    for edit in agent_edits:
        _apply_agent_edit(edit, frames, times, logged_pose)

    edited_pose = np.array(logged_pose, dtype=np.float64)
    for edit in edits:
        if isinstance(edit, ShiftEgoStart):
            edited_pose = local_to_global(np.array([edit.dx, edit.dy, math.radians(edit.dyaw_deg)]), edited_pose)
    ego_moved = bool(np.any(edited_pose != logged_pose))

    new_frames = []
    for i, frame in enumerate(scene.frames):
        pose = frame.ego.pose_global
        if ego_moved and i <= cur:  # the ego's logged past moves with its start; its future stays logged
            pose = _moved_pose(pose, logged_pose, edited_pose)
        pose_changed = ego_moved and i <= cur
        ego = replace(frame.ego, pose_global=pose) if pose_changed else frame.ego
        if i == cur:
            ego = _edited_ego(ego, edits)
        annotations = frame.annotations
        if frames:
            annotations = _to_frame(frames[i], frame, pose, pose_changed)
        elif pose_changed:
            annotations = _to_frame(_to_global(frame), frame, pose, True)
        new_frames.append(replace(frame, ego=ego, annotations=annotations,
                                  traffic_lights=_edited_lights(frame.traffic_lights, edits)))

    change = _current_change(edits, frames[cur] if frames else None, logged_current, edited_pose, logged_pose,
                             ego_moved)
    change = replace(change, lights_changed=any(isinstance(e, SetLight) for e in edits))
    edited = replace(scene, frames=new_frames)
    sensor_edit = None
    if (change.changes_sensors or change.lights_changed) and sensors is not None:
        sensor_edit = sensors.edit_sensors(edited, change)
        current = replace(new_frames[cur], cameras=sensor_edit.cameras or new_frames[cur].cameras,
                          lidar=sensor_edit.lidar or new_frames[cur].lidar)
        edited = replace(edited, frames=[*new_frames[:cur], current, *new_frames[cur + 1:]])
    elif change.changes_sensors:
        sensor_edit = SensorEdit(None, None, "sensors not edited (no sensor editor): the model sees the logged "
                                             "cameras and LiDAR")
    return EditedScene(edited, scene, edits, change, sensor_edit)


def _current_change(edits: SceneEdits, current: _FrameAgents | None, logged: _FrameAgents | None,
                    edited_pose: np.ndarray, logged_pose: np.ndarray, ego_moved: bool) -> CurrentFrameChange:
    logged_pose = np.array(logged_pose, dtype=np.float64)
    gone: set[str] = set()
    for edit in edits:  # removed, unless added back later
        if isinstance(edit, RemoveAgent):
            gone.add(edit.track)
        elif isinstance(edit, AddVehicle):
            gone.discard(edit.track)
    removed_tracks = frozenset(gone)
    if current is None or logged is None:
        return CurrentFrameChange(edited_pose, logged_pose, ego_moved, removed_tracks=removed_tracks)
    logged_rows = {t: logged.boxes[i] for i, t in enumerate(logged.tracks)}
    removed = {t: logged_rows[t].copy() for t in removed_tracks if t in logged_rows}
    placed, moved_from, names = {}, {}, {}
    for j, track in enumerate(current.tracks):
        if current.touched[j]:
            placed[track] = current.boxes[j].copy()
            names[track] = current.names[j]
            if track in logged_rows:
                moved_from[track] = logged_rows[track].copy()
    return CurrentFrameChange(edited_pose, logged_pose, ego_moved, removed, placed, moved_from, names,
                              removed_tracks)
