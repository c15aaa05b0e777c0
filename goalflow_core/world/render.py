"""A small rasteriser for the demo cameras (OpenCV + numpy): sky, ground, asphalt, paint, curbs and shaded boxes.

Polygons are moved into the camera frame (OpenCV axes), clipped against the near plane (Sutherland-Hodgman),
projected with the pinhole K (no distortion, like NAVSIM) and filled with cv2.fillPoly at 1/4-pixel precision.
Occlusion is the painter's order: ground layers first, then every prism from far to near with back faces culled
(convex prisms never overlap themselves).
"""

from __future__ import annotations

import cv2
import numpy as np

from goalflow_core.data.writer import CameraCalibration
from goalflow_core.world.layouts import COLOR_CURB, COLOR_GROUND, COLOR_SIDEWALK, CURB_HEIGHT
from goalflow_core.world.scene import KIND_INDEX, FrameGeometry

NEAR_PLANE = 0.4
SHIFT = 2  # fractional bits of cv2 polygon coordinates
SKY_HORIZON = np.array([214.0, 224.0, 232.0])
SKY_ZENITH = np.array([96.0, 150.0, 214.0])
FOG_DISTANCE = 420.0
_BUILDING = KIND_INDEX["building"]


def camera_from_ego(points_ego: np.ndarray, calib: CameraCalibration) -> np.ndarray:
    """(..., 3) ego-frame points -> camera frame: p_cam = R^T (p_ego - t)."""
    return (np.asarray(points_ego) - calib.ego_from_camera_translation) @ calib.ego_from_camera_rotation


