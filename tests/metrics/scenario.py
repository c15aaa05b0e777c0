"""A hand-built metrics scene: a real GPKG map (written by write_gpkg_map, read by CityMap) and GT agents.

The map is designed in the ego frame of the current pose and moved to UTM 11N with EGO_POSE_GLOBAL (heading 0.3,
so every frame conversion is exercised). In the ego frame (x forward, y left, metres):

    roadblock "1" (route)     x in [-60, 40], y in [-5.25, 1.75]; lanes 101 (y in [-1.75, 1.75], the ego lane,
                              baseline y = 0) and 102 (y in [-5.25, -1.75], baseline y = -3.5), both eastbound.
    roadblock "2" (oncoming)  x in [-60, 40], y in [1.75, 8.75]; lanes 201, 202, westbound, not on the route.
    intersection "1"          x in [40, 60], y in [-5.25, 8.75]; roadblock connector "900" (route) with lane
                              connectors 500 (101 -> 301, y in [-1.75, 1.75]) and 501 (102 -> 302).
    roadblock "3" (route)     x in [60, 160], y in [-5.25, 1.75]; lanes 301, 302.
Everything else is off-road. The route is ("1", "900", "3").
Agents are given in the current ego frame as constant-velocity boxes; `make_scene` stores them in each frame's
own ego frame as OpenScene does, with the ego logged driving straight at `ego_speed`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Polygon

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.nuplan_map import CityMap
from goalflow_core.data.types import Annotations, EgoState, Frame, Scene, SceneMetadata
from goalflow_core.data.writer import NUPLAN_PROJECTED_CRS, write_gpkg_map
from goalflow_core.geometry import global_to_local, local_to_global, wrap_angle

LOCATION = "us-nv-las-vegas-strip"
MAP_VERSION = "9.12.1817"
EGO_POSE_GLOBAL = np.array([664_100.0, 3_997_050.0, 0.3])
ROUTE = ("1", "900", "3")
NUM_HISTORY = 4
NUM_FUTURE = 10
START_US = 1_620_857_000_000_000


def _box(x0: float, x1: float, y0: float, y1: float) -> Polygon:
    return Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


def _to_global(geom):
    import shapely

    return shapely.transform(geom, lambda xy: local_to_global(
        np.column_stack([xy, np.zeros(len(xy))]), EGO_POSE_GLOBAL)[:, :2])


def map_layers_ego() -> dict[str, list[tuple[object, dict]]]:
    """Layers in the current ego frame (see the module docstring)."""
    lanes, baselines = [], []
    fid = 1

    def lane(lane_id: int, group: int, x0: float, x1: float, y0: float, y1: float, eastbound: bool) -> None:
        nonlocal fid
        lanes.append((_box(x0, x1, y0, y1), {"fid": lane_id, "lane_fid": lane_id, "lane_group_fid": group,
                                             "lane_index": 0, "speed_limit_mps": 13.4}))
        yc = (y0 + y1) / 2
        line = LineString([(x0, yc), (x1, yc)] if eastbound else [(x1, yc), (x0, yc)])
        baselines.append((line, {"fid": fid, "lane_fid": float(lane_id), "lane_connector_fid": None}))
        fid += 1

    lane(101, 1, -60, 40, -1.75, 1.75, True)
    lane(102, 1, -60, 40, -5.25, -1.75, True)
    lane(201, 2, -60, 40, 1.75, 5.25, False)
    lane(202, 2, -60, 40, 5.25, 8.75, False)
    lane(301, 3, 60, 160, -1.75, 1.75, True)
    lane(302, 3, 60, 160, -5.25, -1.75, True)
    connectors, connector_polygons = [], []
    for cid, (source, target, y0, y1) in {500: (101, 301, -1.75, 1.75), 501: (102, 302, -5.25, -1.75)}.items():
        # nuPlan's convention: exit_lane_fid = the lane driven from, entry_lane_fid = the lane driven into.
        connectors.append((LineString(), {"fid": cid, "exit_lane_fid": source, "entry_lane_fid": target,
                                          "lane_group_connector_fid": 900, "speed_limit_mps": 8.0}))
        connector_polygons.append((_box(40, 60, y0, y1), {"fid": cid, "lane_connector_fid": cid}))
        yc = (y0 + y1) / 2
        baselines.append((LineString([(40, yc), (60, yc)]),
                          {"fid": fid, "lane_fid": None, "lane_connector_fid": float(cid)}))
        fid += 1
    return {
        "lane_groups_polygons": [(_box(-60, 40, -5.25, 1.75), {"fid": 1}), (_box(-60, 40, 1.75, 8.75), {"fid": 2}),
                                 (_box(60, 160, -5.25, 1.75), {"fid": 3})],
        "lane_group_connectors": [(_box(40, 60, -5.25, 1.75), {"fid": 900, "from_lane_group_fid": 1,
                                                               "to_lane_group_fid": 3, "intersection_fid": 1})],
        "lanes_polygons": lanes,
        "baseline_paths": baselines,
        "lane_connectors": connectors,
        "gen_lane_connectors_scaled_width_polygons": connector_polygons,
        "intersections": [(_box(40, 60, -5.25, 8.75), {"fid": 1, "intersection_type_fid": 1})],
    }


def write_map(maps_root: Path) -> Path:
    """Write the scenario GPKG (stored in EPSG:4326 like nuPlan's non-metric storage) and return its path."""
    layers = {name: [(_to_global(g), attrs) for g, attrs in feats] for name, feats in map_layers_ego().items()}
    return write_gpkg_map(maps_root, LOCATION, MAP_VERSION, layers, NUPLAN_PROJECTED_CRS[LOCATION], stored_srs=4326)


def load_patch(gpkg_path: Path, radius: float = 100.0) -> MapPatch:
    """The patch around the current pose, read back through CityMap (the production reader)."""
    return CityMap(gpkg_path, LOCATION).query(EGO_POSE_GLOBAL, radius=radius, route_roadblock_ids=ROUTE)


@dataclass(frozen=True)
class Agent:
    """A constant-velocity box in the current ego frame."""

    token: str
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    yaw: float = 0.0
    length: float = 4.5
    width: float = 2.0
    name: str = "vehicle"


def make_scene(agents: list[Agent], ego_speed: float, num_future: int = NUM_FUTURE) -> Scene:
    """A NAVSIM Scene (4 history + `num_future` frames) whose annotations hold `agents` in each frame's frame."""
    frames = []
    for i in range(NUM_HISTORY + num_future):
        t = (i - (NUM_HISTORY - 1)) * 0.5
        ego_local = np.array([ego_speed * t, 0.0, 0.0])
        ego_global = local_to_global(ego_local, EGO_POSE_GLOBAL)
        boxes, vels = [], []
        for a in agents:
            pose_cur = np.array([a.x + a.vx * t, a.y + a.vy * t, a.yaw])
            pose_i = global_to_local(local_to_global(pose_cur, EGO_POSE_GLOBAL), ego_global)
            boxes.append([pose_i[0], pose_i[1], 0.8, a.length, a.width, 1.6, float(wrap_angle(pose_i[2]))])
            vels.append([a.vx, a.vy, 0.0])  # the logged ego never turns, so frame rotations are zero
        annotations = Annotations(np.array(boxes, dtype=np.float64).reshape(-1, 7),
                                  np.array([a.name for a in agents], dtype=object),
                                  np.array(vels, dtype=np.float64).reshape(-1, 3),
                                  [a.token for a in agents], [f"inst-{a.token}" for a in agents])
        ego = EgoState(ego_global, np.array([ego_speed, 0.0]), np.zeros(2), np.array([0, 1, 0, 0]))
        frames.append(Frame(f"{i:016x}", START_US + int(round((t + 1.5) * 1e6)), ego, list(ROUTE), [],
                            annotations, {}, None))
    meta = SceneMetadata(token=frames[NUM_HISTORY - 1].token, log_name="metrics_log", scene_token="s",
                         map_location=LOCATION, split="test", num_history_frames=NUM_HISTORY,
                         num_future_frames=num_future)
    return Scene(meta, frames)


def straight(speed: float, lateral_speed: float = 0.0, heading: float = 0.0) -> np.ndarray:
    """(8, 3) poses at 0.5 .. 4.0 s of constant-velocity motion from the origin."""
    t = np.arange(1, 9) * 0.5
    return np.stack([speed * t, lateral_speed * t, np.full(8, heading)], axis=-1)
