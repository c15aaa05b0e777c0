"""Tiny real-format scenes for the feature/target tests: Scene dataclasses pointing at JPEGs and a binary PCD."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from goalflow_core.data.types import (
    CAMERA_NAMES,
    Annotations,
    Camera,
    EgoState,
    Frame,
    Lidar,
    Scene,
    SceneMetadata,
)
from goalflow_core.geometry import local_to_global


def ego_state(pose_global: np.ndarray, command: int = 1, velocity=(0.0, 0.0), acceleration=(0.0, 0.0)) -> EgoState:
    one_hot = np.zeros(4, dtype=np.int64)
    one_hot[command] = 1
    return EgoState(
        pose_global=np.asarray(pose_global, dtype=np.float64),
        velocity_ego=np.asarray(velocity, dtype=np.float64),
        acceleration_ego=np.asarray(acceleration, dtype=np.float64),
        driving_command=one_hot,
    )


def annotations(boxes: list[tuple[str, tuple[float, ...]]]) -> Annotations:
    """boxes: (name, (x, y, z, length, width, height, yaw)) in the frame's ego frame."""
    if not boxes:
        return Annotations.empty()
    names = np.array([name for name, _ in boxes], dtype=object)
    arr = np.array([box for _, box in boxes], dtype=np.float64)
    tokens = [f"track{i}" for i in range(len(boxes))]
    return Annotations(arr, names, np.zeros((len(boxes), 3)), tokens, [f"inst{i}" for i in range(len(boxes))])


def write_constant_jpeg(path: Path, rgb: tuple[int, int, int], width: int, height: int) -> Path:
    image = np.empty((height, width, 3), dtype=np.uint8)
    image[:] = rgb
    # cv2 writes BGR; the camera loader returns RGB.
    if not cv2.imwrite(str(path), image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100]):
        raise RuntimeError(f"could not write {path}")
    return path


def cameras(folder: Path | None, colours: dict[str, tuple[int, int, int]], width: int, height: int) -> dict:
    out = {}
    for name in CAMERA_NAMES:
        path = None
        if folder is not None and name in colours:
            path = write_constant_jpeg(folder / f"{name}.jpg", colours[name], width, height)
        out[name] = Camera(
            name=name, image_path=path, intrinsics=np.eye(3), ego_from_camera_rotation=np.eye(3),
            ego_from_camera_translation=np.zeros(3), distortion=np.zeros(5),
        )
    return out


def straight_scene(
    current_pose: tuple[float, float, float] = (100.0, 200.0, 0.3),
    step_m: float = 2.0,
    num_history: int = 4,
    num_future: int = 11,
    current_annotations: Annotations | None = None,
    current_cameras: dict | None = None,
    current_lidar: Lidar | None = None,
    command: int = 1,
    velocity: tuple[float, float] = (0.0, 0.0),
    acceleration: tuple[float, float] = (0.0, 0.0),
) -> Scene:
    """A scene whose ego drives straight along its heading, `step_m` per 0.5 s frame; every other frame carries a
    decoy vehicle so tests notice if a non-current frame leaks in."""
    origin = np.asarray(current_pose, dtype=np.float64)
    decoy = annotations([("vehicle", (3.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0))])
    frames = []
    for k in range(-num_history + 1, num_future + 1):
        pose = local_to_global(np.array([k * step_m, 0.0, 0.0]), origin)
        is_current = k == 0
        frames.append(
            Frame(
                token=f"{k + num_history:016x}",
                timestamp_us=1_000_000 + (k + num_history) * 500_000,
                ego=ego_state(pose, command, velocity, acceleration) if is_current else ego_state(pose),
                roadblock_ids=[],
                traffic_lights=[],
                annotations=(current_annotations or Annotations.empty()) if is_current else decoy,
                cameras=(current_cameras or {}) if is_current else {},
                lidar=current_lidar if is_current else None,
            )
        )
    metadata = SceneMetadata(
        token=frames[num_history - 1].token, log_name="log", scene_token="s", map_location="us-nv-las-vegas-strip",
        split="mini", num_history_frames=num_history, num_future_frames=num_future,
    )
    return Scene(metadata=metadata, frames=frames)
