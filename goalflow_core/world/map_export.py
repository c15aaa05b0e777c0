"""Layouts -> nuPlan GPKG layers (geometry in the projected CRS + the columns nuPlan's map API reads).

Column names follow nuPlan (navsim_format.md §4.1): lanes_polygons.lane_group_fid / lane_index / speed_limit_mps,
lane_connectors.exit_lane_fid (incoming lane) / entry_lane_fid (outgoing lane) / lane_group_connector_fid,
baseline_paths.lane_fid or lane_connector_fid (floats, None for the other kind),
lane_group_connectors.from/to_lane_group_fid / intersection_fid,
gen_lane_connectors_scaled_width_polygons.lane_connector_fid, carpark_areas.heading.
"""

from __future__ import annotations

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
from goalflow_core.world.layouts import Layout

STOP_POLYGON_TRAFFIC_LIGHT = 2  # nuPlan StopLineType.TRAFFIC_LIGHT
INTERSECTION_TRAFFIC_LIGHT, INTERSECTION_UNSIGNALISED = 1, 2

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


def map_layers(layouts: list[Layout]) -> Features:
    """Every GPKG layer of ALL_LAYERS for `layouts` (one city map), geometries in the projected CRS (metres)."""
    out: Features = {name: [] for name in ALL_LAYERS}
    next_id = max_id(layouts) + 1

    def new_id() -> int:
        nonlocal next_id
        next_id += 1
        return next_id - 1

    for lay in layouts:
        stop_by_lane = {lane_id: fid for fid, (_, lane_id) in lay.stop_lines.items()}
        for rb in lay.roadblocks.values():
            if rb.is_connector:
                out[LAYER_ROADBLOCK_CONNECTORS].append((_poly(rb.polygon), {
                    "fid": rb.id, "from_lane_group_fid": rb.from_ids[0], "to_lane_group_fid": rb.to_ids[0],
                    "intersection_fid": rb.intersection_id}))
            else:
                out[LAYER_ROADBLOCKS].append((_poly(rb.polygon), {
                    "fid": rb.id, "from_edge_fid": None, "to_edge_fid": None, "left_boundary_fid": None,
                    "right_boundary_fid": None}))
        for lane in lay.lanes.values():
            if lane.is_connector:
                entry = lay.lanes[lane.entry_lane_id] if lane.entry_lane_id is not None else None
                stop_fid = stop_by_lane.get(entry.id) if entry is not None else None
                out[LAYER_LANE_CONNECTORS].append((LineString(lane.centerline), {
                    # nuPlan names the columns from the lanes' side: exit_lane_fid is the lane the connector is
                    # driven from (the world's entry_lane_id), entry_lane_fid the lane it leads into.
                    "fid": lane.id, "exit_lane_fid": lane.entry_lane_id, "entry_lane_fid": lane.exit_lane_id,
                    "lane_group_connector_fid": lane.roadblock_id, "speed_limit_mps": lane.speed_limit_mps,
                    "traffic_light_stop_line_fids": "" if stop_fid is None else str(stop_fid), "turn_type": lane.turn}))
                out[LAYER_LANE_CONNECTOR_POLYGONS].append((lane.polygon, {
                    "fid": new_id(), "lane_connector_fid": lane.id}))
                out[LAYER_BASELINE_PATHS].append((LineString(lane.centerline), {
                    "fid": new_id(), "lane_fid": None, "lane_connector_fid": float(lane.id), "path_type_fid": 0}))
            else:
                out[LAYER_LANES].append((lane.polygon, {
                    "fid": lane.id, "lane_group_fid": lane.roadblock_id, "lane_index": lane.lane_index,
                    "speed_limit_mps": lane.speed_limit_mps, "left_boundary_fid": None, "right_boundary_fid": None}))
                out[LAYER_BASELINE_PATHS].append((LineString(lane.centerline), {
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
            out[LAYER_BOUNDARIES].append((LineString(line), {"fid": fid, "boundary_type_fid": 0}))
    return out
