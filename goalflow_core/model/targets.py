"""Training targets of GoalFlow's perception and planning heads (official FEAT:141-384, NAVSIM TransFuser's recipe).

- trajectory: the human future poses in the current ego frame (11 at 0.5 s); the goal point is pose 7 (4 s).
- BEV semantic map: (128, 256) int64 class ids over the forward half of the ±32 m LiDAR grid.
- agent boxes: the nearest 30 vehicles inside ±32 m, (x, y, heading, length, width) + a validity label.

BEV pixel mapping (reproduced from the official `_coords_to_pixel` and `np.rot90(mask)[::-1]`):
the code draws with OpenCV on a canvas of shape (W, H) = (256, 128) where a point (x, y) in metres becomes the cv2
point (x / 0.25 + 0, y / 0.25 + 128), truncated toward zero by `astype(np.int32)`; cv2 points are (column, row), so
on that canvas x runs along columns and y along rows. `np.rot90(canvas)[::-1]` equals `canvas.T`, so in the final
(128, 256) map:

    row = int(x / 0.25)          x forward: row 0 is at the rear axle (x in [0, 0.25) m), row 127 at x ~ 32 m;
    col = int(y / 0.25 + 128)    y left: larger column = further left; column 128 is y in [0, 0.25) m.

Row 0 is the top of the image, so drawn as an image the ego sits at the top edge, looking down, with its left on the
right of the image. Truncation toward zero makes x in (-0.25, 0) land on row 0 too (official quirk, kept).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np
from shapely.geometry import LineString, MultiLineString, MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Annotations, Scene
from goalflow_core.errors import GoalflowError
from goalflow_core.geometry import box_corners_2d
from goalflow_core.model.features import FeatureConfig

BEV_CLASS_NAMES: tuple[str, ...] = (
    "background", "road", "walkways", "centerline", "static_objects", "vehicles", "pedestrians",
)
BEV_BACKGROUND, BEV_ROAD, BEV_WALKWAYS, BEV_CENTERLINE, BEV_STATIC, BEV_VEHICLES, BEV_PEDESTRIANS = range(7)
# Annotation class names per box class (official TrackedObjectType sets, CFG:124-159); "bicycle" is never painted.
STATIC_OBJECT_NAMES: frozenset[str] = frozenset({"czone_sign", "barrier", "traffic_cone", "generic_object"})
VEHICLE_NAMES: frozenset[str] = frozenset({"vehicle"})
PEDESTRIAN_NAMES: frozenset[str] = frozenset({"pedestrian"})
CENTERLINE_THICKNESS_PX = 2
AGENT_STATE_SIZE = 5  # x, y, heading, length, width (BoundingBox2DIndex)


@dataclass(frozen=True)
class TargetBundle:
    """The training targets of one scene, all in the current ego frame (rear axle, x forward, y left).

    Attributes:
        trajectory: (P, 3) float32 (x, y, heading) of the human future poses 0.5..P*0.5 s, or None when the scene
            has fewer than P future frames (test splits).
        goal_pose_index: index into `trajectory` of the goal point (7 = 4 s).
        bev_semantic_map: (128, 256) int64 class ids (see BEV_CLASS_NAMES); row = x bin, column = y bin
            (module docstring).
        agent_states: (A, 5) float32 (x, y, heading, length, width) of the nearest vehicles, zero-padded; A = 30.
        agent_labels: (A,) bool, True for the rows that hold a real vehicle (a prefix).
        has_map: whether the BEV map had map layers (False: only boxes were painted).
    """

    trajectory: np.ndarray | None
    goal_pose_index: int
    bev_semantic_map: np.ndarray
    agent_states: np.ndarray
    agent_labels: np.ndarray
    has_map: bool

    @property
    def goal(self) -> np.ndarray | None:
        """(3,) float32 the human pose at the goal index (4 s), or None."""
        if self.trajectory is None or len(self.trajectory) <= self.goal_pose_index:
            return None
        return self.trajectory[self.goal_pose_index]


def future_poses(scene: Scene, num_poses: int) -> np.ndarray:
    """(num_poses, 3) float32 (x, y, heading) of frames cur+1..cur+num_poses in the current ego frame, 0.5 s apart.

    Raises GoalflowError when the scene has fewer future frames (e.g. a test split).
    """
    try:
        return scene.future_trajectory(num_poses).astype(np.float32)
    except ValueError as exc:
        raise GoalflowError(
            f"scene {scene.token}: {exc}; use a split with future frames (navtrain/navtest/mini) or fewer poses"
        ) from exc


def coords_to_pixel(coords: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    """Official `_coords_to_pixel`: (..., 2) ego (x, y) metres -> (..., 2) int32 cv2 points on the (W, H) canvas.

    point = trunc((x, y) / pixel_size + (0, W / 2)); see the module docstring for what that means in the final map.
    """
    pixel_center = np.array([0.0, cfg.bev_frame[1] / 2.0])
    return (np.asarray(coords, dtype=np.float64) / cfg.bev_pixel_size + pixel_center).astype(np.int32)


def pixel_of(x: float, y: float, cfg: FeatureConfig) -> tuple[int, int]:
    """(row, col) in the final BEV map of the ego point (x, y) metres (for tests, viewers and overlays)."""
    px, py = coords_to_pixel(np.array([x, y]), cfg)
    return int(px), int(py)


def _new_canvas(cfg: FeatureConfig) -> np.ndarray:
    # The official code draws on the transposed frame (bev_semantic_frame[::-1]) and rotates at the end.
    return np.zeros(cfg.bev_frame[::-1], dtype=np.uint8)


def _canvas_to_mask(canvas: np.ndarray) -> np.ndarray:
    # "OpenCV has origin on top-left corner": official np.rot90(mask)[::-1], which is the transpose.
    return np.rot90(canvas)[::-1] > 0


def _exteriors(geometry: BaseGeometry) -> list[np.ndarray]:
    """(K, 2) exterior rings of a Polygon / MultiPolygon (holes are ignored, like the official fillPoly)."""
    if isinstance(geometry, Polygon):
        return [] if geometry.is_empty else [np.asarray(geometry.exterior.coords)[:, :2]]
    if isinstance(geometry, MultiPolygon):
        return [np.asarray(part.exterior.coords)[:, :2] for part in geometry.geoms if not part.is_empty]
    return []


def _lines(geometry: BaseGeometry) -> list[np.ndarray]:
    if isinstance(geometry, LineString):
        return [] if geometry.is_empty else [np.asarray(geometry.coords)[:, :2]]
    if isinstance(geometry, MultiLineString):
        return [np.asarray(part.coords)[:, :2] for part in geometry.geoms if not part.is_empty]
    return []


def polygon_mask(rings: Iterable[np.ndarray], cfg: FeatureConfig) -> np.ndarray:
    """(H, W) bool: each (K, 2) ego-frame ring filled with cv2.fillPoly (official `_compute_map_polygon_mask`)."""
    canvas = _new_canvas(cfg)
    for ring in rings:
        points = coords_to_pixel(np.asarray(ring).reshape(-1, 1, 2), cfg)
        cv2.fillPoly(canvas, [points], color=255)
    return _canvas_to_mask(canvas)


def linestring_mask(lines: Iterable[np.ndarray], cfg: FeatureConfig) -> np.ndarray:
    """(H, W) bool: each (K, 2) ego-frame polyline drawn open with thickness 2 (official linestring mask)."""
    canvas = _new_canvas(cfg)
    for line in lines:
        points = coords_to_pixel(np.asarray(line).reshape(-1, 1, 2), cfg)
        cv2.polylines(canvas, [points], isClosed=False, color=255, thickness=CENTERLINE_THICKNESS_PX)
    return _canvas_to_mask(canvas)


def box_mask(annotations: Annotations, names: frozenset[str], cfg: FeatureConfig) -> np.ndarray:
    """(H, W) bool: the footprints of the boxes whose class is in `names`, filled (official `_compute_box_mask`)."""
    selected = np.array([str(n) in names for n in annotations.names], dtype=bool)
    if not selected.any():
        return np.zeros(cfg.bev_frame, dtype=bool)
    corners = box_corners_2d(np.asarray(annotations.boxes_ego)[selected])  # (K, 4, 2) FL, RL, RR, FR
    closed = np.concatenate([corners, corners[:, :1]], axis=1)  # OrientedBox.geometry.exterior repeats the first
    return polygon_mask(list(closed), cfg)


def official_query_region(ego_heading: float, radius: float) -> Polygon:
    """The official map query area in the ego frame.

    nuPlan's `get_proximal_map_objects(point, radius)` keeps objects intersecting the *global-axis-aligned* square
    point ± radius; in the ego frame that square is rotated by -heading, so for a non-axis-aligned ego the corners of
    the BEV frame (up to 45 m away) can miss map objects. Reproduced as-is.
    """
    c, s = np.cos(-ego_heading), np.sin(-ego_heading)
    offsets = np.array([[radius, radius], [-radius, radius], [-radius, -radius], [radius, -radius]])
    return Polygon(offsets @ np.array([[c, s], [-s, c]]))


def _keep(geometry: BaseGeometry, region: Polygon | None) -> bool:
    return region is None or bool(geometry.intersects(region))


def bev_semantic_map(
    map_patch: MapPatch | None,
    annotations: Annotations,
    cfg: FeatureConfig,
    ego_heading: float | None = None,
) -> np.ndarray:
    """(H, W) = (128, 256) int64 BEV semantic target of the current frame.

    Args:
        map_patch: the map around the current ego pose, in its ego frame; None paints only the boxes.
        annotations: the current frame's agents (ego frame).
        cfg: uses bev_frame, bev_pixel_size and bev_radius.
        ego_heading: the ego's global heading; when given, only map objects intersecting the official query square
            (`official_query_region`) are painted, like the official code; None paints every object of the patch.
    Returns:
        Class ids 0 background, 1 road (LANE polygons + INTERSECTION), 2 walkways, 3 centerline (baselines of lanes
        and lane connectors, thickness 2), 4 static objects, 5 vehicles, 6 pedestrians, painted in that order so a
        later class overwrites an earlier one. Row = x (forward) bin, column = y bin with left = larger column
        (module docstring).
    """
    semantic = np.zeros(cfg.bev_frame, dtype=np.int64)
    if map_patch is not None:
        region = None if ego_heading is None else official_query_region(ego_heading, cfg.bev_radius)
        road_rings = [
            ring
            for lane in map_patch.lanes
            if not lane.is_connector and _keep(lane.polygon, region)
            for ring in _exteriors(lane.polygon)
        ]
        road_rings += [
            ring for poly in map_patch.intersections.values() if _keep(poly, region) for ring in _exteriors(poly)
        ]
        walkway_rings = [
            ring for poly in map_patch.walkways.values() if _keep(poly, region) for ring in _exteriors(poly)
        ]
        centerlines = [
            line
            for lane in map_patch.lanes
            # Connectors are queried by their own geometry; a baseline inside the region implies the lane is too.
            if _keep(lane.polygon, region) or _keep(lane.baseline, region)
            for line in _lines(lane.baseline)
        ]
        semantic[polygon_mask(road_rings, cfg)] = BEV_ROAD
        semantic[polygon_mask(walkway_rings, cfg)] = BEV_WALKWAYS
        semantic[linestring_mask(centerlines, cfg)] = BEV_CENTERLINE
    semantic[box_mask(annotations, STATIC_OBJECT_NAMES, cfg)] = BEV_STATIC
    semantic[box_mask(annotations, VEHICLE_NAMES, cfg)] = BEV_VEHICLES
    semantic[box_mask(annotations, PEDESTRIAN_NAMES, cfg)] = BEV_PEDESTRIANS
    return semantic


def agent_box_targets(annotations: Annotations, cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """(states (A, 5) float32 [x, y, heading, length, width], labels (A,) bool), A = cfg.num_bounding_boxes.

    Only "vehicle" boxes whose centre lies in [-r, r]^2 (inclusive, r = lidar_range_m) are kept, sorted by the
    distance of the centre to the rear axle (np.argsort on float32, as the official code), at most A; the rest is
    zero with label False. Heading is the annotation yaw (wrapped to (-pi, pi] by the reader; OpenScene stores it
    unwrapped).
    """
    max_agents = cfg.num_bounding_boxes
    states = np.zeros((max_agents, AGENT_STATE_SIZE), dtype=np.float32)
    labels = np.zeros(max_agents, dtype=bool)
    boxes = np.asarray(annotations.boxes_ego, dtype=np.float64).reshape(-1, 7)
    r = cfg.lidar_range_m
    keep = np.array(
        [
            str(name) == "vehicle" and -r <= box[0] <= r and -r <= box[1] <= r
            for box, name in zip(boxes, annotations.names, strict=True)
        ],
        dtype=bool,
    )
    if not keep.any():
        return states, labels
    kept = boxes[keep][:, [0, 1, 6, 3, 4]].astype(np.float32)
    order = np.argsort(np.linalg.norm(kept[:, :2], axis=-1))[:max_agents]
    states[: len(order)] = kept[order]
    labels[: len(order)] = True
    return states, labels


def build_targets(scene: Scene, cfg: FeatureConfig | None = None, map_patch: MapPatch | None = None) -> TargetBundle:
    """All targets of `scene` (current frame). `map_patch` must be in the current ego frame (radius >= bev_radius).

    The trajectory is None when the scene has fewer than cfg.num_poses future frames.
    """
    cfg = FeatureConfig.official() if cfg is None else cfg
    frame = scene.current_frame
    trajectory = None
    if len(scene.frames) - scene.current_index - 1 >= cfg.num_poses:
        trajectory = future_poses(scene, cfg.num_poses)
    states, labels = agent_box_targets(frame.annotations, cfg)
    semantic = bev_semantic_map(map_patch, frame.annotations, cfg, ego_heading=float(frame.ego.pose_global[2]))
    return TargetBundle(
        trajectory=trajectory,
        goal_pose_index=cfg.goal_pose_index,
        bev_semantic_map=semantic,
        agent_states=states,
        agent_labels=labels,
        has_map=map_patch is not None,
    )
