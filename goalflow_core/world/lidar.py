"""Vectorised LiDAR ray casting against the ground plane and convex prisms (curbs, sidewalks, buildings, agents).

Every ray of one azimuth column shares the same horizontal direction, so the 2D part (Cyrus-Beck clipping of the
column's ray against each prism footprint) is done once per (column, prism) pair that overlaps in azimuth, and the
rings only intersect the prism's height interval along that 2D segment. Output follows nuPlan's MergedPointCloud:
(N, 6) float32 [x, y, z, intensity, ring, lidar_id] in the ego frame.
"""

from __future__ import annotations

import numpy as np
import shapely

from goalflow_core.world.rig import LidarConfig
from goalflow_core.world.scene import (
    KIND_INDEX,
    KIND_REFLECTIVITY,
    MARKING_REFLECTIVITY,
    ROAD_REFLECTIVITY,
    FrameGeometry,
)

_REFLECTIVITY_BY_INDEX = np.array([KIND_REFLECTIVITY[k] for k in sorted(KIND_INDEX, key=KIND_INDEX.get)])


def column_prism_pairs(vertices: np.ndarray, origin_xy: np.ndarray, azimuths: np.ndarray, max_range: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(column index, prism index) pairs whose azimuth ranges overlap, sorted by column.

    vertices: (P, K, 2) footprints in the sensor's horizontal frame; azimuths: (A,) uniform, starting at -pi.
    """
    rel = vertices - origin_xy
    near = np.linalg.norm(rel, axis=2).min(axis=1) < max_range + 1.0
    idx = np.flatnonzero(near)
    if not len(idx):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ang = np.arctan2(rel[idx, :, 1], rel[idx, :, 0])  # (P', K)
    ref = ang[:, :1]
    unwrapped = ref + np.angle(np.exp(1j * (ang - ref)))  # continuous around the first vertex
    lo, hi = unwrapped.min(axis=1), unwrapped.max(axis=1)
    n_cols = len(azimuths)
    step = 2 * np.pi / n_cols
    c0 = np.floor((lo + np.pi) / step).astype(np.int64) - 1
    c1 = np.ceil((hi + np.pi) / step).astype(np.int64) + 1
    width = np.minimum(c1 - c0 + 1, n_cols)
    prism = np.repeat(idx, width)
    offsets = np.arange(width.sum()) - np.repeat(np.cumsum(width) - width, width)
    col = (np.repeat(c0, width) + offsets) % n_cols
    order = np.argsort(col, kind="stable")
    return col[order], prism[order]


def clip_rays_2d(vertices: np.ndarray, origin_xy: np.ndarray, directions: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Cyrus-Beck: horizontal entry/exit distances (t_in, t_out) of rays origin + t d through convex CCW polygons.

    vertices: (M, K, 2) (padding by a repeated vertex is allowed); directions: (M, 2) unit. t_in > t_out: miss.
    """
    nxt = np.roll(vertices, -1, axis=1)
    edge = nxt - vertices
    normal = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)  # outward for CCW
    num = np.einsum("mki,mki->mk", normal, vertices - origin_xy)
    den = np.einsum("mki,mi->mk", normal, directions)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    entering = den < -1e-12
    exiting = den > 1e-12
    parallel_out = (~entering & ~exiting) & (num < -1e-9)
    t_in = np.where(entering, t, -np.inf).max(axis=1)
    t_out = np.where(exiting, t, np.inf).min(axis=1)
    t_out = np.where(parallel_out.any(axis=1), -np.inf, t_out)
    return t_in, t_out


