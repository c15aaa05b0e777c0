"""Goal-point DAC labels: GoalFlow's "shadow vehicle" test on the goal vocabulary. No I/O.

GoalFlow (run_dac_score.py + pdm_score.dac_score + PDMScorer.score_dac) places the Pacifica footprint at each
vocabulary pose (the rear axle at the pose), and labels it 1 when all four corners lie inside PDM's drivable area
(roadblocks, intersections, carparks), else 0. Only that last state is checked; no simulation.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.map_types import MapPatch
from goalflow_core.errors import InvalidParameter
from goalflow_core.geometry import ego_corners


def drivable_area_of(map_patch: MapPatch) -> BaseGeometry:
    """PDM's drivable polygon of a patch: its `drivable_area`, else union(roadblocks, intersections, carparks)."""
    if map_patch.drivable_area is not None:
        return map_patch.drivable_area
    parts = [*map_patch.roadblocks.values(), *map_patch.intersections.values(), *map_patch.carparks.values()]
    return shapely.union_all(parts) if parts else shapely.Polygon()


def goal_dac_labels(goal_poses: np.ndarray, drivable: BaseGeometry | MapPatch) -> np.ndarray:
    """(N,) float64 labels in {0, 1} for goal poses (N, 3) (x, y, heading) in the ego frame of `drivable`.

    Args:
        goal_poses: rear-axle poses, e.g. the 8192-point vocabulary.
        drivable: the drivable polygon (ego frame) or a MapPatch to take it from.
    """
    poses = np.asarray(goal_poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise InvalidParameter(f"goal poses must be (N, 3) (x, y, heading), got shape {poses.shape}")
    area = drivable_area_of(drivable) if isinstance(drivable, MapPatch) else drivable
    if area.is_empty:
        return np.zeros(len(poses))
    shapely.prepare(area)
    corners = ego_corners(poses)  # (N, 4, 2)
    inside = shapely.contains_xy(area, corners[..., 0], corners[..., 1])
    return inside.all(axis=1).astype(np.float64)