def project_points(points_cam: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points (z > 0) -> (..., 2) pixel coordinates (u, v)."""
    uvw = points_cam @ np.asarray(intrinsics).T
    return uvw[..., :2] / uvw[..., 2:3]


def clip_near(polygon_cam: np.ndarray, near: float = NEAR_PLANE) -> np.ndarray:
    """Sutherland-Hodgman clip of a (K, 3) camera-frame polygon to z >= near; returns (M, 3), M may be 0."""
    z = polygon_cam[:, 2]
    inside = z >= near
    if inside.all():
        return polygon_cam
    if not inside.any():
        return polygon_cam[:0]
    out = []
    n = len(polygon_cam)
    for i in range(n):
        a, b = polygon_cam[i], polygon_cam[(i + 1) % n]
        a_in, b_in = inside[i], inside[(i + 1) % n]
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else polygon_cam[:0]


def sky_image(calib: CameraCalibration, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 sky: horizon-to-zenith gradient by the elevation of each row's centre ray."""
    K_inv = np.linalg.inv(calib.intrinsics)
    rows = np.arange(height) + 0.5
    rays = np.stack([np.full(height, width / 2), rows, np.ones(height)], axis=1) @ K_inv.T
    rays_ego = rays @ calib.ego_from_camera_rotation.T
    elevation = np.arctan2(rays_ego[:, 2], np.hypot(rays_ego[:, 0], rays_ego[:, 1]))
    t = np.clip(elevation / 0.7, 0.0, 1.0)[:, None]
    colors = (1 - t) * SKY_HORIZON + t * SKY_ZENITH
    return np.repeat(colors[:, None, :], width, axis=1).astype(np.uint8)


class _Canvas:
    """An image plus the camera that draws into it."""

    def __init__(self, calib: CameraCalibration, width: int, height: int) -> None:
        self.calib = calib
        self.width, self.height = width, height
        self.image = sky_image(calib, width, height)
        self.scale = float(1 << SHIFT)

    def fill(self, polygon_ego: np.ndarray, color: np.ndarray | tuple, aa: bool = False) -> bool:
        """Fill one planar-ish (K, 3) ego-frame polygon. Returns False when it is not in view."""
        cam = clip_near(camera_from_ego(polygon_ego, self.calib))
        if len(cam) < 3:
            return False
        uv = project_points(cam, self.calib.intrinsics)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        if hi[0] < 0 or hi[1] < 0 or lo[0] > self.width or lo[1] > self.height:
            return False
        uv = np.clip(uv, -1e5, 1e5)
        pts = np.round(uv * self.scale).astype(np.int32)
        cv2.fillPoly(self.image, [pts], tuple(int(c) for c in color), cv2.LINE_AA if aa else cv2.LINE_8, SHIFT)
        return True

    def lines(self, segments_ego: np.ndarray, color: tuple, thickness: int = 1) -> None:
        """Draw (S, 2, 3) ego-frame segments that lie fully in front of the camera."""
        cam = camera_from_ego(segments_ego, self.calib)
        keep = (cam[..., 2] > NEAR_PLANE).all(axis=1)
        if not keep.any():
            return
        uv = np.clip(project_points(cam[keep], self.calib.intrinsics), -1e5, 1e5)
        pts = np.round(uv * self.scale).astype(np.int32)
        cv2.polylines(self.image, list(pts), False, color, thickness, cv2.LINE_AA, SHIFT)


def _with_z(ring: np.ndarray, z: float) -> np.ndarray:
    return np.concatenate([ring, np.full((len(ring), 1), z)], axis=1)


def in_frustum(spheres: np.ndarray, calib: CameraCalibration, width: int, height: int) -> np.ndarray:
    """(R,) bool: which bounding spheres (R, 4) (ego-frame centre, radius) may be seen by the camera."""
    if not len(spheres):
        return np.zeros(0, dtype=bool)
    centre = camera_from_ego(spheres[:, :3], calib)
    K = calib.intrinsics
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    planes = np.array([[0.0, 0.0, 1.0], [fx, 0.0, cx], [-fx, 0.0, width - cx], [0.0, fy, cy],
                       [0.0, -fy, height - cy]])
    planes /= np.linalg.norm(planes, axis=1, keepdims=True)
    dist = centre @ planes.T  # (R, 5), inside >= 0
    dist[:, 0] -= NEAR_PLANE
    return (dist > -spheres[:, 3:4]).all(axis=1)


def render_camera(geometry: FrameGeometry, calib: CameraCalibration, width: int, height: int) -> np.ndarray:
    """(height, width, 3) uint8 RGB image of `geometry` seen by `calib` (intrinsics for that image size)."""
    canvas = _Canvas(calib, width, height)
    cam_pos = np.asarray(calib.ego_from_camera_translation, dtype=np.float64)
    ground = np.array([[-600.0, -600.0], [600.0, -600.0], [600.0, 600.0], [-600.0, 600.0]])
    canvas.fill(_with_z(ground, 0.0), np.array(COLOR_GROUND))
    flats = geometry.flats
    flat_seen = in_frustum(geometry.bounding_spheres([f[0] for f in flats]), calib, width, height)
    for (ring, z, color, layer), seen in zip(flats, flat_seen, strict=True):
        if layer < 2 and seen:
            canvas.fill(_with_z(ring, z), color)
    walk_seen = in_frustum(geometry.bounding_spheres(geometry.walkways, CURB_HEIGHT), calib, width, height)
    for ring, seen in zip(geometry.walkways, walk_seen, strict=True):
        if seen:
            canvas.fill(_with_z(ring, CURB_HEIGHT), COLOR_SIDEWALK)
    curb_seen = in_frustum(geometry.bounding_spheres(geometry.curbs), calib, width, height)
    for curb, seen in zip(geometry.curbs, curb_seen, strict=True):
        if seen:
            _draw_curb(canvas, curb, cam_pos)
    for (ring, z, color, layer), seen in zip(flats, flat_seen, strict=True):
        if layer == 2 and seen:
            canvas.fill(_with_z(ring, z), color, aa=True)
    _draw_prisms(canvas, geometry, cam_pos)
    return canvas.image


def _draw_curb(canvas: _Canvas, curb: np.ndarray, cam_pos: np.ndarray) -> None:
    """The vertical curb face, as seen from the road (right of the polyline)."""
    d = curb[-1] - curb[0]
    mid = curb[len(curb) // 2]
    if d[0] * (cam_pos[1] - mid[1]) - d[1] * (cam_pos[0] - mid[0]) > 0:  # camera on the sidewalk side
        return
    band = np.concatenate([_with_z(curb, 0.0), _with_z(curb[::-1], CURB_HEIGHT)])
    canvas.fill(band, COLOR_CURB)


def _draw_prisms(canvas: _Canvas, geometry: FrameGeometry, cam_pos: np.ndarray) -> None:
    """All prism faces, vectorised: build, cull (back faces, behind the camera, off-screen), shade, then fill in
    painter's order (prisms far to near; the visible faces of one convex prism never overlap)."""
    prisms = geometry.prisms
    if not len(prisms):
        return
    calib = canvas.calib
    verts = prisms.vertices  # (P, K, 2)
    P, K = verts.shape[:2]
    nxt = np.roll(verts, -1, axis=1)
    mids = 0.5 * (verts + nxt)
    dist = np.minimum(np.linalg.norm(verts - cam_pos[:2], axis=2).min(axis=1),
                      np.linalg.norm(mids - cam_pos[:2], axis=2).min(axis=1))
    rank = np.empty(P, dtype=np.int64)
    rank[np.argsort(-dist, kind="stable")] = np.arange(P)
    z0 = prisms.z_min[:, None, None].repeat(K, 1)
    z1 = prisms.z_max[:, None, None].repeat(K, 1)
    sides = np.stack([np.concatenate([verts, z0], 2), np.concatenate([nxt, z0], 2),
                      np.concatenate([nxt, z1], 2), np.concatenate([verts, z1], 2)], axis=2)  # (P, K, 4, 3)
    edges = nxt - verts
    normals = np.stack([edges[..., 1], -edges[..., 0]], axis=-1)
    lengths = np.linalg.norm(normals, axis=-1)
    facing = (np.einsum("pki,pki->pk", cam_pos[:2] - verts, normals) > 1e-9) & (lengths > 1e-6)
    unit = normals / np.maximum(lengths, 1e-9)[..., None]
    sun = geometry.sun_dir
    side_shade = 0.58 + 0.42 * np.maximum(0.0, unit[..., 0] * sun[0] + unit[..., 1] * sun[1])
    fog = (1.0 - np.exp(-dist / FOG_DISTANCE))[:, None]
    colors = (1 - fog) * prisms.colors.astype(np.float64) + fog * SKY_HORIZON  # (P, 3)

    pi, ki = np.nonzero(facing)
    top_shade = 0.78 + 0.22 * max(0.0, float(sun[2]))
    tops = np.flatnonzero(cam_pos[2] > prisms.z_max)
    bottoms = np.flatnonzero(cam_pos[2] < prisms.z_min)
    polys = np.concatenate([sides[pi, ki][:, [0, 1, 2, 3] + [3] * (K - 4)],
                            np.concatenate([verts[tops], z1[tops]], 2),
                            np.concatenate([verts[bottoms], z0[bottoms]], 2)])
    owner = np.concatenate([pi, tops, bottoms])
    order = np.concatenate([np.zeros(len(pi), int), np.ones(len(tops) + len(bottoms), int)])
    shade = np.concatenate([side_shade[pi, ki], np.full(len(tops), top_shade), np.full(len(bottoms), 0.5)])
    if not len(polys):
        return
    face_colors = colors[owner] * shade[:, None]
    polys_cam = camera_from_ego(polys, calib)  # (F, K, 3)
    z = polys_cam[..., 2]
    all_front = (z >= NEAR_PLANE).all(axis=1)
    any_front = (z >= NEAR_PLANE).any(axis=1)
    uv = project_points(np.where(all_front[:, None, None], polys_cam, 1.0), calib.intrinsics)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    on_screen = ~all_front | ((hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] <= canvas.width)
                              & (lo[:, 1] <= canvas.height))
    keep = np.flatnonzero(any_front & on_screen)
    keep = keep[np.lexsort((order[keep], rank[owner[keep]]))]
    pts_all = np.round(np.clip(uv, -1e5, 1e5) * canvas.scale).astype(np.int32)
    for j in keep:
        color = face_colors[j]
        if all_front[j]:
            cv2.fillPoly(canvas.image, [pts_all[j]], (int(color[0]), int(color[1]), int(color[2])), cv2.LINE_8,
                         SHIFT)
        else:
            canvas.fill(polys[j], color)
        poly = polys[j]
        if order[j] == 0 and prisms.kinds[owner[j]] == _BUILDING and poly[2, 2] > 5.0 and all_front[j]:
            a, b = poly[0], poly[1]
            floors = np.arange(3.2, poly[2, 2] - 0.5, 3.2)
            segs = np.stack([np.column_stack([np.full(len(floors), a[0]), np.full(len(floors), a[1]), floors]),
                             np.column_stack([np.full(len(floors), b[0]), np.full(len(floors), b[1]), floors])], 1)
            canvas.lines(segs, tuple(int(c * 0.72) for c in color), 1)
