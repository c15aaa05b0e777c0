"""A bird's-eye-view picture of a layout with agents and the ego trajectory (cv2; for docs and eyeballing).

Colours follow NAVSIM's visualization config (navsim_format.md §6): lanes #D3D3D3, walkways #d4d19e, carparks
#b9d3b4, crosswalks #b07aa1, vehicles #699CDB, pedestrians #b07aa1, bicycles #E38C47, static objects #edc948,
ego #DE7061, trajectory #59a14f.
"""

from __future__ import annotations

import cv2
import numpy as np

from goalflow_core.geometry import box_corners_2d, ego_corners
from goalflow_core.world.layouts import Layout


def _hex(color: str) -> tuple[int, int, int]:
    color = color.lstrip("#")
    r, g, b = (int(color[i : i + 2], 16) for i in (0, 2, 4))
    return (b, g, r)  # cv2 draws BGR


CLASS_COLORS = {"vehicle": _hex("#699CDB"), "pedestrian": _hex("#b07aa1"), "bicycle": _hex("#E38C47")}
STATIC_COLOR = _hex("#edc948")


def draw_bev(layout: Layout, center_pose: np.ndarray, radius: float = 40.0, size_px: int = 640,
             boxes_global: np.ndarray | None = None, names: list[str] | None = None,
             trajectory_global: np.ndarray | None = None, lidar_global: np.ndarray | None = None) -> np.ndarray:
    """(size, size, 3) uint8 RGB BEV around `center_pose` (x, y, heading), ego forward = up, left = left.

    boxes_global: (N, 7) boxes [x, y, z, l, w, h, yaw] in the global frame; names: their classes.
    trajectory_global: (T, 2+) global positions of the ego's future; lidar_global: (M, 2+) points.
    """
    scale = size_px / (2 * radius)
    cx, cy, ch = (float(v) for v in center_pose)
    c, s = np.cos(ch), np.sin(ch)

    def to_px(xy: np.ndarray) -> np.ndarray:
        d = np.asarray(xy, dtype=np.float64)[..., :2] - np.array([cx, cy])
        fwd = c * d[..., 0] + s * d[..., 1]
        left = -s * d[..., 0] + c * d[..., 1]
        px = np.stack([size_px / 2 - left * scale, size_px / 2 - fwd * scale], axis=-1)
        return np.round(px * 4).astype(np.int32)  # 2 fractional bits (shift=2)

    img = np.full((size_px, size_px, 3), 255, np.uint8)

    def fill(rings: list[np.ndarray], color: tuple[int, int, int]) -> None:
        if rings:
            cv2.fillPoly(img, [to_px(r) for r in rings], color, cv2.LINE_AA, shift=2)

    fill([rb.polygon for rb in layout.roadblocks.values() if not rb.is_connector], _hex("#D3D3D3"))
    fill(list(layout.intersections.values()), _hex("#D3D3D3"))
    fill(list(layout.walkways.values()), _hex("#d4d19e"))
    fill([r for r, _ in layout.carparks.values()], _hex("#b9d3b4"))
    overlay = img.copy()
    fill(list(layout.crosswalks.values()), _hex("#b07aa1"))
    img = cv2.addWeighted(overlay, 0.6, img, 0.4, 0)
    for p in layout.prisms:
        if p.kind in ("building", "wall"):
            cv2.fillPoly(img, [to_px(p.footprint)], (150, 150, 150), cv2.LINE_AA, shift=2)
    for lane in layout.lanes.values():
        pts = to_px(lane.centerline)
        for a, b in zip(pts[:-1:2], pts[1::2], strict=False):
            cv2.line(img, tuple(a), tuple(b), (102, 102, 102), 1, cv2.LINE_AA, shift=2)
    if lidar_global is not None and len(lidar_global):
        pts = to_px(lidar_global) // 4
        ok = (pts[:, 0] >= 0) & (pts[:, 0] < size_px) & (pts[:, 1] >= 0) & (pts[:, 1] < size_px)
        for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):
            u, v = np.clip(pts[ok, 0] + du, 0, size_px - 1), np.clip(pts[ok, 1] + dv, 0, size_px - 1)
            img[v, u] = (40, 40, 40)
    if boxes_global is not None and len(boxes_global):
        corners = box_corners_2d(np.asarray(boxes_global))
        for box, ring, name in zip(boxes_global, corners, names or [""] * len(corners), strict=True):
            color = CLASS_COLORS.get(name, STATIC_COLOR)
            cv2.fillPoly(img, [to_px(ring)], color, cv2.LINE_AA, shift=2)
            cv2.polylines(img, [to_px(ring)], True, (0, 0, 0), 1, cv2.LINE_AA, shift=2)
            tip = box[:2] + (box[3] / 2 + 1.0) * np.array([np.cos(box[6]), np.sin(box[6])])
            cv2.line(img, tuple(to_px(box[:2])), tuple(to_px(tip)), (0, 0, 0), 1, cv2.LINE_AA, shift=2)
    if trajectory_global is not None and len(trajectory_global):
        pts = to_px(np.asarray(trajectory_global))
        cv2.polylines(img, [pts], False, _hex("#59a14f"), 2, cv2.LINE_AA, shift=2)
        for p in pts:
            cv2.circle(img, tuple(p), 12, _hex("#59a14f"), -1, cv2.LINE_AA, shift=2)
            cv2.circle(img, tuple(p), 12, (0, 0, 0), 1, cv2.LINE_AA, shift=2)
    ego = ego_corners(np.asarray(center_pose, dtype=np.float64))
    cv2.fillPoly(img, [to_px(ego)], _hex("#DE7061"), cv2.LINE_AA, shift=2)
    cv2.polylines(img, [to_px(ego)], True, (0, 0, 0), 1, cv2.LINE_AA, shift=2)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
