"""Pure drawing geometry for both viewers: poses to points and line segments, quaternions, polygon fills and
outlines, BEV image orientation. No I/O and no viewer calls.

Every input is in the current ego frame (rear axle, x forward, y left, metres; heading counter-clockwise), which is
also the Rerun `/world` frame and the Viser world frame (z up).
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry


def poses_to_points(poses: np.ndarray, z: float) -> np.ndarray:
    """(..., P, 3) (x, y, heading) poses -> (..., P, 3) float32 (x, y, z) positions at height `z`."""
    poses = np.asarray(poses, dtype=np.float32)
    out = poses.copy()
    out[..., 2] = z
    return out


def yaw_quaternions(yaw: np.ndarray) -> np.ndarray:
    """(N,) yaw -> (N, 4) float32 xyzw quaternions of rotations about +z."""
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    out = np.zeros((len(yaw), 4), dtype=np.float32)
    out[:, 2] = np.sin(yaw / 2)
    out[:, 3] = np.cos(yaw / 2)
    return out


def polygons_of(geometry: BaseGeometry | None) -> list[shapely.Polygon]:
    """The polygons inside any geometry (Polygon, MultiPolygon, collections); empty for None."""
    if geometry is None or geometry.is_empty:
        return []
    parts = shapely.get_parts(geometry)
    out: list[shapely.Polygon] = []
    for part in parts:
        if isinstance(part, shapely.Polygon):
            out.append(part)
        elif hasattr(part, "geoms"):
            out.extend(polygons_of(part))
    return out


def triangulate(polygons: list[shapely.Polygon], z: float) -> np.ndarray:
    """(T * 3, 3) float32 vertices of a constrained Delaunay triangulation of `polygons` (holes respected)."""
    triangles = []
    for polygon in polygons:
        if polygon.is_empty or polygon.area <= 0:
            continue
        tris = shapely.constrained_delaunay_triangles(shapely.make_valid(polygon))
        coords = shapely.get_coordinates(tris)
        if len(coords) == 0:
            continue
        triangles.append(coords.reshape(-1, 4, 2)[:, :3])  # each triangle ring is closed: drop the repeat
    if not triangles:
        return np.zeros((0, 3), dtype=np.float32)
    xy = np.concatenate(triangles).reshape(-1, 2)
    return np.concatenate([xy, np.full((len(xy), 1), z)], axis=1).astype(np.float32)


def outlines(polygons: list[shapely.Polygon], z: float) -> list[np.ndarray]:
    """The exterior and interior rings of `polygons` as (n, 3) float32 strips at height `z`."""
    strips = []
    for polygon in polygons:
        for ring in (polygon.exterior, *polygon.interiors):
            xy = np.asarray(ring.coords, dtype=np.float32)
            if len(xy) >= 2:
                strips.append(np.concatenate([xy, np.full((len(xy), 1), z, dtype=np.float32)], axis=1))
    return strips


def bev_image(grid_xy: np.ndarray) -> np.ndarray:
    """A BEV grid (..., X, Y) indexed x-bin then y-bin (ascending) -> an image with forward up and left on the left."""
    return np.ascontiguousarray(np.asarray(grid_xy)[..., ::-1, ::-1])


def trajectory_segments(poses: np.ndarray, z: float) -> np.ndarray:
    """(M, P, >=2) or (P, >=2) poses -> (M * P, 2, 3) float32 segments, each strip starting at the ego origin."""
    p = np.asarray(poses, dtype=np.float32)
    if p.ndim == 2:
        p = p[None]
    xy = np.concatenate([np.zeros((p.shape[0], 1, 2), np.float32), p[:, :, :2]], axis=1)  # (M, P+1, 2)
    pts = np.concatenate([xy, np.full(xy.shape[:2] + (1,), z, np.float32)], axis=2)  # (M, P+1, 3)
    return np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)


def outline_segments(corners: np.ndarray, z: float) -> np.ndarray:
    """(A, K, 2) closed polygons -> (A * K, 2, 3) float32 edge segments at height z."""
    c = np.asarray(corners, dtype=np.float32)
    nxt = np.roll(c, -1, axis=1)
    seg = np.stack([c, nxt], axis=2)  # (A, K, 2, 2)
    return np.concatenate([seg, np.full(seg.shape[:3] + (1,), z, np.float32)], axis=3).reshape(-1, 2, 3)


def drivable_triangles(geometry: BaseGeometry | None) -> np.ndarray:
    """(T, 3, 2) float64 triangles covering a (multi)polygon, via shapely's constrained Delaunay; empty if None."""
    if geometry is None or geometry.is_empty:
        return np.zeros((0, 3, 2))
    tris = shapely.constrained_delaunay_triangles(geometry)
    coords = [np.asarray(t.exterior.coords)[:3, :2] for t in getattr(tris, "geoms", [])]
    return np.stack(coords) if coords else np.zeros((0, 3, 2))


def footprint(corners: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """A rectangle's (4, 2) corners FL, RL, RR, FR -> its centre (2,), length, width and yaw (rad)."""
    c = np.asarray(corners, dtype=np.float64)
    along, across = c[0] - c[1], c[0] - c[3]
    return c.mean(axis=0), float(np.hypot(*along)), float(np.hypot(*across)), float(np.arctan2(along[1], along[0]))


def lift(xy: np.ndarray, z: float) -> np.ndarray:
    """(..., 2) ground points -> (..., 3) float32 at height z (segments (n, 2, 2) -> (n, 2, 3) strips)."""
    xy = np.asarray(xy, dtype=np.float32)
    return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z, dtype=np.float32)], axis=-1)


# A comfort-signal plot in a 2D view: x = 10 units per second (one per 0.1-s step), y = the signal over its larger
# bound magnitude, 10 units per bound, clipped at SERIES_CLIP bounds, drawn up (2D views point y down).
SERIES_X_PER_S = 10.0
SERIES_Y_PER_BOUND = 10.0
SERIES_CLIP = 3.0


def series_plot(times_s: np.ndarray, values: np.ndarray, bounds: tuple[float, float], history_length: int
                ) -> dict[str, np.ndarray]:
    """The strips (n, 2) of one bounded signal as a plot: "history" (times <= 0, the logged past, joined to the
    plan at t = 0), "plan", the "low" / "high" bound lines, the "zero" axis, the "now" line (t = 0), and
    "violations" (k, 2): the samples outside the bounds (strict: low < v < high passes)."""
    times = np.asarray(times_s, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    low, high = bounds
    scale = max(abs(low), abs(high))

    def to_plot(t: np.ndarray, v: np.ndarray) -> np.ndarray:
        y = -np.clip(v / scale, -SERIES_CLIP, SERIES_CLIP) * SERIES_Y_PER_BOUND
        return np.stack([t * SERIES_X_PER_S, y], axis=-1).astype(np.float32)

    span = np.array([times[0], times[-1]])
    top = SERIES_CLIP * SERIES_Y_PER_BOUND
    bad = ~((values > low) & (values < high))
    return {
        "history": to_plot(times[: history_length + 1], values[: history_length + 1]),
        "plan": to_plot(times[history_length:], values[history_length:]),
        "low": to_plot(span, np.full(2, low)), "high": to_plot(span, np.full(2, high)),
        "zero": to_plot(span, np.zeros(2)),
        "now": np.array([[0.0, -top], [0.0, top]], dtype=np.float32),
        "violations": to_plot(times[bad], values[bad]),
    }
