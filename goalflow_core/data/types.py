"""The scene data model: what the reader produces and everything downstream consumes.

Frames and units (NAVSIM conventions):
- global: the map's projected CRS (UTM), metres;
- ego: origin at the rear axle, x forward, y left, z up; heading counter-clockwise from +x, wrapped to (-pi, pi];
- each frame's annotations and LiDAR are in *that frame's* ego frame; helpers re-express them in the current one.
Timestamps are integer microseconds. Frames are nominally 2 Hz (0.5 s apart).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from goalflow_core.geometry import global_to_local, local_to_global, wrap_angle

if TYPE_CHECKING:
    from goalflow_core.data.map_types import MapSource

CAMERA_NAMES: tuple[str, ...] = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
NAVSIM_INTERVAL_S = 0.5
NAVSIM_INTERVAL_US = 500_000

AGENT_CLASSES: tuple[str, ...] = (
    "vehicle", "pedestrian", "bicycle", "traffic_cone", "barrier", "czone_sign", "generic_object",
)


class DrivingCommand(IntEnum):
    """Index into OpenScene's one-hot `driving_command` (left, forward, right, unknown)."""

    LEFT = 0
    STRAIGHT = 1
    RIGHT = 2
    UNKNOWN = 3

    @classmethod
    def from_one_hot(cls, one_hot: np.ndarray) -> DrivingCommand:
        one_hot = np.asarray(one_hot).reshape(-1)
        if one_hot.size != 4 or one_hot.max() <= 0:
            return cls.UNKNOWN
        return cls(int(np.argmax(one_hot)))

    def one_hot(self) -> np.ndarray:
        out = np.zeros(4, dtype=np.int64)
        out[int(self)] = 1
        return out


@dataclass(frozen=True)
class EgoState:
    """The ego at one frame.

    Attributes:
        pose_global: (3,) float64, (x, y, heading) of the rear axle in the global frame.
        velocity_ego: (2,) float64, (vx, vy) m/s in the ego frame.
        acceleration_ego: (2,) float64, (ax, ay) m/s^2 in the ego frame.
        driving_command: (4,) int64 one-hot (left, forward, right, unknown).
    """

    pose_global: np.ndarray
    velocity_ego: np.ndarray
    acceleration_ego: np.ndarray
    driving_command: np.ndarray

    @property
    def command(self) -> DrivingCommand:
        return DrivingCommand.from_one_hot(self.driving_command)

    @property
    def speed(self) -> float:
        return float(np.hypot(*self.velocity_ego[:2]))


@dataclass(frozen=True)
class Annotations:
    """Ground-truth agents of one frame.

    Attributes:
        boxes_ego: (N, 7) float64 [x, y, z, length, width, height, yaw] in the frame's own ego frame
            (yaw wrapped to (-pi, pi]; OpenScene stores it unwrapped).
        names: (N,) str class names (see AGENT_CLASSES).
        velocities_ego: (N, 3) float64 m/s in the frame's ego frame.
        track_tokens: N stable track ids (link boxes over time).
        instance_tokens: N instance ids.
    """

    boxes_ego: np.ndarray
    names: np.ndarray
    velocities_ego: np.ndarray
    track_tokens: list[str]
    instance_tokens: list[str]

    def __post_init__(self) -> None:
        n = len(self.boxes_ego)
        if not (len(self.names) == len(self.velocities_ego) == len(self.track_tokens) == n):
            raise ValueError("Annotations fields must have equal length")

    def __len__(self) -> int:
        return len(self.boxes_ego)

    @staticmethod
    def empty() -> Annotations:
        return Annotations(np.zeros((0, 7)), np.zeros((0,), dtype=object), np.zeros((0, 3)), [], [])

    def subset(self, mask: np.ndarray) -> Annotations:
        idx = np.flatnonzero(mask)
        return Annotations(
            self.boxes_ego[idx], self.names[idx], self.velocities_ego[idx],
            [self.track_tokens[i] for i in idx], [self.instance_tokens[i] for i in idx],
        )


