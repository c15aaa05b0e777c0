"""A generated split reads back with nothing missing: frame keys, cameras, PCD fields, map layers, the reader."""

from __future__ import annotations

import pickle

import numpy as np

from goalflow_core.data.gpkg import gpkg_feature_tables, open_gpkg, read_gpkg_layer, read_gpkg_meta
from goalflow_core.data.map_types import ALL_LAYERS, LAYER_BASELINE_PATHS, LAYER_LANES
from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.pcd import PCD_FIELDS, parse_pcd_fields
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.data.types import CAMERA_NAMES
from goalflow_core.world.generate import LOCATION_ANCHORS
from tests.world.conftest import WorldSplit

# OpenScene v1.1 create_openscene_metadata.py writes these (navsim_format.md §1.2.1).
FRAME_KEYS = {
    "token", "frame_idx", "timestamp", "log_name", "log_token", "scene_name", "scene_token", "map_location",
    "roadblock_ids", "vehicle_name", "can_bus", "lidar_path", "lidar2ego_translation", "lidar2ego_rotation",
    "ego2global_translation", "ego2global_rotation", "ego_dynamic_state", "traffic_lights", "driving_command",
    "cams", "sample_prev", "sample_next", "ego2global", "lidar2ego", "lidar2global", "anns",
}
CAM_KEYS = {"data_path", "sensor2lidar_rotation", "sensor2lidar_translation", "cam_intrinsic", "distortion"}
ANN_KEYS = {"gt_boxes", "gt_names", "gt_velocity_3d", "instance_tokens", "track_tokens"}


def _frames(split: WorldSplit) -> list[dict]:
    path = split.root / "navsim_logs" / "demo" / f"{split.logs[0].log_name}.pkl"
    with open(path, "rb") as handle:
        return pickle.load(handle)


def test_every_frame_has_every_openscene_key_with_its_type(world_split: WorldSplit) -> None:
    frames = _frames(world_split)
    assert len(frames) == 16
    timestamps = [f["timestamp"] for f in frames]
    assert np.all(np.diff(timestamps) == 500_000)
    for i, frame in enumerate(frames):
        assert set(frame) == FRAME_KEYS
        assert len(frame["token"]) == 16 and int(frame["token"], 16) >= 0
        assert frame["map_location"] == "us-nv-las-vegas-strip"
        assert frame["can_bus"].shape == (18,) and frame["ego2global"].shape == (4, 4)
        assert frame["driving_command"].shape == (4,) and frame["driving_command"].sum() == 1
        assert len(frame["roadblock_ids"]) == 3 and all(r.isdigit() for r in frame["roadblock_ids"])
        assert frame["traffic_lights"] and all(isinstance(c, int) and isinstance(r, bool)
                                               for c, r in frame["traffic_lights"])
        assert set(frame["cams"]) == set(CAMERA_NAMES)
        for cam in frame["cams"].values():
            assert set(cam) == CAM_KEYS
            assert cam["sensor2lidar_rotation"].shape == (3, 3) and cam["cam_intrinsic"].shape == (3, 3)
            np.testing.assert_allclose(cam["sensor2lidar_rotation"] @ cam["sensor2lidar_rotation"].T, np.eye(3),
                                       atol=1e-9)
        assert set(frame["anns"]) == ANN_KEYS
        boxes = frame["anns"]["gt_boxes"]
        assert boxes.ndim == 2 and boxes.shape[1] == 7 and len(boxes) > 10
        assert len(frame["anns"]["gt_names"]) == len(boxes) == len(frame["anns"]["track_tokens"])
        assert {"vehicle", "pedestrian"} <= set(frame["anns"]["gt_names"])
        assert frame["sample_prev"] == (frames[i - 1]["token"] if i else None)
        # UTM 11N around the Las Vegas Strip.
        anchor = np.array(LOCATION_ANCHORS["us-nv-las-vegas-strip"])
        assert np.linalg.norm(frame["ego2global_translation"][:2] - anchor) < 5000


def test_sensor_files_exist_with_nuplan_pcd_fields(world_split: WorldSplit) -> None:
    frame = _frames(world_split)[5]
    sensor_root = world_split.root / "sensor_blobs" / "demo"
    for cam in frame["cams"].values():
        data = (sensor_root / cam["data_path"]).read_bytes()
        assert data[:2] == b"\xff\xd8"  # JPEG
    fields = parse_pcd_fields((sensor_root / frame["lidar_path"]).read_bytes())
    assert tuple(fields) == PCD_FIELDS
    assert len(fields["x"]) > 5000
    assert set(np.unique(fields["ring"]).astype(int)) == set(range(32))
    assert np.all(np.hypot(fields["x"], fields["y"]) < 81.0)


def test_map_has_every_nuplan_layer_stored_in_wgs84_with_projected_meta(world_split: WorldSplit) -> None:
    path = world_split.root / "maps" / "us-nv-las-vegas-strip" / "9.15.1915" / "map.gpkg"
    conn = open_gpkg(path)
    try:
        tables = gpkg_feature_tables(conn)
        assert set(ALL_LAYERS) <= set(tables)
        assert set(tables.values()) == {4326}
        assert read_gpkg_meta(conn)["projectedCoordSystem"] == "EPSG:32611"
        for name in ALL_LAYERS:
            assert len(read_gpkg_layer(conn, name)) > 0, name
        lanes = read_gpkg_layer(conn, LAYER_LANES)
        lon, lat = lanes.geometries[0].centroid.x, lanes.geometries[0].centroid.y
        assert -115.3 < lon < -115.0 and 36.0 < lat < 36.2
        baselines = read_gpkg_layer(conn, LAYER_BASELINE_PATHS)
        assert any(v is None for v in baselines.attributes["lane_fid"])  # connectors: lane_connector_fid instead
    finally:
        conn.close()


def test_navsim_reader_loads_scenes_with_sensors_and_map(world_split: WorldSplit) -> None:
    dataset = NavsimDataset(world_split.root, "demo", use_index_cache=False)
    assert len(dataset) == 1  # 16 frames -> one non-overlapping 4+10 window
    navtrain = NavsimDataset(world_split.root, "demo", scene_filter=SceneFilter(4, 12, frame_interval=1),
                             use_index_cache=False)
    assert len(navtrain) == 1
    navtest = NavsimDataset(world_split.root, "demo", scene_filter=SceneFilter(4, 10, frame_interval=1),
                            use_index_cache=False)
    assert len(navtest) == 3
    scene = dataset.load_scene(dataset.tokens()[0])
    assert scene.has_map, scene.map_missing_reason
    frame = scene.current_frame
    assert set(frame.cameras) == set(CAMERA_NAMES)
    image = frame.cameras["CAM_F0"].load_image()
    assert image.shape == (180, 320, 3)
    assert frame.lidar is not None and frame.lidar.load().shape[1] == 6
    assert scene.future_trajectory().shape == (10, 3)
    patch = scene.map.query(frame.ego.pose_global, 64.0, frame.roadblock_ids)
    assert patch.route_roadblock_ids and patch.drivable_area is not None and patch.lanes
