"""NAVSIM v2.2's ego-centre map metrics: lane keeping (LK, new) and driving direction compliance (DDC, which v2.2
computes without intersection points). Pure functions over numpy arrays and shapely geometry, no I/O.

Both read the ego box centre of each of the T = 41 simulated states (rear axle + rear_axle_to_center along the
heading: metrics.states.EgoStates.centers()) and whether it lies in an intersection:
- `is_in_layer(point, INTERSECTION)` (pdm_occupancy_map.PDMDrivableMap) queries the drivable map's STRtree with
  predicate "within": the centre must lie in the interior of one intersection polygon (a point on a boundary, even
  a boundary two polygons share, is in none); `in_intersections` reproduces it;
- LK (pdm_scorer._calculate_lane_keeping): the deviation is shapely's distance from the centre to the PDM-Closed
  centerline (`PDMPath.linestring`); over t = 0 .. 40, a step in an intersection is skipped (the run neither grows
  nor resets), a deviation > 0.5 m grows the run, anything else resets it; LK = 0 once the run reaches
  ceil(2.0 s / 0.1 s) = 20 steps, else 1;
- DDC (pdm_scorer._calculate_driving_direction_compliance): the centre's step length |c_t - c_{t-1}| counts where
  the centre is in no on-route lane (EgoAreaIndex.ONCOMING_TRAFFIC) and not in an intersection; the worst sum over
  the windows [max(0, t - 10), t] gives 1 (< 2 m), 0.5 (< 6 m) or 0. v1.1 has no intersection exception.

Frames: any one frame for centres, polygons and the centerline (NAVSIM works in the global frame, the project in
the current ego frame; distances agree to rounding).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

LANE_KEEPING_DEVIATION_LIMIT_M = 0.5
LANE_KEEPING_HORIZON_S = 2.0
DDC_HORIZON_S = 1.0
DDC_COMPLIANCE_THRESHOLD_M = 2.0
DDC_VIOLATION_THRESHOLD_M = 6.0


def in_intersections(points: np.ndarray, intersections: Sequence[BaseGeometry]) -> np.ndarray:
    """(...) bool: each point (..., 2) lies within (interior, boundary excluded) one of the intersection polygons,
    each tested on its own as NAVSIM's STRtree query does."""
    points = np.asarray(points, dtype=np.float64)
    flat = points.reshape(-1, 2)
    inside = np.zeros(len(flat), dtype=bool)
    polygons = [p for p in intersections if p is not None and not p.is_empty]
    if polygons and len(flat):
        hit = shapely.STRtree(polygons).query(shapely.points(flat), predicate="within")
        inside[hit[0]] = True
    return inside.reshape(points.shape[:-1])


def centerline_deviation(centres: np.ndarray, centerline: BaseGeometry) -> np.ndarray:
    """(M, T) distance in metres from each ego centre (M, T, 2) to the centerline (shapely Point.distance)."""
    centres = np.asarray(centres, dtype=np.float64)
    return shapely.distance(shapely.points(centres.reshape(-1, 2)), centerline).reshape(centres.shape[:-1])


def off_centerline(centres: np.ndarray, centerline: BaseGeometry, limit_m: float) -> np.ndarray:
    """(M, T) bool: the ego centre (M, T, 2) is farther than `limit_m` from the centerline, i.e.
    `centerline_deviation(...) > limit_m`, by GEOS's within-distance test (it stops at the first segment within
    reach: about 6x faster than every distance)."""
    centres = np.asarray(centres, dtype=np.float64)
    near = shapely.dwithin(shapely.points(centres.reshape(-1, 2)), centerline, limit_m)
    return ~near.reshape(centres.shape[:-1])


def lane_keeping_steps_required(horizon_s: float = LANE_KEEPING_HORIZON_S, interval_s: float = 0.1) -> int:
    """Consecutive deviating steps that fail LK: int(ceil(horizon / interval)) (20 at NAVSIM's values)."""
    return int(np.ceil(horizon_s / interval_s))


def lane_keeping_from_deviation(deviation: np.ndarray, in_intersection: np.ndarray,
                                deviation_limit_m: float = LANE_KEEPING_DEVIATION_LIMIT_M,
                                horizon_s: float = LANE_KEEPING_HORIZON_S, interval_s: float = 0.1
                                ) -> tuple[np.ndarray, np.ndarray]:
    """LK (M,) float64 and the failing step (M,) int64 (the step at which the run reached the required length;
    -1 when LK = 1), from the centre deviations (M, T) m and the in-intersection flags (M, T)."""
    deviation = np.atleast_2d(np.asarray(deviation, dtype=np.float64))
    return lane_keeping_from_exceeding(deviation > deviation_limit_m, in_intersection, horizon_s, interval_s)


