"""Pure drawing geometry for the Rerun logger: poses to points, quaternions, polygon fills and outlines, BEV image
orientation. No I/O and no Rerun calls."""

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