def cast_lidar(geometry: FrameGeometry, config: LidarConfig, rng: np.random.Generator, ground: bool = True
               ) -> np.ndarray:
    """(N, 6) float32 [x, y, z, intensity, ring, lidar_id] in the ego frame for one sweep of `config`; with
    `ground` False only the rays that hit a prism return (what a box added to a logged cloud adds to it)."""
    origin = np.asarray(config.origin, dtype=np.float64)
    az = config.azimuths()
    el = config.elevations()
    slope = np.tan(el)  # (B,) dz per horizontal metre
    n_b, n_a = len(el), len(az)
    horizontal_max = config.max_range * np.cos(el)  # (B,)

    # Ground plane z = 0.
    with np.errstate(divide="ignore"):
        t_ground = np.where((slope < -1e-6) & ground, origin[2] / -slope, np.inf)
    best_t = np.repeat(t_ground[:, None], n_a, axis=1)  # (B, A) horizontal distance
    best_kind = np.full((n_b, n_a), -1, dtype=np.int64)  # -1 = ground

    prisms = geometry.prisms
    if len(prisms):
        cols, pids = column_prism_pairs(prisms.vertices, origin[:2], az, config.max_range)
        if len(cols):
            dirs = np.stack([np.cos(az[cols]), np.sin(az[cols])], axis=1)
            t_in, t_out = clip_rays_2d(prisms.vertices[pids], origin[:2], dirs)
            ok = (t_out > np.maximum(t_in, 0.0)) & (t_in < config.max_range)
            cols, pids, t_in, t_out = cols[ok], pids[ok], t_in[ok], t_out[ok]
        if len(cols):
            z0 = prisms.z_min[pids] - origin[2]  # (M,)
            z1 = prisms.z_max[pids] - origin[2]
            m = slope[:, None]  # (B, 1)
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = z0[None] / m, z1[None] / m
            flat = np.abs(m) < 1e-9
            lo = np.where(flat, np.where((z0 <= 0) & (z1 >= 0), -np.inf, np.inf), np.minimum(ta, tb))
            hi = np.where(flat, np.inf, np.maximum(ta, tb))
            enter = np.maximum(np.maximum(t_in[None], lo), 0.0)
            leave = np.minimum(t_out[None], hi)
            t_hit = np.where(enter <= leave, enter, np.inf)  # (B, M)
            starts = np.flatnonzero(np.r_[True, cols[1:] != cols[:-1]])
            group_cols = cols[starts]
            t_min = np.minimum.reduceat(t_hit, starts, axis=1)  # (B, G)
            group_of = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(cols)]))
            kind = np.where(t_hit <= t_min[:, group_of], prisms.kinds[pids][None], -1)
            kind_min = np.maximum.reduceat(kind, starts, axis=1)
            closer = t_min < best_t[:, group_cols]
            best_t[:, group_cols] = np.where(closer, t_min, best_t[:, group_cols])
            best_kind[:, group_cols] = np.where(closer, kind_min, best_kind[:, group_cols])

    valid = best_t <= horizontal_max[:, None]
    ring_idx, col_idx = np.nonzero(valid)
    t = best_t[ring_idx, col_idx]
    rng_m = t / np.cos(el[ring_idx]) + rng.normal(0.0, config.range_noise_std, len(t))
    ce = np.cos(el[ring_idx])
    d = np.stack([ce * np.cos(az[col_idx]), ce * np.sin(az[col_idx]), np.sin(el[ring_idx])], axis=1)
    pts = origin + rng_m[:, None] * d
    kinds = best_kind[ring_idx, col_idx]
    refl = np.where(kinds >= 0, _REFLECTIVITY_BY_INDEX[np.maximum(kinds, 0)], ROAD_REFLECTIVITY)
    ground = kinds < 0
    if ground.any() and geometry.markings:
        tree = shapely.STRtree([shapely.Polygon(r) for r in geometry.markings if len(r) >= 3])
        ground_idx = np.flatnonzero(ground)
        hits, _ = tree.query(shapely.points(pts[ground_idx, :2]), predicate="within")
        refl[ground_idx[np.unique(hits)]] = MARKING_REFLECTIVITY
    falloff = 1.0 / (1.0 + (rng_m / 60.0) ** 2)
    intensity = np.clip(refl * falloff * rng.uniform(0.85, 1.15, len(t)), 0.0, 255.0)
    out = np.empty((len(t), 6), dtype=np.float32)
    out[:, :3] = pts
    out[:, 3] = intensity
    out[:, 4] = ring_idx
    out[:, 5] = config.lidar_id
    return out
