"""Bird's-eye-view pictures (cv2) of a map patch with agents, LiDAR and the ego trajectory: docs and eyeballing.

Colours follow NAVSIM's visualization config (navsim_format.md §6): lanes #D3D3D3, walkways #d4d19e, carparks
#b9d3b4, crosswalks #b07aa1, vehicles #699CDB, pedestrians #b07aa1, bicycles #E38C47, static objects #edc948,
ego #DE7061, trajectory #59a14f. Ego forward is up and left is left (NAVSIM's axis swap).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.map_types import MapPatch
from goalflow_core.geometry import box_corners_2d, ego_corners


def _hex(color: str) -> tuple[int, int, int]:
    color = color.lstrip("#")
    r, g, b = (int(color[i : i + 2], 16) for i in (0, 2, 4))
    return (b, g, r)  # cv2 draws BGR


CLASS_COLOURS = {"vehicle": _hex("#699CDB"), "pedestrian": _hex("#b07aa1"), "bicycle": _hex("#E38C47")}
STATIC_COLOUR = _hex("#edc948")


@dataclass
class BevLayers:
    """Ego-frame (x forward, y left, metres) rings and lines to draw.

    Attributes:
        drivable / walkways / carparks / crosswalks / buildings: (K, 2) rings.
        centerlines: (N, 2) lane baselines.
    """

    drivable: list[np.ndarray] = field(default_factory=list)
    walkways: list[np.ndarray] = field(default_factory=list)
    carparks: list[np.ndarray] = field(default_factory=list)
    crosswalks: list[np.ndarray] = field(default_factory=list)
    buildings: list[np.ndarray] = field(default_factory=list)
    centerlines: list[np.ndarray] = field(default_factory=list)


def _rings(geometry: BaseGeometry) -> list[np.ndarray]:
    parts = getattr(geometry, "geoms", [geometry])
    return [np.asarray(p.exterior.coords) for p in parts if p.geom_type == "Polygon" and not p.is_empty]


def layers_from_patch(patch: MapPatch) -> BevLayers:
    """The layers of a reader MapPatch (already in the ego frame)."""
    out = BevLayers()
    for table, target in ((patch.roadblocks, out.drivable), (patch.intersections, out.drivable),
                          (patch.walkways, out.walkways), (patch.carparks, out.carparks),
                          (patch.crosswalks, out.crosswalks)):
        for geom in table.values():
            target.extend(_rings(geom))
    out.centerlines = [np.asarray(lane.baseline.coords) for lane in patch.lanes]
    return out


def draw_bev(layers: BevLayers, radius: float = 40.0, size_px: int = 640, boxes: np.ndarray | None = None,
             names: list[str] | None = None, trajectory: np.ndarray | None = None,
             lidar: np.ndarray | None = None) -> np.ndarray:
    """(size, size, 3) uint8 RGB picture of `layers` within +-radius of the ego (all inputs in the ego frame).

    boxes: (N, 7) [x, y, z, l, w, h, yaw]; names: their classes; trajectory: (T, 2+) future positions;
    lidar: (M, 3+) points, those above 0.2 m drawn dark, the rest light.
    """
    scale = size_px / (2 * radius)

    def to_px(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)[..., :2]
        px = np.stack([size_px / 2 - xy[..., 1] * scale, size_px / 2 - xy[..., 0] * scale], axis=-1)
        return np.round(px * 4).astype(np.int32)  # 2 fractional bits (shift=2)

    img = np.full((size_px, size_px, 3), 255, np.uint8)

    def fill(rings: list[np.ndarray], color: tuple[int, int, int]) -> None:
        if rings:
            cv2.fillPoly(img, [to_px(r) for r in rings], color, cv2.LINE_AA, shift=2)

    fill(layers.drivable, _hex("#D3D3D3"))
    fill(layers.walkways, _hex("#d4d19e"))
    fill(layers.carparks, _hex("#b9d3b4"))
    overlay = img.copy()
    fill(layers.crosswalks, _hex("#b07aa1"))
    img = cv2.addWeighted(img, 0.45, overlay, 0.55, 0)
    fill(layers.buildings, (160, 160, 160))
    for line in layers.centerlines:
        pts = to_px(line)
        for a, b in zip(pts[:-1:2], pts[1::2], strict=False):
            cv2.line(img, tuple(a), tuple(b), (102, 102, 102), 1, cv2.LINE_AA, shift=2)
    if lidar is not None and len(lidar):
        high = lidar[:, 2] > 0.2
        for mask, color in ((~high, (200, 200, 200)), (high, (50, 50, 50))):
            pts = to_px(lidar[mask]) // 4
            ok = (pts[:, 0] >= 0) & (pts[:, 0] < size_px - 1) & (pts[:, 1] >= 0) & (pts[:, 1] < size_px - 1)
            for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):
                img[pts[ok, 1] + dv, pts[ok, 0] + du] = color
    if boxes is not None and len(boxes):
        corners = box_corners_2d(np.asarray(boxes))
        for box, ring, name in zip(boxes, corners, names or [""] * len(corners), strict=True):
            cv2.fillPoly(img, [to_px(ring)], CLASS_COLOURS.get(name, STATIC_COLOUR), cv2.LINE_AA, shift=2)
            cv2.polylines(img, [to_px(ring)], True, (0, 0, 0), 1, cv2.LINE_AA, shift=2)
            tip = box[:2] + (box[3] / 2 + 1.0) * np.array([np.cos(box[6]), np.sin(box[6])])
            cv2.line(img, tuple(to_px(box[:2])), tuple(to_px(tip)), (0, 0, 0), 1, cv2.LINE_AA, shift=2)
    if trajectory is not None and len(trajectory):
        pts = to_px(np.concatenate([np.zeros((1, 2)), np.asarray(trajectory)[:, :2]]))
        cv2.polylines(img, [pts], False, _hex("#59a14f"), 2, cv2.LINE_AA, shift=2)
        for p in pts[1:]:
            cv2.circle(img, tuple(p), 14, _hex("#59a14f"), -1, cv2.LINE_AA, shift=2)
            cv2.circle(img, tuple(p), 14, (0, 0, 0), 1, cv2.LINE_AA, shift=2)
    ego = ego_corners(np.zeros(3))
    cv2.fillPoly(img, [to_px(ego)], _hex("#DE7061"), cv2.LINE_AA, shift=2)
    cv2.polylines(img, [to_px(ego)], True, (0, 0, 0), 1, cv2.LINE_AA, shift=2)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
