"""Pure polyline math for the procedural world: arc length, offsets, interpolation, projection, curves.

A polyline is an (N, 2) float64 array of points in a planar metric frame. Headings are radians CCW from +x.
"""

from __future__ import annotations

import numpy as np

from goalflow_core.geometry import wrap_angle


def cumulative_length(points: np.ndarray) -> np.ndarray:
    """(N,) arc length at each vertex of an (N, 2) polyline, starting at 0."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, step: float) -> np.ndarray:
    """The polyline resampled at (about) uniform arc-length `step`, keeping both end points."""
    cum = cumulative_length(points)
    n = max(int(np.ceil(cum[-1] / step)), 1)
    s = np.linspace(0.0, cum[-1], n + 1)
    return np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], axis=1)


def vertex_headings(points: np.ndarray) -> np.ndarray:
    """(N,) tangent heading at each vertex (central differences, one-sided at the ends)."""
    d = np.gradient(points, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def left_normals(points: np.ndarray) -> np.ndarray:
    """(N, 2) unit normals pointing to the left of the driving direction."""
    h = vertex_headings(points)
    return np.stack([-np.sin(h), np.cos(h)], axis=1)


def offset(points: np.ndarray, distance: float | np.ndarray) -> np.ndarray:
    """The polyline shifted `distance` metres to its left (negative: right); `distance` may be per vertex (N,)."""
    d = np.asarray(distance, dtype=np.float64)
    return points + left_normals(points) * (d[..., None] if d.ndim else d)


def interpolate_pose(points: np.ndarray, cum: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """(..., 3) (x, y, heading) at arc lengths `s` (clipped to the polyline), linear between vertices."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, cum[-1])
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
    seg_len = np.maximum(cum[idx + 1] - cum[idx], 1e-9)
    t = (s - cum[idx]) / seg_len
    p0, p1 = points[idx], points[idx + 1]
    xy = p0 + (p1 - p0) * t[..., None]
    heading = np.arctan2(p1[..., 1] - p0[..., 1], p1[..., 0] - p0[..., 0])
    return np.concatenate([xy, heading[..., None]], axis=-1)


def project(points: np.ndarray, cum: np.ndarray, query: np.ndarray,
            s_range: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project (M, 2) query points onto the polyline.

    Returns (s, d): (M,) arc length of the closest point and (M,) signed lateral offset (left positive).
    `s_range` restricts the search to segments overlapping [s_min, s_max] (paths that come back on themselves).
    """
    query = np.atleast_2d(np.asarray(query, dtype=np.float64))
    i0, i1 = 0, len(points) - 1
    if s_range is not None:
        i0 = min(max(int(np.searchsorted(cum, s_range[0], side="right")) - 1, 0), len(points) - 2)
        i1 = max(min(int(np.searchsorted(cum, s_range[1])) + 1, len(points) - 1), i0 + 1)
    a, b = points[i0:i1], points[i0 + 1 : i1 + 1]
    seg_lo = cum[i0:i1]
    ab = b - a
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    ap = query[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("mki,ki->mk", ap, ab) / len2, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    dist2 = np.sum((query[:, None, :] - closest) ** 2, axis=-1)
    k = np.argmin(dist2, axis=1)
    rows = np.arange(len(query))
    s = seg_lo[k] + t[rows, k] * np.sqrt(len2[k])
    cross = ab[k, 0] * ap[rows, k, 1] - ab[k, 1] * ap[rows, k, 0]
    d = np.sign(cross) * np.sqrt(dist2[rows, k])
    return s, d


def hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, n: int = 24,
            tangent_scale: float = 1.0) -> np.ndarray:
    """(n, 2) cubic Hermite curve from pose (p0, h0) to (p1, h1); tangent length = scale * chord."""
    chord = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
    m0 = tangent_scale * chord * np.array([np.cos(h0), np.sin(h0)])
    m1 = tangent_scale * chord * np.array([np.cos(h1), np.sin(h1)])
    t = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1


def arc(start: np.ndarray, heading: float, radius: float, angle: float, step: float = 2.0) -> np.ndarray:
    """Points of a circular arc starting at `start` with `heading`; angle > 0 turns left, < 0 right."""
    n = max(int(np.ceil(abs(angle) * radius / step)), 2)
    sign = np.sign(angle)
    center = start + sign * radius * np.array([-np.sin(heading), np.cos(heading)])
    phi0 = heading - sign * np.pi / 2
    phis = phi0 + np.linspace(0.0, angle, n + 1)
    return center + radius * np.stack([np.cos(phis), np.sin(phis)], axis=1)


def straight(start: np.ndarray, heading: float, length: float, step: float = 2.0) -> np.ndarray:
    """Points of a straight segment."""
    n = max(int(np.ceil(length / step)), 1)
    s = np.linspace(0.0, length, n + 1)[:, None]
    return np.asarray(start) + s * np.array([np.cos(heading), np.sin(heading)])


def concat(*parts: np.ndarray) -> np.ndarray:
    """Concatenate polylines, dropping a duplicated joint vertex."""
    out = [parts[0]]
    for part in parts[1:]:
        if np.linalg.norm(part[0] - out[-1][-1]) < 1e-6:
            part = part[1:]
        out.append(part)
    return np.concatenate(out, axis=0)


def curvature(points: np.ndarray) -> np.ndarray:
    """(N,) signed curvature (1/m, left positive) from heading change per arc length."""
    cum = cumulative_length(points)
    h = np.unwrap(vertex_headings(points))
    ds = np.gradient(cum)
    return np.gradient(h) / np.maximum(ds, 1e-6)


def strip_polygon(points: np.ndarray, left: float, right: float) -> np.ndarray:
    """(2N, 2) polygon ring of the band between lateral offsets `right` < `left` of the polyline, CCW."""
    lo = offset(points, right)
    hi = offset(points, left)
    return np.concatenate([lo, hi[::-1]], axis=0)


def heading_difference(h_from: float, h_to: float) -> float:
    """Signed smallest rotation from h_from to h_to, in (-pi, pi]."""
    return float(wrap_angle(h_to - h_from))


def smoothstep5(t: np.ndarray) -> np.ndarray:
    """Quintic smoothstep 0 -> 1 with zero first and second derivatives at both ends (lane-change profile)."""
    t = np.clip(t, 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t**2)
