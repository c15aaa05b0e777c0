"""What the sensors see at one instant, in the ego frame: packed prisms, ground paint and curb lines.

Both the camera renderer and the LiDAR ray caster consume a `FrameGeometry`; building it once per frame keeps the
two sensors consistent with each other and with the annotation boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from goalflow_core.geometry import box_corners_2d
from goalflow_core.world.layouts import COLOR_CURB, COLOR_SIDEWALK, CURB_HEIGHT, RGB, Layout, Prism
from goalflow_core.world.traffic import Agent

MAX_VERTICES = 8
KIND_INDEX: dict[str, int] = {k: i for i, k in enumerate((
    "sidewalk", "building", "wall", "railing", "pole", "trunk", "crown", "vehicle_body", "vehicle_cabin",
    "vehicle_under", "pedestrian", "cyclist", "cone", "barrier",
))}
# LiDAR reflectivity (0..255 intensity scale at 10 m) per prism kind, and for the road surface.
KIND_REFLECTIVITY: dict[str, float] = {
    "sidewalk": 30.0, "building": 45.0, "wall": 40.0, "railing": 90.0, "pole": 80.0, "trunk": 20.0, "crown": 15.0,
    "vehicle_body": 60.0, "vehicle_cabin": 25.0, "vehicle_under": 10.0, "pedestrian": 35.0, "cyclist": 40.0,
    "cone": 120.0, "barrier": 110.0,
}
ROAD_REFLECTIVITY = 12.0
MARKING_REFLECTIVITY = 70.0


@dataclass
class PackedPrisms:
    """Convex prisms packed for vectorised work, in the ego frame.

    Attributes:
        vertices: (P, K, 2) float64 footprint, CCW, padded by repeating the last vertex (K = MAX_VERTICES).
        counts: (P,) int number of real vertices. z_min / z_max: (P,) float64 metres.
        colors: (P, 3) uint8 RGB. kinds: (P,) int index into KIND_INDEX. owner: (P,) int agent index or -1.
    """

    vertices: np.ndarray
    counts: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray
    colors: np.ndarray
    kinds: np.ndarray
    owner: np.ndarray

    def __len__(self) -> int:
        return len(self.counts)

    def subset(self, mask: np.ndarray) -> PackedPrisms:
        return PackedPrisms(self.vertices[mask], self.counts[mask], self.z_min[mask], self.z_max[mask],
                            self.colors[mask], self.kinds[mask], self.owner[mask])


@dataclass
class FrameGeometry:
    """The world around the ego at one instant, in the ego frame (rear axle, x forward, y left, z up).

    Attributes:
        prisms: raised scenery and agents. flats: ground polygons ((K, 2) ring, z, RGB, layer), drawn in order.
        walkways: (K, 2) sidewalk top rings at CURB_HEIGHT. curbs: (N, 2) curb lines, sidewalk on their left.
        markings: (K, 2) rings of white/yellow paint (for LiDAR intensity).
        sun_dir: (3,) unit vector towards the sun in the ego frame.
    """

    prisms: PackedPrisms
    flats: list[tuple[np.ndarray, float, RGB, int]]
    walkways: list[np.ndarray]
    curbs: list[np.ndarray]
    markings: list[np.ndarray]
    sun_dir: np.ndarray

    def bounding_spheres(self, rings: list[np.ndarray], z: float = 0.0) -> np.ndarray:
        """(R, 4) centre (x, y, z) and radius of each ring (for frustum culling)."""
        out = np.zeros((len(rings), 4))
        for i, ring in enumerate(rings):
            lo, hi = ring.min(axis=0), ring.max(axis=0)
            out[i, :2] = 0.5 * (lo + hi)
            out[i, 2] = z
            out[i, 3] = 0.5 * float(np.linalg.norm(hi - lo)) + 0.3
        return out


def pack_prisms(prisms: list[Prism], owners: list[int] | None = None) -> PackedPrisms:
    n = len(prisms)
    verts = np.zeros((n, MAX_VERTICES, 2))
    counts = np.zeros(n, dtype=np.int64)
    for i, p in enumerate(prisms):
        fp = p.footprint[:MAX_VERTICES]
        verts[i, : len(fp)] = fp
        verts[i, len(fp):] = fp[-1]
        counts[i] = len(fp)
    return PackedPrisms(
        verts, counts, np.array([p.z_min for p in prisms], dtype=np.float64),
        np.array([p.z_max for p in prisms], dtype=np.float64),
        np.array([p.color for p in prisms], dtype=np.uint8).reshape(n, 3),
        np.array([KIND_INDEX[p.kind] for p in prisms], dtype=np.int64),
        np.array(owners if owners is not None else [-1] * n, dtype=np.int64),
    )


def concat_prisms(parts: list[PackedPrisms]) -> PackedPrisms:
    return PackedPrisms(*(np.concatenate([getattr(p, f) for p in parts]) for f in (
        "vertices", "counts", "z_min", "z_max", "colors", "kinds", "owner")))


def _rect(x: float, y: float, yaw: float, length: float, width: float, dx: float = 0.0) -> np.ndarray:
    return box_corners_2d(np.array([[x + dx * np.cos(yaw), y + dx * np.sin(yaw), 0, length, width, 0, yaw]]))[0]


def agent_prisms(agent: Agent) -> list[Prism]:
    """The prisms that draw one agent (global frame). Every prism lies inside the agent's annotation box."""
    x, y, yaw = (float(v) for v in agent.pose)
    length, width, height = (float(v) for v in agent.size)
    color = agent.color
    if agent.name == "vehicle":
        under = Prism(_rect(x, y, yaw, length - 0.8, width - 0.3), 0.0, 0.3, (22, 22, 24), "vehicle_under")
        if agent.kind in ("car", "suv", "parked"):
            body_top = 0.6 * height
            glass = tuple(int(0.5 * c + 0.5 * g) for c, g in zip(color, (40, 52, 64), strict=True))
            body = Prism(_rect(x, y, yaw, length, width), 0.3, body_top, color, "vehicle_body")
            cabin = Prism(_rect(x, y, yaw, 0.55 * length, 0.9 * width, dx=-0.08 * length), body_top, height,
                          glass, "vehicle_cabin")
            return [under, body, cabin]
        body = Prism(_rect(x, y, yaw, length, width), 0.3, height, color, "vehicle_body")
        return [under, body]
    kind = {"pedestrian": "pedestrian", "bicycle": "cyclist", "traffic_cone": "cone"}.get(agent.name, "barrier")
    return [Prism(_rect(x, y, yaw, length, width), 0.0, height, color, kind)]