@dataclass
class Camera:
    """One camera of one frame. The image is loaded lazily.

    Attributes:
        name: one of CAMERA_NAMES.
        image_path: absolute path of the JPEG, or None if the frame has no sensor blob for it.
        intrinsics: (3, 3) float64 pinhole K.
        ego_from_camera_rotation: (3, 3) float64; p_ego = R @ p_cam + t (OpenScene's `sensor2lidar_rotation`;
            the merged LiDAR frame is the ego frame). Camera axes are OpenCV's: x right, y down, z forward.
        ego_from_camera_translation: (3,) float64 metres.
        distortion: (5,) float64 (k1, k2, p1, p2, k3), OpenCV order. NAVSIM ignores it when projecting.
        image_bytes: the encoded image held in memory instead of a file (a what-if edit's re-rendered frame,
            `goalflow_core.edits`); None: read `image_path`.
    """

    name: str
    image_path: Path | None
    intrinsics: np.ndarray
    ego_from_camera_rotation: np.ndarray
    ego_from_camera_translation: np.ndarray
    distortion: np.ndarray
    image_bytes: bytes | None = None

    @property
    def has_image(self) -> bool:
        return self.image_bytes is not None or self.image_path is not None

    def load_jpeg_bytes(self) -> bytes:
        """The encoded file as stored (log this, never re-encode)."""
        from goalflow_core.data.sensors import read_jpeg_bytes

        if self.image_bytes is not None:
            return self.image_bytes
        return read_jpeg_bytes(self.image_path, self.name)

    def load_image(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        from goalflow_core.data.sensors import decode_jpeg_rgb, read_image_rgb

        if self.image_bytes is not None:
            return decode_jpeg_rgb(self.image_bytes, f"{self.name} (edited, in memory)")
        return read_image_rgb(self.image_path, self.name)


@dataclass
class Lidar:
    """The merged LiDAR cloud of one frame, loaded lazily.

    Attributes:
        path: absolute path of the binary PCD, or None.
        ego_from_lidar: (4, 4) float64 (identity for MergedPointCloud).
        points: (N, 6) float32 ego-frame points held in memory instead of a file (a what-if edit's cloud,
            `goalflow_core.edits`); None: read `path`.
    """

    path: Path | None
    ego_from_lidar: np.ndarray
    points: np.ndarray | None = None

    @property
    def has_points(self) -> bool:
        return self.points is not None or self.path is not None

    def load(self) -> np.ndarray:
        """(N, 6) float32 [x, y, z, intensity, ring, lidar_id] in the ego frame."""
        from goalflow_core.data.sensors import read_lidar_points

        if self.points is not None:
            return np.array(self.points, dtype=np.float32, copy=True)
        return read_lidar_points(self.path, self.ego_from_lidar)


@dataclass
class Frame:
    """One 2 Hz frame of a log.

    Attributes:
        token: 16-hex frame token (the scene token when this frame is a scene's current frame).
        timestamp_us: int, Unix microseconds.
        ego: the ego state (pose global, dynamics in the ego frame).
        roadblock_ids: route roadblock ids (GPKG fids, strings); may be empty.
        traffic_lights: (lane_connector_id, is_red) pairs.
        annotations: agents in this frame's ego frame.
        cameras: CAMERA_NAMES -> Camera (all 8 in a valid OpenScene frame).
        lidar: the merged cloud, or None.
    """

    token: str
    timestamp_us: int
    ego: EgoState
    roadblock_ids: list[str]
    traffic_lights: list[tuple[str, bool]]
    annotations: Annotations
    cameras: dict[str, Camera]
    lidar: Lidar | None


@dataclass(frozen=True)
class SceneMetadata:
    """Where a scene comes from.

    Attributes:
        token: the scene token = the current frame's token.
        log_name: the log pickle's stem.
        scene_token: the nuPlan scene (a <=20 s snippet); not unique per NAVSIM scene.
        map_location: e.g. "us-nv-las-vegas-strip".
        split: the split folder name.
        num_history_frames: frames up to and including the current one (NAVSIM's 4).
        num_future_frames: frames after the current one (10 for navtest, 12 for navtrain).
        time_gaps: (frame index, delta_us) for every consecutive pair whose delta is not 0.5 s (dropped frames).
    """

    token: str
    log_name: str
    scene_token: str
    map_location: str
    split: str
    num_history_frames: int
    num_future_frames: int
    time_gaps: tuple[tuple[int, int], ...] = ()


@dataclass
class Scene:
    """A NAVSIM scene: history + current + future frames, and the map around it.

    Attributes:
        metadata: see SceneMetadata.
        frames: num_history_frames + num_future_frames frames in time order.
        map: the city map, or None when no map is available (then `map_missing_reason` says why).
    """

    metadata: SceneMetadata
    frames: list[Frame]
    map: MapSource | None = None
    map_missing_reason: str | None = None

    @property
    def current_index(self) -> int:
        return self.metadata.num_history_frames - 1

    @property
    def current_frame(self) -> Frame:
        return self.frames[self.current_index]

    @property
    def token(self) -> str:
        return self.metadata.token

    @property
    def has_map(self) -> bool:
        return self.map is not None

    def future_trajectory(self, num_poses: int | None = None) -> np.ndarray:
        """(n, 3) float64 (x, y, heading) of frames cur+1..cur+n in the current ego frame, 0.5 s apart."""
        n = self.metadata.num_future_frames if num_poses is None else num_poses
        frames = self.frames[self.current_index + 1 : self.current_index + 1 + n]
        if len(frames) < n:
            raise ValueError(f"scene {self.token} has {len(frames)} future frames, {n} requested")
        return self._relative_poses(frames)

    def history_trajectory(self) -> np.ndarray:
        """(num_history_frames, 3) float64 poses of frames 0..cur in the current ego frame; the last row is 0."""
        return self._relative_poses(self.frames[: self.current_index + 1])

    def _relative_poses(self, frames: list[Frame]) -> np.ndarray:
        if not frames:
            return np.zeros((0, 3))
        poses = np.stack([f.ego.pose_global for f in frames])
        return global_to_local(poses, self.current_frame.ego.pose_global)

    def boxes_in_current_frame(self, frame_index: int) -> Annotations:
        """The annotations of frame `frame_index`, boxes and velocities re-expressed in the current ego frame."""
        frame = self.frames[frame_index]
        ann = frame.annotations
        if frame_index == self.current_index or len(ann) == 0:
            return ann
        origin = frame.ego.pose_global
        current = self.current_frame.ego.pose_global
        poses = np.concatenate([ann.boxes_ego[:, :2], ann.boxes_ego[:, 6:7]], axis=1)
        poses_cur = global_to_local(local_to_global(poses, origin), current)
        boxes = ann.boxes_ego.copy()
        boxes[:, 0:2] = poses_cur[:, 0:2]
        boxes[:, 6] = poses_cur[:, 2]
        dyaw = float(wrap_angle(origin[2] - current[2]))
        c, s = np.cos(dyaw), np.sin(dyaw)
        vel = ann.velocities_ego.copy()
        vel[:, 0] = c * ann.velocities_ego[:, 0] - s * ann.velocities_ego[:, 1]
        vel[:, 1] = s * ann.velocities_ego[:, 0] + c * ann.velocities_ego[:, 1]
        return Annotations(boxes, ann.names, vel, ann.track_tokens, ann.instance_tokens)
