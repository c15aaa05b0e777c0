"""LiDAR edits of a logged cloud (a real log, where nothing can be re-rendered): the points inside a removed or moved
box are taken out, and a moved or added box gets the points the demo world's ray caster makes on its surface, with the
logged points it hides taken out as well. Cameras cannot be edited this way: `LoggedSensorEditor` says so.

What is behind a removed agent was never measured, so it stays empty: the cloud shows a shadow where the box was.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from goalflow_core.data.types import Scene
from goalflow_core.edits.apply import CurrentFrameChange, SensorEdit
from goalflow_core.geometry import box_corners_2d, boxes_global_to_local, global_to_local
from goalflow_core.world.layouts import Prism
from goalflow_core.world.lidar import cast_lidar, clip_rays_2d
from goalflow_core.world.rig import LidarConfig
from goalflow_core.world.scene import FrameGeometry, pack_prisms

CUT_MARGIN_M = 0.15  # points this close outside a removed box go with it (annotation boxes are tight)
GROUND_KEEP_M = 0.1  # points lower than this above a removed box's bottom are kept (the road under it)
# A denser spinning LiDAR than the demo world's, for boxes cast into a logged (merged, five-sensor) cloud.
LOGGED_CLOUD_LIDAR = LidarConfig(beams=64, azimuth_steps=2048)
CAMERAS_NOT_EDITED = "cameras not edited"


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = CUT_MARGIN_M,
                    ground_keep: float = GROUND_KEEP_M) -> np.ndarray:
    """(N,) bool: which points lie inside any (B, 7) ego-frame box grown by `margin` (not below its bottom +
    `ground_keep`)."""
    inside = np.zeros(len(points), dtype=bool)
    xyz = np.asarray(points[:, :3], dtype=np.float64)
    for x, y, z, length, width, height, yaw in boxes:
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = xyz[:, 0] - x, xyz[:, 1] - y
        along, across = c * dx + s * dy, -s * dx + c * dy
        inside |= ((np.abs(along) <= length / 2 + margin) & (np.abs(across) <= width / 2 + margin)
                   & (xyz[:, 2] >= z - height / 2 + ground_keep) & (xyz[:, 2] <= z + height / 2 + margin))
    return inside


def box_geometry(boxes: np.ndarray) -> FrameGeometry:
    """The ego-frame boxes as solid prisms (vehicle bodies), nothing else: what `cast_lidar` casts into a cloud."""
    corners = box_corners_2d(boxes) if len(boxes) else np.zeros((0, 4, 2))  # FL, RL, RR, FR: counter-clockwise
    prisms = [Prism(ring, float(b[2] - b[5] / 2), float(b[2] + b[5] / 2), (128, 128, 128), "vehicle_body")
              for ring, b in zip(corners, boxes, strict=True)]
    return FrameGeometry(pack_prisms(prisms), [], [], [], [], np.array([0.0, 0.0, 1.0]))


def hidden_by_boxes(points: np.ndarray, boxes: np.ndarray, sensor_origin: np.ndarray) -> np.ndarray:
    """(N,) bool: which points the (B, 7) ego-frame boxes hide from a sensor at `sensor_origin` (3,): the ray to the
    point passes through a box before it reaches the point."""
    hidden = np.zeros(len(points), dtype=bool)
    if not len(points) or not len(boxes):
        return hidden
    xyz = np.asarray(points[:, :3], dtype=np.float64) - sensor_origin
    horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
    ok = horizontal > 1e-6
    directions = np.zeros((len(xyz), 2))
    directions[ok] = xyz[ok, :2] / horizontal[ok, None]
    slope = np.where(ok, xyz[:, 2] / np.maximum(horizontal, 1e-6), 0.0)
    corners = box_corners_2d(boxes) - sensor_origin[:2]
    for ring, box in zip(corners, boxes, strict=True):
        t_in, t_out = clip_rays_2d(np.broadcast_to(ring, (len(xyz), 4, 2)), np.zeros(2), directions)
        enter = np.maximum(t_in, 0.0)
        z_bottom, z_top = box[2] - box[5] / 2 - sensor_origin[2], box[2] + box[5] / 2 - sensor_origin[2]
        z_enter, z_leave = slope * enter, slope * np.minimum(t_out, horizontal)
        crosses_height = (np.maximum(z_enter, z_leave) >= z_bottom) & (np.minimum(z_enter, z_leave) <= z_top)
        hidden |= ok & (t_out > enter) & (enter < horizontal - 0.05) & crosses_height
    return hidden


def edit_logged_cloud(points: np.ndarray, logged_pose: np.ndarray, change: CurrentFrameChange,
                      lidar: LidarConfig = LOGGED_CLOUD_LIDAR, seed: int = 0) -> np.ndarray:
    """(M, 6) float32 cloud of the edited current frame, from the logged (N, 6) one in the logged ego frame.

    A moved ego start moves the cloud rigidly into the new ego frame (an approximation: the occlusions stay those
    of the logged pose). The points of removed boxes and of the logged boxes of moved agents go; placed boxes are
    cast with `lidar` (the demo world's caster, no ground) and hide the logged points behind them.
    """
    out = np.array(points, dtype=np.float32, copy=True)
    pose = change.ego_pose_global
    if change.ego_moved:
        rel = global_to_local(np.array([logged_pose]), pose)[0]  # the logged ego in the new ego frame
        c, s = np.cos(rel[2]), np.sin(rel[2])
        xy = out[:, :2].astype(np.float64)
        out[:, 0] = (c * xy[:, 0] - s * xy[:, 1] + rel[0]).astype(np.float32)
        out[:, 1] = (s * xy[:, 0] + c * xy[:, 1] + rel[1]).astype(np.float32)
    cut = boxes_global_to_local(np.array([*change.removed.values(), *change.moved_from.values()]), pose)
    if len(cut):
        out = out[~points_in_boxes(out, cut)]
    placed = boxes_global_to_local(np.array(list(change.placed.values())), pose)
    if len(placed):
        origin = np.asarray(lidar.origin, dtype=np.float64)
        out = out[~hidden_by_boxes(out, placed, origin)]
        cast = cast_lidar(box_geometry(placed), lidar, np.random.default_rng(seed), ground=False)
        out = np.concatenate([out, cast.astype(np.float32)])
    return out


@dataclass
class LoggedSensorEditor:
    """The sensor editor of a real log: the LiDAR is edited (`edit_logged_cloud`), the cameras are not."""

    lidar: LidarConfig = field(default_factory=lambda: LOGGED_CLOUD_LIDAR)

    def only_cameras(self, names: tuple[str, ...]) -> LoggedSensorEditor:
        return self  # it draws no camera

    def edit_sensors(self, scene: Scene, change: CurrentFrameChange) -> SensorEdit:
        frame = scene.current_frame
        if not change.changes_sensors:  # a light edit: the LiDAR does not see a lamp's colour, a camera does
            return SensorEdit(None, None, f"{CAMERAS_NOT_EDITED} (they show each traffic light as logged)")
        if frame.lidar is None or not frame.lidar.has_points:
            return SensorEdit(None, None, f"{CAMERAS_NOT_EDITED}; no LiDAR in the log to edit")
        points = edit_logged_cloud(frame.lidar.load(), change.logged_ego_pose_global, change, self.lidar)
        lidar = replace(frame.lidar, points=points, ego_from_lidar=np.eye(4))
        return SensorEdit(None, lidar, f"{CAMERAS_NOT_EDITED} (a logged camera cannot be re-rendered); LiDAR edited: "
                                       "points of removed boxes taken out, moved and added boxes cast")
