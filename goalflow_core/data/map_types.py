"""Map data as the rest of the code sees it: a patch of a nuPlan map around a pose, in that pose's ego frame.

All geometries are shapely 2 objects in the ego frame of the query pose (rear axle, x forward, y left), metres.
Ids are GPKG fids as strings (nuPlan's convention); `roadblock_id` of a lane is its `lane_group_fid`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

# nuPlan GPKG layer names (py123d's NUPLAN_MAP_GPKG_LAYERS, nuplan_map.py).
LAYER_LANES = "lanes_polygons"
LAYER_ROADBLOCKS = "lane_groups_polygons"
LAYER_ROADBLOCK_CONNECTORS = "lane_group_connectors"
LAYER_LANE_CONNECTORS = "lane_connectors"
LAYER_LANE_CONNECTOR_POLYGONS = "gen_lane_connectors_scaled_width_polygons"
LAYER_BASELINE_PATHS = "baseline_paths"
LAYER_INTERSECTIONS = "intersections"
LAYER_CROSSWALKS = "crosswalks"
LAYER_WALKWAYS = "walkways"
LAYER_CARPARKS = "carpark_areas"
LAYER_ROAD_SEGMENTS = "road_segments"
LAYER_GENERIC_DRIVABLE = "generic_drivable_areas"
LAYER_BOUNDARIES = "boundaries"
LAYER_STOP_POLYGONS = "stop_polygons"
LAYER_TRAFFIC_LIGHTS = "traffic_lights"
LAYER_DUBINS_NODES = "dubins_nodes"
ALL_LAYERS: tuple[str, ...] = (
    LAYER_BASELINE_PATHS, LAYER_CARPARKS, LAYER_GENERIC_DRIVABLE, LAYER_DUBINS_NODES, LAYER_LANE_CONNECTORS,
    LAYER_INTERSECTIONS, LAYER_BOUNDARIES, LAYER_CROSSWALKS, LAYER_LANES, LAYER_ROADBLOCK_CONNECTORS,
    LAYER_ROADBLOCKS, LAYER_ROAD_SEGMENTS, LAYER_STOP_POLYGONS, LAYER_TRAFFIC_LIGHTS, LAYER_WALKWAYS,
    LAYER_LANE_CONNECTOR_POLYGONS,
)


@dataclass(frozen=True)
class LaneElement:
    """A lane or a lane connector.

    Attributes:
        id: fid of the lane (`lanes_polygons`) or connector (`lane_connectors`).
        roadblock_id: the lane's `lane_group_fid`, or the connector's `lane_group_connector_fid`.
        polygon: the lane area (connectors: `gen_lane_connectors_scaled_width_polygons`).
        baseline: the centerline from `baseline_paths`, in driving direction.
        is_connector: True for lane connectors (inside junctions).
        incoming_lane_id: for connectors, the lane driven *from* into the connector ("" for lanes). nuPlan stores it in
            `lane_connectors.exit_lane_fid` (the lane the vehicle exits to enter the connector): nuplan-devkit's
            NuPlanLaneConnector.incoming_edges reads `exit_lane_fid`.
        outgoing_lane_id: for connectors, the lane driven *into* after the connector ("" for lanes); nuPlan's
            `lane_connectors.entry_lane_fid` (NuPlanLaneConnector.outgoing_edges). Consistently, a lane's outgoing
            edges are the connectors whose `exit_lane_fid` is the lane, its incoming ones those whose
            `entry_lane_fid` is the lane (nuplan_map/lane.py).
        speed_limit_mps: may be NaN.
    """

    id: str
    roadblock_id: str
    polygon: Polygon
    baseline: LineString
    is_connector: bool = False
    incoming_lane_id: str = ""
    outgoing_lane_id: str = ""
    speed_limit_mps: float = float("nan")


@dataclass(frozen=True)
class MapPatch:
    """Map objects whose geometry intersects the box pose ± radius, in the ego frame of that pose.

    Attributes:
        location: the map location (city).
        radius: half side of the query box, metres.
        roadblocks: fid -> roadblock polygon (`lane_groups_polygons`).
        roadblock_connectors: fid -> polygon (`lane_group_connectors`).
        intersections / carparks / crosswalks / walkways: fid -> polygon.
        lanes: the lanes and lane connectors, with baselines: the interior edges of `roadblocks` (lanes with that
            `lane_group_fid`) and of `roadblock_connectors` (connectors with that `lane_group_connector_fid`), which
            is what NAVSIM's PDMDrivableMap stores as LANE / LANE_CONNECTOR polygons.
        drivable_area: PDM's drivable area = union(roadblocks, intersections, carparks). NAVSIM's DAC calls a
            corner off-road when it lies in none of the ROADBLOCK, INTERSECTION, CARPARK_AREA polygons
            (pdm_scorer._calculate_ego_area); roadblock connectors, lanes, road_segments and
            generic_drivable_areas do not count (nuPlan's own DRIVABLE_AREA layer is not used by PDM). The union
            differs from "in one of them" only for points exactly on a shared edge.
        route_roadblock_ids: the ids asked for as route, in route order, that are present in this patch.
        roadblock_edges: roadblock or roadblock-connector fid -> (incoming ids, outgoing ids), for every roadblock
            and roadblock connector in the patch, as nuplan-devkit builds the roadblock graph: a roadblock's
            incoming edges are the lane_group_connectors whose `to_lane_group_fid` is it and its outgoing edges those
            whose `from_lane_group_fid` is it (nuplan_map/roadblock.py); a roadblock connector's incoming edge is its
            `from_lane_group_fid`, its outgoing edge its `to_lane_group_fid` (roadblock_connector.py). Ids are
            searched over the whole map, so a neighbour may lie outside the patch. Sorted by fid (numeric first).
    """

    location: str
    radius: float
    roadblocks: dict[str, Polygon] = field(default_factory=dict)
    roadblock_connectors: dict[str, Polygon] = field(default_factory=dict)
    intersections: dict[str, Polygon] = field(default_factory=dict)
    carparks: dict[str, Polygon] = field(default_factory=dict)
    crosswalks: dict[str, Polygon] = field(default_factory=dict)
    walkways: dict[str, Polygon] = field(default_factory=dict)
    lanes: tuple[LaneElement, ...] = ()
    drivable_area: BaseGeometry | None = None
    route_roadblock_ids: tuple[str, ...] = ()
    roadblock_edges: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = field(default_factory=dict)

    def lane_successors(self) -> dict[str, tuple[str, ...]]:
        """Lane / connector id -> the ids of its lane-graph successors in the patch (nuplan-devkit's rule), in
        patch order: a lane continues into the connectors whose incoming lane (`exit_lane_fid`) is it, a connector
        into its outgoing lane (`entry_lane_fid`)."""
        lane_ids = {lane.id for lane in self.lanes if not lane.is_connector}
        connectors_from: dict[str, list[str]] = {}
        for lane in self.lanes:
            if lane.is_connector and lane.incoming_lane_id:
                connectors_from.setdefault(lane.incoming_lane_id, []).append(lane.id)
        return {lane.id: ((lane.outgoing_lane_id,) if lane.outgoing_lane_id in lane_ids else ()) if lane.is_connector
                else tuple(connectors_from.get(lane.id, ())) for lane in self.lanes}

    def outgoing_edges(self, lane_id: str) -> list[LaneElement]:
        """The lane-graph successors of lane or connector `lane_id` that are in the patch (`lane_successors`)."""
        by_id = {lane.id: lane for lane in self.lanes}
        return [by_id[i] for i in self.lane_successors().get(lane_id, ())]

    def incoming_edges(self, lane_id: str) -> list[LaneElement]:
        """The lane-graph predecessors of `lane_id` in the patch: connectors whose outgoing lane is it, or a
        connector's incoming lane."""
        by_id = {lane.id: lane for lane in self.lanes}
        lane = by_id.get(lane_id)
        if lane is None:
            return []
        if lane.is_connector:
            source = by_id.get(lane.incoming_lane_id)
            return [source] if source is not None and not source.is_connector else []
        return [c for c in self.lanes if c.is_connector and c.outgoing_lane_id == lane_id]

    def route_lanes(self) -> list[LaneElement]:
        """Lanes and connectors whose roadblock is on the route."""
        route = set(self.route_roadblock_ids)
        return [lane for lane in self.lanes if lane.roadblock_id in route]


MAP_LOCATION_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}


def canonical_map_location(name: str) -> str:
    """nuPlan map location of a log's `map_location` (NavSimScenario maps the alias "las_vegas")."""
    return MAP_LOCATION_ALIASES.get(name, name)


class MapSource(Protocol):
    """What a scene needs of a city map (`nuplan_map.CityMap` is the implementation): patches around a pose."""

    location: str

    def query(
        self, pose_global: np.ndarray, radius: float = 64.0, route_roadblock_ids: Sequence[str] = ()
    ) -> MapPatch:
        """Map objects around `pose_global` (3,) = (x, y, heading) in the city frame, in that pose's ego frame."""
        ...
