"""Small real-format NAVSIM splits for tests and benchmarks, written through goalflow_core.data.writer.

`build_small_split(root)` writes <root>/navsim_logs/<split>/*.pkl, <root>/sensor_blobs/<split>/..., and a Las Vegas
map stored in EPSG:4326 under <root>/maps. The world: a straight road (roadblocks of 20 m, two lanes each, baselines)
along global heading ROAD_HEADING from ROAD_ORIGIN (UTM 11N metres), an intersection and a carpark after it.
The ego drives along the right lane at EGO_SPEED m/s; three agents per frame (one with a yaw near pi, so OpenScene's
unwrapped storage differs from the wrapped value).

Per log i (0-based):
  - log 0: regular, every frame has a route;
  - log 1: frame GAP_FRAME is missing (its timestamp delta is 1.0 s) -> a time gap inside some scenes;
  - log 2: frames 0..NO_ROUTE_FRAMES-1 have no roadblock ids (has_route filters those windows).
Cameras have a distinct colour each (CAMERA_COLOURS, RGB) so tests can check the right image and channel order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Polygon, box

from goalflow_core.data.types import CAMERA_NAMES
from goalflow_core.data.writer import (
    NUPLAN_MAP_VERSIONS,
    NUPLAN_PROJECTED_CRS,
    FrameRecord,
    LogWriter,
    default_camera_rig,
    deterministic_token,
    write_gpkg_map,
    write_maps_json,
)
from goalflow_core.geometry import global_to_local, local_to_global

LOCATION = "us-nv-las-vegas-strip"
ROAD_ORIGIN = np.array([664_000.0, 3_997_000.0])
ROAD_HEADING = 0.3
LANE_WIDTH = 3.5
ROADBLOCK_LENGTH = 20.0
NUM_ROADBLOCKS = 12
EGO_SPEED = 5.0
START_TIME_US = 1_620_857_000_000_000  # 2021-05-12T22:03:20Z
GAP_FRAME = 10
NO_ROUTE_FRAMES = 5
LOG_NAMES = (
    "2021.05.12.22.00.38_veh-35_01008_01518",
    "2021.05.12.22.28.35_veh-35_00620_01164",
    "2021.10.11.08.31.07_veh-50_01750_01948",
)
CAMERA_COLOURS: dict[str, tuple[int, int, int]] = {
    name: colour
    for name, colour in zip(
        CAMERA_NAMES,
        [(220, 40, 40), (40, 220, 40), (40, 40, 220), (220, 220, 40), (220, 40, 220), (40, 220, 220),
         (140, 90, 30), (250, 250, 250)],
        strict=True,
    )
}
# Agents in the road frame: (s along the road, lateral offset, yaw relative to the road, speed along its yaw).
AGENTS = (("vehicle", 15.0, -LANE_WIDTH / 2, 0.0, 4.0), ("vehicle", 40.0, LANE_WIDTH / 2, np.pi - 0.05, 3.0),
          ("pedestrian", 25.0, 2.5 * LANE_WIDTH, 1.2, 1.0))


@dataclass(frozen=True)
class SmallSplit:
    """What build_small_split wrote.

    Attributes:
        data_root / split / maps_root: the layout roots.
        log_names: the logs written.
        records: log name -> the FrameRecords given to the writer (ground truth for round-trip tests).
    """

    data_root: Path
    split: str
    maps_root: Path
    log_names: tuple[str, ...]
    records: dict[str, list[FrameRecord]]


def road_point(s: float, lateral: float) -> np.ndarray:
    """Global (x, y) of the point `s` metres along the road and `lateral` metres to its left."""
    return local_to_global(np.array([s, lateral, 0.0]), np.array([*ROAD_ORIGIN, ROAD_HEADING]))[:2]


def _road_polygon(s0: float, s1: float, left: float, right: float) -> Polygon:
    return Polygon([road_point(s0, right), road_point(s1, right), road_point(s1, left), road_point(s0, left)])


def map_layers() -> dict[str, list[tuple[object, dict]]]:
    """The fixture map's layers in projected (UTM 11N) metres, with nuPlan's id columns."""
    roadblocks, lanes, baselines = [], [], []
    lane_fid = 100
    baseline_fid = 1
    for k in range(NUM_ROADBLOCKS):
        s0, s1 = k * ROADBLOCK_LENGTH, (k + 1) * ROADBLOCK_LENGTH
        roadblock_fid = k + 1
        roadblocks.append((_road_polygon(s0, s1, LANE_WIDTH, -LANE_WIDTH), {"fid": roadblock_fid}))
        for lane_index, (left, right) in enumerate(((0.0, -LANE_WIDTH), (LANE_WIDTH, 0.0))):
            lanes.append((_road_polygon(s0, s1, left, right), {
                "fid": lane_fid, "lane_fid": lane_fid, "lane_group_fid": roadblock_fid, "lane_index": lane_index,
                "speed_limit_mps": 13.4,
            }))
            centre = (left + right) / 2
            baselines.append((LineString([road_point(s0, centre), road_point(s1, centre)]),
                              {"fid": baseline_fid, "lane_fid": float(lane_fid), "lane_connector_fid": None}))
            lane_fid += 1
            baseline_fid += 1
    end = NUM_ROADBLOCKS * ROADBLOCK_LENGTH
    intersection = _road_polygon(end, end + 15.0, LANE_WIDTH + 5, -LANE_WIDTH - 5)
    connector_fid = 500
    connector_polygon = _road_polygon(end, end + 15.0, 0.0, -LANE_WIDTH)
    baselines.append((LineString([road_point(end, -LANE_WIDTH / 2), road_point(end + 15.0, -LANE_WIDTH / 2)]),
                      {"fid": baseline_fid, "lane_fid": None, "lane_connector_fid": float(connector_fid)}))
    carpark = _road_polygon(30.0, 50.0, 3 * LANE_WIDTH + 10, 3 * LANE_WIDTH)
    walkway = _road_polygon(0.0, end, 3 * LANE_WIDTH, LANE_WIDTH)
    return {
        "lane_groups_polygons": roadblocks,
        "lane_group_connectors": [(connector_polygon, {"fid": 900, "from_lane_group_fid": NUM_ROADBLOCKS,
                                                       "to_lane_group_fid": None, "intersection_fid": 1})],
        "lanes_polygons": lanes,
        "baseline_paths": baselines,
        # nuPlan's convention: exit_lane_fid = the lane the connector is entered from (here the last right lane).
        "lane_connectors": [(LineString(), {"fid": connector_fid, "exit_lane_fid": lane_fid - 2,
                                            "entry_lane_fid": None, "lane_group_connector_fid": 900,
                                            "speed_limit_mps": 8.0})],
        "gen_lane_connectors_scaled_width_polygons": [(connector_polygon, {"fid": 1,
                                                                           "lane_connector_fid": connector_fid})],
        "intersections": [(intersection, {"fid": 1, "intersection_type_fid": 1})],
        "carpark_areas": [(carpark, {"fid": 1, "heading": ROAD_HEADING})],
        "walkways": [(walkway, {"fid": 1})],
        "crosswalks": [(box(*road_point(end + 2, -LANE_WIDTH - 5), *road_point(end + 2, -LANE_WIDTH - 5) + 1),
                        {"fid": 1})],
    }


def _image(name: str, size: tuple[int, int], frame_index: int) -> np.ndarray:
    width, height = size
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = CAMERA_COLOURS[name]
    img[: height // 3, : width // 4] = (frame_index * 13) % 256  # a frame-dependent patch
    return img


def _lidar(rng: np.random.Generator, num_points: int) -> np.ndarray:
    pts = np.empty((num_points, 6), dtype=np.float32)
    pts[:, 0:2] = rng.uniform(-30, 30, (num_points, 2))
    pts[:, 2] = rng.uniform(-0.5, 3.0, num_points)
    pts[:, 3] = rng.uniform(0, 255, num_points)
    pts[:, 4] = rng.integers(0, 64, num_points)
    pts[:, 5] = rng.integers(0, 5, num_points)
    return pts


def frame_records(
    log_index: int, log_name: str, num_frames: int, image_size: tuple[int, int], num_points: int, seed: int
) -> list[FrameRecord]:
    """The FrameRecords of one fixture log (see the module docstring for per-log quirks)."""
    rng = np.random.default_rng(seed + log_index)
    road_pose = np.array([*ROAD_ORIGIN, ROAD_HEADING])
    records = []
    for i in range(num_frames + (1 if log_index == 1 else 0)):
        if log_index == 1 and i == GAP_FRAME:
            continue  # a frame OpenScene dropped: the next timestamp is 1.0 s later
        t_us = START_TIME_US + log_index * 3_600_000_000 + i * 500_000
        s = 2.0 + EGO_SPEED * 0.5 * i
        ego_pose = local_to_global(np.array([s, -LANE_WIDTH / 2, 0.0]), road_pose)
        boxes, names, velocities, tracks = [], [], [], []
        for k, (cls, s0, lat, yaw_rel, speed) in enumerate(AGENTS):
            agent_s = s0 + speed * 0.5 * i * np.cos(yaw_rel)
            agent_global = local_to_global(np.array([agent_s, lat, yaw_rel]), road_pose)
            local = global_to_local(agent_global, ego_pose)
            length, width, height = (4.5, 1.9, 1.6) if cls == "vehicle" else (0.6, 0.6, 1.8)
            boxes.append([local[0], local[1], height / 2, length, width, height, local[2]])
            names.append(cls)
            rel = local[2]
            velocities.append([speed * np.cos(rel), speed * np.sin(rel), 0.0])
            tracks.append(deterministic_token(f"{log_name}/track{k}"))
        has_route = not (log_index == 2 and i < NO_ROUTE_FRAMES)
        records.append(
            FrameRecord(
                token=deterministic_token(f"{log_name}/frame{i}"),
                timestamp_us=t_us,
                ego_pose=ego_pose,
                ego_z=0.3,
                velocity_ego=np.array([EGO_SPEED, 0.1]),
                acceleration_ego=np.array([0.2, -0.05]),
                driving_command=np.array([0, 1, 0, 0]) if i % 5 else np.array([1, 0, 0, 0]),
                roadblock_ids=[str(k + 1) for k in range(NUM_ROADBLOCKS)] if has_route else [],
                traffic_lights=[(500, i % 2 == 0)],
                boxes_ego=np.array(boxes),
                names=names,
                velocities_ego=np.array(velocities),
                track_tokens=tracks,
                images={name: _image(name, image_size, i) for name in CAMERA_NAMES},
                lidar_points=_lidar(rng, num_points),
                scene_token=deterministic_token(f"{log_name}/scene{i // 20}"),
                scene_name=f"log-{log_index:04d}-scene-{i // 20}",
                map_location="las_vegas" if log_index == 2 else LOCATION,
                vehicle_name=log_name.split("_")[1],
            )
        )
    return records


def build_small_split(
    root: Path,
    split: str = "mini",
    num_logs: int = 3,
    frames_per_log: int = 16,
    image_size: tuple[int, int] = (160, 90),
    num_points: int = 300,
    seed: int = 0,
    write_map: bool = True,
) -> SmallSplit:
    """Write a small split (see the module docstring) under `root` and return what was written."""
    root = Path(root)
    maps_root = root / "maps"
    rig = default_camera_rig(image_size)
    names = tuple(LOG_NAMES[i] if i < len(LOG_NAMES) else f"2021.06.01.10.00.00_veh-{i:02d}_00000_00999"
                  for i in range(num_logs))
    records: dict[str, list[FrameRecord]] = {}
    for i, name in enumerate(names):
        records[name] = frame_records(i, name, frames_per_log, image_size, num_points, seed)
        with LogWriter(root, split, name, camera_rig=rig) as log:
            for record in records[name]:
                log.add_frame(record)
    if write_map:
        version = NUPLAN_MAP_VERSIONS[LOCATION]
        write_gpkg_map(maps_root, LOCATION, version, map_layers(), NUPLAN_PROJECTED_CRS[LOCATION], stored_srs=4326)
        write_maps_json(maps_root, {LOCATION: version})
    return SmallSplit(root, split, maps_root, names, records)
