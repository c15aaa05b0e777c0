"""Pure SE(2)/SE(3) helpers shared by every floor. No I/O.

Conventions (NAVSIM): global frame = the map's projected (UTM) CRS in metres; ego frame = origin at the rear axle,
x forward, y left, z up; heading counter-clockwise from +x in radians, wrapped to (-pi, pi].
Poses are (..., 3) arrays of (x, y, heading).
"""

from __future__ import annotations

import numpy as np

# Chrysler Pacifica, nuPlan's ego (vehicle_parameters.py get_pacifica_parameters).
EGO_WIDTH = 2.297
EGO_FRONT_LENGTH = 4.049  # rear axle -> front bumper
EGO_REAR_LENGTH = 1.127  # rear axle -> rear bumper
EGO_LENGTH = EGO_FRONT_LENGTH + EGO_REAR_LENGTH  # 5.176
EGO_HEIGHT = 1.777
EGO_WHEEL_BASE = 3.089
EGO_REAR_AXLE_TO_CENTER = EGO_LENGTH / 2 - EGO_REAR_LENGTH  # 1.461


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped <= -np.pi, wrapped + 2 * np.pi, wrapped)


def yaw_from_quaternion(q_wxyz: np.ndarray) -> float:
    """Yaw of a [w, x, y, z] quaternion (pyquaternion's yaw_pitch_roll[0])."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def quaternion_from_yaw(yaw: float) -> np.ndarray:
    """[w, x, y, z] quaternion of a rotation by `yaw` about +z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], dtype=np.float64)


def rotation_matrix_from_quaternion(q_wxyz: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of a unit [w, x, y, z] quaternion."""
    w, x, y, z = (float(v) for v in np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def global_to_local(poses_global: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """Express global poses (..., 3) in the frame of `origin_global` (3,). NAVSIM's convert_absolute_to_relative."""
    poses_global = np.asarray(poses_global, dtype=np.float64)
    ox, oy, oh = (float(v) for v in origin_global)
    c, s = np.cos(oh), np.sin(oh)
    dx = poses_global[..., 0] - ox
    dy = poses_global[..., 1] - oy
    out = np.empty_like(poses_global)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    out[..., 2] = wrap_angle(poses_global[..., 2] - oh)
    return out


def local_to_global(poses_local: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """Inverse of `global_to_local`: poses (..., 3) in the frame of `origin_global` (3,) -> global."""
    poses_local = np.asarray(poses_local, dtype=np.float64)
    ox, oy, oh = (float(v) for v in origin_global)
    c, s = np.cos(oh), np.sin(oh)
    out = np.empty_like(poses_local)
    out[..., 0] = c * poses_local[..., 0] - s * poses_local[..., 1] + ox
    out[..., 1] = s * poses_local[..., 0] + c * poses_local[..., 1] + oy
    out[..., 2] = wrap_angle(poses_local[..., 2] + oh)
    return out


def boxes_global_to_local(boxes: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """(N, 7) boxes [x, y, z, l, w, h, yaw] with global centre and yaw -> the frame of `origin_global` (3,)."""
    out = np.array(boxes, dtype=np.float64, copy=True).reshape(-1, 7)
    if len(out):
        pose = global_to_local(out[:, [0, 1, 6]], origin_global)
        out[:, 0], out[:, 1], out[:, 6] = pose[:, 0], pose[:, 1], pose[:, 2]
    return out


def boxes_local_to_global(boxes: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """Inverse of `boxes_global_to_local`: (N, 7) boxes in the frame of `origin_global` (3,) -> global."""
    out = np.array(boxes, dtype=np.float64, copy=True).reshape(-1, 7)
    if len(out):
        pose = local_to_global(out[:, [0, 1, 6]], origin_global)
        out[:, 0], out[:, 1], out[:, 6] = pose[:, 0], pose[:, 1], pose[:, 2]
    return out


def points_global_to_local(points_xy: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """(..., 2) global points -> the frame of `origin_global` (3,)."""
    pts = np.asarray(points_xy, dtype=np.float64)
    ox, oy, oh = (float(v) for v in origin_global)
    c, s = np.cos(oh), np.sin(oh)
    dx, dy = pts[..., 0] - ox, pts[..., 1] - oy
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def box_corners_2d(boxes: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) of boxes (N, >=7) [x, y, z, length, width, height, yaw], order FL, RL, RR, FR."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, boxes.shape[-1])
    half_l, half_w = boxes[:, 3] / 2, boxes[:, 4] / 2
    local = np.stack(
        [np.stack([half_l, half_w], -1), np.stack([-half_l, half_w], -1),
         np.stack([-half_l, -half_w], -1), np.stack([half_l, -half_w], -1)],
        axis=1,
    )  # (N, 4, 2)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], axis=1)  # (N, 2, 2)
    return np.einsum("nij,nkj->nki", rot, local) + boxes[:, None, :2]


def ego_corners(poses: np.ndarray) -> np.ndarray:
    """Ego footprint corners (..., 4, 2) FL, RL, RR, FR for rear-axle poses (..., 3) (PDM's ego polygon)."""
    poses = np.asarray(poses, dtype=np.float64)
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    cx = poses[..., 0] + EGO_REAR_AXLE_TO_CENTER * c
    cy = poses[..., 1] + EGO_REAR_AXLE_TO_CENTER * s
    hl, hw = EGO_LENGTH / 2, EGO_WIDTH / 2
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)  # FL, RL, RR, FR
    lx, ly = signs[:, 0] * hl, signs[:, 1] * hw  # (4,)
    x = cx[..., None] + c[..., None] * lx - s[..., None] * ly
    y = cy[..., None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([x, y], axis=-1)
