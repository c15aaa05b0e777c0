"""The route centerline that ego progress (EP) is measured along. Pure functions over a MapPatch.

NAVSIM measures progress along PDM's centerline: a Dijkstra path over the route lanes starting at the ego's lane,
after route correction (abstract_pdm_planner._get_discrete_centerline). This module builds a lightweight
stand-in, documented as the EP reference in every score:

1. candidate lanes = lanes and lane connectors of the route roadblocks (all lanes when the patch has no route);
2. start lane = the candidate whose baseline is nearest to the ego box centre among those heading within 90 deg
   of the ego (lanes whose polygon contains the centre first);
3. follow successors: a lane continues into the connectors that enter from it, a connector into its exit lane;
   on-route successors are preferred, then the one whose start heading turns least; stop at a loop, a dead end,
   or `max_length_m`;
4. chain the baselines into one LineString (duplicate joints dropped).
Without any lane the reference is the current ego x-axis (a straight line from (-1000, 0) to (1000, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from goalflow_core.data.map_types import LaneElement, MapPatch
from goalflow_core.geometry import EGO_REAR_AXLE_TO_CENTER, wrap_angle

CENTERLINE_ROUTE_LANES = "route-lane baselines chained from the ego's lane along connectors"
CENTERLINE_ALL_LANES = "lane baselines (no route in the patch) chained from the ego's lane along connectors"
CENTERLINE_EGO_AXIS = "current ego x-axis (no lanes in the map patch)"
CENTERLINE_GIVEN = "centerline given by the caller"


@dataclass(frozen=True)
class RouteCenterline:
    """The EP reference line in the current ego frame.

    Attributes:
        line: the centerline (metres, ego frame), in driving direction.
        lane_ids: lane / connector ids chained, in order ("" entries never occur; empty for the ego axis).
        description: how it was built (one of the CENTERLINE_* strings).
    """

    line: LineString
    lane_ids: tuple[str, ...]
    description: str


def _heading_at(line: LineString, distance: float) -> float:
    a = line.interpolate(max(distance - 0.5, 0.0))
    b = line.interpolate(min(distance + 0.5, line.length))
    return float(np.arctan2(b.y - a.y, b.x - a.x))


def _start_heading(line: LineString) -> float:
    return _heading_at(line, 0.0)


def _end_heading(line: LineString) -> float:
    return _heading_at(line, line.length)


def _pick_start_lane(lanes: list[LaneElement], center: Point) -> LaneElement | None:
    best: tuple[int, float] | None = None
    chosen = None
    for lane in lanes:
        if lane.baseline is None or lane.baseline.is_empty or lane.baseline.length <= 0:
            continue
        s = lane.baseline.project(center)
        if abs(float(wrap_angle(_heading_at(lane.baseline, s)))) >= np.pi / 2:
            continue
        key = (0 if lane.polygon is not None and lane.polygon.contains(center) else 1,
               float(lane.baseline.distance(center)))
        if best is None or key < best:
            best, chosen = key, lane
    return chosen


def build_route_centerline(map_patch: MapPatch, max_length_m: float = 300.0) -> RouteCenterline:
    """The EP reference line for a patch in the current ego frame (see the module docstring)."""
    route_lanes = map_patch.route_lanes()
    candidates = route_lanes if route_lanes else list(map_patch.lanes)
    description = CENTERLINE_ROUTE_LANES if route_lanes else CENTERLINE_ALL_LANES
    center = Point(EGO_REAR_AXLE_TO_CENTER, 0.0)
    start = _pick_start_lane(candidates, center)
    if start is None:
        return RouteCenterline(LineString([(-1000.0, 0.0), (1000.0, 0.0)]), (), CENTERLINE_EGO_AXIS)
    route = set(map_patch.route_roadblock_ids)
    by_id = {lane.id: lane for lane in map_patch.lanes}
    lane_successors = map_patch.lane_successors()

    chain = [start]
    length = start.baseline.length
    visited = {start.id}
    current = start
    while length < max_length_m:
        successors = [by_id[i] for i in lane_successors[current.id]]
        successors = [s for s in successors if s.id not in visited and s.baseline is not None
                      and not s.baseline.is_empty]
        if not successors:
            break
        end_heading = _end_heading(current.baseline)
        successors.sort(key=lambda s: (s.roadblock_id not in route,
                                       abs(float(wrap_angle(_start_heading(s.baseline) - end_heading)))))
        current = successors[0]
        chain.append(current)
        visited.add(current.id)
        length += current.baseline.length

    coords: list[tuple[float, float]] = []
    for lane in chain:
        for xy in np.asarray(lane.baseline.coords)[:, :2]:
            point = (float(xy[0]), float(xy[1]))
            if not coords or np.hypot(point[0] - coords[-1][0], point[1] - coords[-1][1]) > 1e-6:
                coords.append(point)
    if len(coords) < 2:
        return RouteCenterline(LineString([(-1000.0, 0.0), (1000.0, 0.0)]), (), CENTERLINE_EGO_AXIS)
    return RouteCenterline(LineString(coords), tuple(lane.id for lane in chain), description)


def progress_along(line: LineString, start_xy: np.ndarray, end_xy: np.ndarray) -> np.ndarray:
    """Raw progress (M,) = project(end) - project(start) along `line`, clipped at 0 (NAVSIM's EP raw)."""
    start = shapely.line_locate_point(line, shapely.points(np.asarray(start_xy, dtype=np.float64)))
    end = shapely.line_locate_point(line, shapely.points(np.asarray(end_xy, dtype=np.float64)))
    return np.clip(np.asarray(end, dtype=np.float64) - np.asarray(start, dtype=np.float64), 0.0, None)
