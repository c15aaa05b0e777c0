"""Sensor blob readers (lazy: called by Camera.load_* and Lidar.load in data/types.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from goalflow_core.data.pcd import read_pcd_points
from goalflow_core.errors import CorruptLogError, MissingFileError


def read_jpeg_bytes(path: Path | None, cam_name: str) -> bytes:
    """The encoded JPEG of camera `cam_name` as stored; MissingFileError when the frame has none or it is absent."""
    if path is None:
        raise MissingFileError(f"camera {cam_name} has no image in this frame (no data_path in the log)")
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError as exc:
        raise MissingFileError(
            f"image of {cam_name} not found: {path}; check this split's sensor_blobs folder"
        ) from exc
    except OSError as exc:  # a folder in its place, no permission, an I/O error
        raise CorruptLogError(f"image of {cam_name} at {path} could not be read ({exc.strerror or exc})") from exc
    if not data:
        raise CorruptLogError(f"image of {cam_name} at {path} is empty (0 bytes); restore it from the sensor blobs")
    return data


def decode_jpeg_rgb(data: bytes, source: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of encoded image bytes (cv2 decodes BGR, hence the swap).

    Like NAVSIM's PIL loader, any format cv2 can decode is accepted (a PNG stored as .jpg decodes fine).
    """
    if not data:  # cv2 asserts on an empty buffer instead of returning None
        raise CorruptLogError(f"image {source} is empty (0 bytes); restore it from the sensor blobs")
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error:
        image = None
    if image is None:
        raise CorruptLogError(f"image {source} could not be decoded; the JPEG is corrupt or truncated")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_image_rgb(path: Path | None, cam_name: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB image of camera `cam_name` at `path` (NAVSIM loads RGB via PIL; cv2 gives BGR)."""
    return decode_jpeg_rgb(read_jpeg_bytes(path, cam_name), str(path))


def transform_points(points: np.ndarray, target_from_source: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to the xyz columns of (N, >=3) points; other columns are kept. Returns float32."""
    out = np.array(points, dtype=np.float32, copy=True)
    transform = np.asarray(target_from_source, dtype=np.float64)
    if np.allclose(transform, np.eye(4)):
        return out
    xyz = out[:, :3].astype(np.float64) @ transform[:3, :3].T + transform[:3, 3]
    out[:, :3] = xyz.astype(np.float32)
    return out


def read_lidar_points(path: Path | None, ego_from_lidar: np.ndarray) -> np.ndarray:
    """(N, 6) float32 [x, y, z, intensity, ring, lidar_id] in the ego frame from a MergedPointCloud PCD."""
    if path is None:
        raise MissingFileError("this frame has no LiDAR (lidar_path is None in the log)")
    return transform_points(read_pcd_points(Path(path)), ego_from_lidar)