def lane_keeping_from_exceeding(exceeding: np.ndarray, in_intersection: np.ndarray,
                                horizon_s: float = LANE_KEEPING_HORIZON_S, interval_s: float = 0.1
                                ) -> tuple[np.ndarray, np.ndarray]:
    """`lane_keeping_from_deviation` from the (M, T) flags "deviation over the limit"."""
    exceeding = np.atleast_2d(np.asarray(exceeding, dtype=bool))
    skip = np.broadcast_to(np.asarray(in_intersection, dtype=bool), exceeding.shape)
    required = lane_keeping_steps_required(horizon_s, interval_s)
    m, t = exceeding.shape
    run = np.zeros(m, dtype=np.int64)
    failed_at = np.full(m, -1, dtype=np.int64)
    for step in range(t):
        counted = ~skip[:, step]
        exceeds = exceeding[:, step]
        run = np.where(counted, np.where(exceeds, run + 1, 0), run)
        newly = (failed_at < 0) & counted & (run >= required)
        failed_at[newly] = step
    return np.where(failed_at < 0, 1.0, 0.0), failed_at


def lane_keeping(centres: np.ndarray, centerline: BaseGeometry, intersections: Sequence[BaseGeometry],
                 deviation_limit_m: float = LANE_KEEPING_DEVIATION_LIMIT_M,
                 horizon_s: float = LANE_KEEPING_HORIZON_S, interval_s: float = 0.1,
                 in_intersection: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """LK (M,) and failing step (M,) of ego centres (M, T, 2) against the PDM-Closed centerline, intersection
    polygons from the scoring map (see the module docstring); `in_intersection`: `in_intersections(centres,
    intersections)` when the caller has it already."""
    if in_intersection is None:
        in_intersection = in_intersections(centres, intersections)
    return lane_keeping_from_exceeding(off_centerline(centres, centerline, deviation_limit_m), in_intersection,
                                       horizon_s, interval_s)


def _short_row_sums(values: np.ndarray) -> np.ndarray:
    """Row sums (M,) of values (M, k), k < 16, in numpy's own order for a contiguous row (pairwise_sum: below 8
    elements one running sum from 0; from 8, ((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7)) and then the rest
    one by one), so that a window sum is bitwise what NAVSIM's `.sum(axis=-1)` gives."""
    k = values.shape[1]
    if k >= 16:
        raise ValueError("only windows shorter than 16 steps")
    if k < 8:
        total = np.zeros(values.shape[0])
        for j in range(k):
            total = total + values[:, j]
        return total
    v = values
    total = ((v[:, 0] + v[:, 1]) + (v[:, 2] + v[:, 3])) + ((v[:, 4] + v[:, 5]) + (v[:, 6] + v[:, 7]))
    for j in range(8, k):
        total = total + v[:, j]
    return total


def driving_direction_v2(centres: np.ndarray, oncoming: np.ndarray, in_intersection: np.ndarray,
                         horizon_s: float = DDC_HORIZON_S, interval_s: float = 0.1,
                         compliance_threshold_m: float = DDC_COMPLIANCE_THRESHOLD_M,
                         violation_threshold_m: float = DDC_VIOLATION_THRESHOLD_M
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """v2.2 DDC (M,) in {0, 0.5, 1}, the worst window's end step (M,) (-1 when DDC = 1) and its sum (M,) m.

    centres: (M, T, 2) ego box centres; oncoming: (M, T) the centre in no on-route lane / connector polygon (the
    scorer's ego-area flag); in_intersection: (M, T) the centre within an intersection polygon.
    """
    centres = np.asarray(centres, dtype=np.float64)
    m, t = centres.shape[:2]
    progress = np.zeros((m, t), dtype=np.float64)
    progress[:, 1:] = np.linalg.norm(centres[:, 1:] - centres[:, :-1], axis=-1)
    excluded = ~np.broadcast_to(np.asarray(oncoming, dtype=bool), (m, t)) | np.broadcast_to(
        np.asarray(in_intersection, dtype=bool), (m, t))
    progress[excluded] = 0.0
    horizon = int(horizon_s / interval_s)
    windows = np.stack([_short_row_sums(progress[:, max(0, step - horizon): step + 1]) for step in range(t)], axis=1)
    worst = windows.max(axis=1)
    scores = np.where(worst < compliance_threshold_m, 1.0, np.where(worst < violation_threshold_m, 0.5, 0.0))
    return scores, np.where(scores < 1.0, windows.argmax(axis=1), -1), worst
