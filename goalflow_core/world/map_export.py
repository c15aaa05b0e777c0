"""Layouts -> nuPlan GPKG layers (geometry in the projected CRS + every column nuplan-devkit's map API reads).

What nuplan-devkit 1.2 (`nuplan/common/maps/nuplan_map/`, GPKGMapsDB) reads, and this module writes:
- every layer: `fid` (the GPKG primary key; GPKGMapsDB mirrors it as a string index and a "fid" column);
- lanes_polygons: lane_fid (== fid; NuPlanMap.get_map_object(id, LANE) tests `int(id) in lane_fid`), lane_group_fid
  (the roadblock; roadblock.interior_edges), lane_index (0 = leftmost; adjacent_edges / is_left_of),
  left_boundary_fid / right_boundary_fid (-> boundaries.fid), speed_limit_mps;
- lane_connectors: exit_lane_fid = the *incoming* lane (the lane the connector is entered from) and entry_lane_fid =
  the *outgoing* lane (lane_connector.py incoming_edges / outgoing_edges; lane.py: a lane's outgoing edges are the
  connectors whose exit_lane_fid is the lane), lane_group_connector_fid, speed_limit_mps,
  traffic_light_stop_line_fids (comma-separated stop_polygons fids, "" when none: has_traffic_lights is its
  truthiness), intersection_fid (nuplan_db_orm ego_pose's vector map selects connectors by it);
- gen_lane_connectors_scaled_width_polygons: lane_connector_fid (the connector's polygon), left/right_boundary_fid;
- baseline_paths: lane_fid or lane_connector_fid (floats, NULL for the other kind, as in nuPlan's files), path_type_fid;
- lane_groups_polygons: left/right_boundary_fid, from_edge_fid / to_edge_fid (here boundaries across its start / end);
- lane_group_connectors: from_lane_group_fid / to_lane_group_fid (a roadblock's incoming edges are the connectors
  whose to_lane_group_fid is it, its outgoing edges those whose from_lane_group_fid is it), intersection_fid;
- boundaries: boundary_type_fid, boundary_segment_fids; intersections: intersection_type_fid;
- stop_polygons: stop_polygon_type_fid (StopLineType); carpark_areas: heading; crosswalks / walkways: geometry only.
Every join column above is written as a non-NULL integer that names an existing row: devkit turns ids into strings
with `str(value)` and looks them up by string, so a float (or an integer column with a NULL, which pyogrio reads as
float) would turn "12" into "12.0" and fail the lookup.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from goalflow_core.data.map_types import (
    ALL_LAYERS,
    LAYER_BASELINE_PATHS,
    LAYER_BOUNDARIES,
    LAYER_CARPARKS,
    LAYER_CROSSWALKS,
    LAYER_DUBINS_NODES,
    LAYER_GENERIC_DRIVABLE,
    LAYER_INTERSECTIONS,
    LAYER_LANE_CONNECTOR_POLYGONS,
    LAYER_LANE_CONNECTORS,
    LAYER_LANES,
    LAYER_ROAD_SEGMENTS,
    LAYER_ROADBLOCK_CONNECTORS,
    LAYER_ROADBLOCKS,
    LAYER_STOP_POLYGONS,
    LAYER_TRAFFIC_LIGHTS,
    LAYER_WALKWAYS,
)
from goalflow_core.world import polyline as pl
from goalflow_core.world.layouts import Lane, Layout

STOP_POLYGON_TRAFFIC_LIGHT = 2  # nuPlan StopLineType.TRAFFIC_LIGHT
INTERSECTION_TRAFFIC_LIGHT, INTERSECTION_UNSIGNALISED = 1, 2  # nuPlan IntersectionType TRAFFIC_LIGHT, STOP_SIGN
# boundary_type_fid values of our own (nuplan-devkit reads none): lane edges, roadblock start / end edges, the world's
# road edges and dividers.
BOUNDARY_LANE, BOUNDARY_EDGE, BOUNDARY_ROAD = 0, 1, 2

Features = dict[str, list[tuple[Any, dict[str, Any]]]]


def _poly(ring: np.ndarray) -> Polygon:
    return Polygon(np.asarray(ring, dtype=np.float64)).buffer(0)


def max_id(layouts: list[Layout]) -> int:
    ids = [0]
    for lay in layouts:
        for table in (lay.lanes, lay.roadblocks, lay.intersections, lay.crosswalks, lay.walkways, lay.road_segments,
                      lay.generic_drivable, lay.carparks, lay.stop_lines, lay.boundaries):
            ids.extend(table.keys())
    return max(ids)


def _line(points: np.ndarray) -> LineString:
    return LineString(np.asarray(points, dtype=np.float64))


def map_layers(layouts: list[Layout]) -> Features:
    """Every GPKG layer of ALL_LAYERS for `layouts` (one city map), geometries in the projected CRS (metres)."""
    out: Features = {name: [] for name in ALL_LAYERS}
    next_id = max_id(layouts) + 1

    def new_id() -> int:
        nonlocal next_id
        next_id += 1
        return next_id - 1

    def boundary(points: np.ndarray, kind: int) -> int:
        fid = new_id()
        out[LAYER_BOUNDARIES].append((_line(points), {"fid": fid, "boundary_type_fid": kind,
                                                      "boundary_segment_fids": str(fid)}))
        return fid

    for lay in layouts:
        stop_by_lane = {lane_id: fid for fid, (_, lane_id) in lay.stop_lines.items()}
        lane_bounds = _lane_boundaries(lay, boundary)
        for rb in lay.roadblocks.values():
            if rb.is_connector:
                out[LAYER_ROADBLOCK_CONNECTORS].append((_poly(rb.polygon), {
                    "fid": rb.id, "from_lane_group_fid": rb.from_ids[0], "to_lane_group_fid": rb.to_ids[0],
                    "intersection_fid": rb.intersection_id}))
                continue
            ordered = sorted(lay.lanes_of(rb.id), key=lambda lane: lane.lane_index)
            left, right = lane_bounds[ordered[0].id][0], lane_bounds[ordered[-1].id][1]
            left_line, right_line = _offset_edges(ordered[0])[0], _offset_edges(ordered[-1])[1]
            out[LAYER_ROADBLOCKS].append((_poly(rb.polygon), {
                "fid": rb.id, "left_boundary_fid": left, "right_boundary_fid": right,
                "from_edge_fid": boundary(np.stack([left_line[0], right_line[0]]), BOUNDARY_EDGE),
                "to_edge_fid": boundary(np.stack([left_line[-1], right_line[-1]]), BOUNDARY_EDGE)}))
        for lane in lay.lanes.values():
            left_fid, right_fid = lane_bounds[lane.id]
            if lane.is_connector:
                incoming = lay.lanes[lane.entry_lane_id] if lane.entry_lane_id is not None else None
                stop_fid = stop_by_lane.get(incoming.id) if incoming is not None else None
                out[LAYER_LANE_CONNECTORS].append((_line(lane.centerline), {
                    # nuPlan names the columns from the lanes' side: exit_lane_fid is the lane the connector is
                    # driven from (the world's entry_lane_id), entry_lane_fid the lane it leads into.
                    "fid": lane.id, "exit_lane_fid": lane.entry_lane_id, "entry_lane_fid": lane.exit_lane_id,
                    "lane_group_connector_fid": lane.roadblock_id,
                    "intersection_fid": lay.roadblocks[lane.roadblock_id].intersection_id,
                    "speed_limit_mps": lane.speed_limit_mps,
                    "traffic_light_stop_line_fids": "" if stop_fid is None else str(stop_fid), "turn_type": lane.turn}))
                out[LAYER_LANE_CONNECTOR_POLYGONS].append((lane.polygon, {
                    "fid": new_id(), "lane_connector_fid": lane.id, "left_boundary_fid": left_fid,
                    "right_boundary_fid": right_fid}))
                out[LAYER_BASELINE_PATHS].append((_line(lane.centerline), {
                    "fid": new_id(), "lane_fid": None, "lane_connector_fid": float(lane.id), "path_type_fid": 0}))
            else:
                out[LAYER_LANES].append((lane.polygon, {
                    "fid": lane.id, "lane_fid": lane.id, "lane_group_fid": lane.roadblock_id,
                    "lane_index": lane.lane_index, "speed_limit_mps": lane.speed_limit_mps,
                    "left_boundary_fid": left_fid, "right_boundary_fid": right_fid}))
                out[LAYER_BASELINE_PATHS].append((_line(lane.centerline), {
                    "fid": new_id(), "lane_fid": float(lane.id), "lane_connector_fid": None, "path_type_fid": 0}))
                for s in np.arange(0.0, lane.length, 10.0):
                    x, y, h = pl.interpolate_pose(lane.centerline, lane.cum, s)
                    out[LAYER_DUBINS_NODES].append((Point(x, y), {"fid": new_id(), "lane_fid": lane.id,
                                                                   "heading": float(h)}))
        for fid, ring in lay.intersections.items():
            kind = INTERSECTION_TRAFFIC_LIGHT if lay.signal_phases else INTERSECTION_UNSIGNALISED
            out[LAYER_INTERSECTIONS].append((_poly(ring), {"fid": fid, "intersection_type_fid": kind}))
        for fid, ring in lay.crosswalks.items():
            out[LAYER_CROSSWALKS].append((_poly(ring), {"fid": fid}))
        for fid, ring in lay.walkways.items():
            out[LAYER_WALKWAYS].append((_poly(ring), {"fid": fid}))
        for fid, ring in lay.road_segments.items():
            out[LAYER_ROAD_SEGMENTS].append((_poly(ring), {"fid": fid}))
        for fid, ring in lay.generic_drivable.items():
            out[LAYER_GENERIC_DRIVABLE].append((_poly(ring), {"fid": fid}))
        for fid, (ring, heading) in lay.carparks.items():
            out[LAYER_CARPARKS].append((_poly(ring), {"fid": fid, "heading": float(heading)}))
        for fid, (ring, lane_id) in lay.stop_lines.items():
            out[LAYER_STOP_POLYGONS].append((_poly(ring), {"fid": fid, "stop_polygon_type_fid":
                                                            STOP_POLYGON_TRAFFIC_LIGHT, "lane_fid": lane_id}))
            for lane in lay.lanes.values():
                if lane.is_connector and lane.entry_lane_id == lane_id:
                    centre = _poly(ring).centroid
                    out[LAYER_TRAFFIC_LIGHTS].append((Point(centre.x, centre.y), {
                        "fid": new_id(), "lane_connector_fid": lane.id, "stop_polygon_fid": fid}))
        for fid, line in lay.boundaries.items():
            out[LAYER_BOUNDARIES].append((_line(line), {"fid": fid, "boundary_type_fid": BOUNDARY_ROAD,
                                                        "boundary_segment_fids": str(fid)}))
    return out


def _offset_edges(lane: Lane) -> tuple[np.ndarray, np.ndarray]:
    """(left edge, right edge) of a lane: its centerline shifted by +-width/2, in driving direction."""
    return pl.offset(lane.centerline, lane.width / 2), pl.offset(lane.centerline, -lane.width / 2)


def _lane_boundaries(lay: Layout, boundary: Callable[[np.ndarray, int], int]) -> dict[int, tuple[int, int]]:
    """Lane / connector id -> (left boundary fid, right boundary fid), the boundaries written through `boundary`.

    Neighbouring lanes of one roadblock share the line between them (nuPlan's lanes do): a lane's left boundary is
    its left neighbour's right boundary. Connectors get their own pair.
    """
    out: dict[int, tuple[int, int]] = {}
    for lane in sorted(lay.lanes.values(), key=lambda lane: (lane.roadblock_id, lane.lane_index, lane.id)):
        left_line, right_line = _offset_edges(lane)
        neighbour = lane.left_neighbor if not lane.is_connector else None
        shared = neighbour is not None and neighbour in out
        left = out[neighbour][1] if shared else boundary(left_line, BOUNDARY_LANE)  # type: ignore[index]
        out[lane.id] = (left, boundary(right_line, BOUNDARY_LANE))
    return out