def _to_ego(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = xy - pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


@dataclass
class StaticScenery:
    """A layout's static geometry packed once (global frame); `frame_geometry` moves it into each ego frame."""

    prisms: PackedPrisms
    prism_centres: np.ndarray
    prism_radii: np.ndarray
    layout: Layout

    @staticmethod
    def of(layout: Layout) -> StaticScenery:
        packed = pack_prisms(layout.prisms)
        centres = packed.vertices.mean(axis=1)
        radii = np.linalg.norm(packed.vertices - centres[:, None], axis=2).max(axis=1)
        return StaticScenery(packed, centres, radii, layout)


def _near(ring: np.ndarray, pose: np.ndarray, radius: float) -> bool:
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    return bool(np.all(pose[:2] > lo - radius) and np.all(pose[:2] < hi + radius))


def frame_geometry(scenery: StaticScenery, agents: list[Agent], ego_pose: np.ndarray, radius: float = 120.0,
                   sun_azimuth: float = 2.3, sun_elevation: float = 0.9) -> FrameGeometry:
    """Everything within `radius` of the ego, in the ego frame of `ego_pose` (global rear-axle x, y, heading)."""
    layout = scenery.layout
    near = np.linalg.norm(scenery.prism_centres - ego_pose[:2], axis=1) < radius + scenery.prism_radii
    static = scenery.prisms.subset(near)
    dynamic, owners = [], []
    for i, agent in enumerate(agents):
        if agent.active and np.hypot(*(agent.pose[:2] - ego_pose[:2])) < radius:
            for p in agent_prisms(agent):
                dynamic.append(p)
                owners.append(i)
    parts = [static]
    if dynamic:
        parts.append(pack_prisms(dynamic, owners))
    prisms = concat_prisms(parts)
    prisms.vertices = _to_ego(prisms.vertices, ego_pose)
    flats = [(_to_ego(f.ring, ego_pose), f.z, f.color, f.layer) for f in sorted(layout.flats, key=lambda f: f.layer)
             if _near(f.ring, ego_pose, radius)]
    walkways = [_to_ego(r, ego_pose) for r in layout.walkways.values() if _near(r, ego_pose, radius)]
    curbs = [_to_ego(c, ego_pose) for c in layout.curbs if _near(c, ego_pose, radius)]
    markings = [f[0] for f in flats if f[3] == 2]
    yaw = sun_azimuth - ego_pose[2]
    sun = np.array([np.cos(yaw) * np.cos(sun_elevation), np.sin(yaw) * np.cos(sun_elevation), np.sin(sun_elevation)])
    return FrameGeometry(prisms, flats, walkways, curbs, markings, sun)


__all__ = ["COLOR_CURB", "COLOR_SIDEWALK", "CURB_HEIGHT", "FrameGeometry", "PackedPrisms", "StaticScenery",
           "agent_prisms", "frame_geometry"]
