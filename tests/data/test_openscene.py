"""Round trip writer -> reader on the shared small split, and every bad input's error."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from goalflow_core.data.openscene import (
    NavsimDataset,
    available_splits,
    frame_from_dict,
    resolve_data_root,
    resolve_maps_root,
)
from goalflow_core.data.types import CAMERA_NAMES, DrivingCommand
from goalflow_core.data.writer import default_camera_rig
from goalflow_core.errors import CorruptLogError, DataRootError, MissingFileError, SceneNotFound
from goalflow_core.geometry import wrap_angle
from tests.data_fixtures import CAMERA_COLOURS, EGO_SPEED, LOG_NAMES, SmallSplit

# Every frame key of OpenScene v1.1 (navsim_format.md §1.2.1).
FRAME_KEYS = {
    "token", "frame_idx", "timestamp", "log_name", "log_token", "scene_name", "scene_token", "map_location",
    "roadblock_ids", "vehicle_name", "can_bus", "lidar_path", "lidar2ego_translation", "lidar2ego_rotation",
    "ego2global_translation", "ego2global_rotation", "ego_dynamic_state", "traffic_lights", "driving_command",
    "cams", "sample_prev", "sample_next", "ego2global", "lidar2ego", "lidar2global", "anns",
}


@pytest.fixture()
def dataset(small_split_info: SmallSplit, tmp_path: Path) -> NavsimDataset:
    return NavsimDataset(small_split_info.data_root, small_split_info.split, small_split_info.maps_root,
                         index_cache_path=tmp_path / "index.json")


def _copy(split: SmallSplit, tmp_path: Path) -> Path:
    root = tmp_path / "copy"
    shutil.copytree(split.data_root, root)
    return root


def test_pickle_has_every_openscene_key_with_the_right_types(small_split_info: SmallSplit) -> None:
    path = small_split_info.data_root / "navsim_logs" / "mini" / f"{LOG_NAMES[0]}.pkl"
    frames = pickle.loads(path.read_bytes())
    assert isinstance(frames, list) and len(frames) == 16
    first, second = frames[0], frames[1]
    assert set(first) == FRAME_KEYS
    assert first["can_bus"].shape == (18,) and first["can_bus"].dtype == np.float64
    np.testing.assert_allclose(first["can_bus"][:3], first["ego2global_translation"])
    np.testing.assert_allclose(first["can_bus"][3:7], first["ego2global_rotation"])
    assert first["ego2global"].shape == first["lidar2ego"].shape == first["lidar2global"].shape == (4, 4)
    assert first["lidar2ego_rotation"] == [1.0, 0.0, 0.0, 0.0]
    assert len(first["token"]) == 16 and isinstance(first["timestamp"], int)
    assert first["sample_prev"] is None and first["sample_next"] == second["token"]
    assert second["sample_prev"] == first["token"]
    assert set(first["cams"]) == set(CAMERA_NAMES)
    cam = first["cams"]["CAM_F0"]
    assert cam["sensor2lidar_rotation"].shape == (3, 3) and cam["cam_intrinsic"].shape == (3, 3)
    assert cam["distortion"].shape == (5,) and cam["data_path"].startswith(f"{LOG_NAMES[0]}/CAM_F0/")
    assert first["lidar_path"] == f"{LOG_NAMES[0]}/MergedPointCloud/{first['token']}.pcd"
    assert first["driving_command"].tolist() == [1, 0, 0, 0]
    assert first["ego_dynamic_state"] == [EGO_SPEED, 0.1, 0.2, -0.05]
    anns = first["anns"]
    assert anns["gt_boxes"].shape == (3, 7) and list(anns["gt_names"]) == ["vehicle", "vehicle", "pedestrian"]
    # OpenScene's yaw = wrap(global yaw) - ego yaw, not re-wrapped: the oncoming car is stored below -pi.
    assert anns["gt_boxes"][1, 6] == pytest.approx(-np.pi - 0.05)


def test_round_trip_poses_boxes_calibration_and_sensors(dataset: NavsimDataset, small_split_info: SmallSplit) -> None:
    token = dataset.tokens()[0]
    scene = dataset.load_scene(token)
    records = small_split_info.records[LOG_NAMES[0]]
    assert len(scene.frames) == 14 and scene.current_index == 3
    assert token == records[3].token and scene.metadata.log_name == LOG_NAMES[0]
    assert scene.metadata.scene_token == records[3].scene_token
    for frame, record in zip(scene.frames, records[:14], strict=True):
        assert frame.token == record.token and frame.timestamp_us == record.timestamp_us
        np.testing.assert_allclose(frame.ego.pose_global[:2], record.ego_pose[:2], atol=1e-9)
        assert frame.ego.pose_global[2] == pytest.approx(float(wrap_angle(record.ego_pose[2])))
        np.testing.assert_allclose(frame.ego.velocity_ego, record.velocity_ego)
        np.testing.assert_allclose(frame.ego.acceleration_ego, record.acceleration_ego)
        np.testing.assert_array_equal(frame.ego.driving_command, record.driving_command)
        assert frame.roadblock_ids == list(record.roadblock_ids)
        boxes = frame.annotations.boxes_ego
        np.testing.assert_allclose(boxes[:, :6], record.boxes_ego[:, :6], atol=1e-9)
        np.testing.assert_allclose(boxes[:, 6], wrap_angle(record.boxes_ego[:, 6]), atol=1e-9)
        assert np.all(np.abs(boxes[:, 6]) <= np.pi)
        np.testing.assert_allclose(frame.annotations.velocities_ego, record.velocities_ego, atol=1e-9)
        assert frame.annotations.track_tokens == list(record.track_tokens)
    current = scene.current_frame
    assert current.annotations.boxes_ego[1, 6] == pytest.approx(np.pi - 0.05)
    assert current.ego.command == DrivingCommand.STRAIGHT
    assert current.traffic_lights == [("500", False)]
    rig = default_camera_rig((160, 90))
    for name in CAMERA_NAMES:
        cam = current.cameras[name]
        np.testing.assert_array_equal(cam.intrinsics, rig[name].intrinsics)
        np.testing.assert_array_equal(cam.ego_from_camera_rotation, rig[name].ego_from_camera_rotation)
        np.testing.assert_array_equal(cam.ego_from_camera_translation, rig[name].ego_from_camera_translation)
        image = cam.load_image()
        assert image.shape == (90, 160, 3) and image.dtype == np.uint8
        diff = np.abs(image.astype(int) - records[3].images[name].astype(int))
        assert diff.mean() < 2.0
        np.testing.assert_allclose(image[60, 120], CAMERA_COLOURS[name], atol=6)  # RGB, not BGR
        assert cam.load_jpeg_bytes()[:2] == b"\xff\xd8"
    np.testing.assert_array_equal(current.lidar.load(), records[3].lidar_points)
    np.testing.assert_allclose(scene.future_trajectory()[0], [EGO_SPEED * 0.5, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(scene.history_trajectory()[-1], [0.0, 0.0, 0.0], atol=1e-12)


def test_index_rows_report_time_command_speed_and_gaps(dataset: NavsimDataset) -> None:
    rows = dataset.index_rows()
    assert [r.log_name for r in rows] == [LOG_NAMES[0], LOG_NAMES[1]]  # log 2's first window has no route
    first = rows[0]
    assert first.time_utc.isoformat() == "2021-05-12T22:03:21.500000+00:00"
    assert first.command == DrivingCommand.STRAIGHT and first.ego_speed == pytest.approx(np.hypot(EGO_SPEED, 0.1))
    assert first.time_gaps == ()
    # Log 1 lost its frame 10: scene frames 9 -> 10 are 1.0 s apart.
    assert rows[1].time_gaps == ((9, 1_000_000),)
    assert dataset.load_scene(rows[1].token).metadata.time_gaps == ((9, 1_000_000),)


def test_map_is_attached_and_alias_is_resolved(small_split_info: SmallSplit, tmp_path: Path) -> None:
    from goalflow_core.data.scene_filter import SceneFilter

    ds = NavsimDataset(small_split_info.data_root, "mini", small_split_info.maps_root,
                       SceneFilter(has_route=False, log_names=(LOG_NAMES[2],)), index_cache_path=tmp_path / "i.json")
    scene = ds.load_scene(ds.tokens()[0])
    raw = ds.log_frames(LOG_NAMES[2])[0]
    assert raw["map_location"] == "las_vegas"
    assert scene.metadata.map_location == "us-nv-las-vegas-strip"
    assert scene.has_map and scene.map_missing_reason is None
    assert ds.index_rows()[0].map_location == "us-nv-las-vegas-strip"


def test_missing_map_leaves_the_scene_loadable(small_split_info: SmallSplit, tmp_path: Path) -> None:
    ds = NavsimDataset(small_split_info.data_root, "mini", tmp_path / "no_maps", index_cache_path=tmp_path / "i.json")
    scene = ds.load_scene(ds.tokens()[0])
    assert scene.map is None and "no_maps" in scene.map_missing_reason
    assert len(scene.frames) == 14


def test_environment_variables_and_defaults(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("OPENSCENE_DATA_ROOT", str(tmp_path / "env_root"))
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(tmp_path / "env_maps"))
    assert resolve_data_root(None) == tmp_path / "env_root"
    assert resolve_data_root(tmp_path / "flag") == tmp_path / "flag"
    assert resolve_maps_root(None, tmp_path) == tmp_path / "env_maps"
    assert resolve_maps_root(tmp_path / "m", tmp_path) == tmp_path / "m"
    monkeypatch.delenv("NUPLAN_MAPS_ROOT")
    monkeypatch.delenv("OPENSCENE_DATA_ROOT")
    assert resolve_maps_root(None, tmp_path) == tmp_path / "maps"
    assert resolve_data_root(None) is None


def test_unknown_token_says_how_many_and_suggests(dataset: NavsimDataset) -> None:
    token = dataset.tokens()[0]
    typo = token[:-1] + ("0" if token[-1] != "0" else "1")
    with pytest.raises(SceneNotFound, match=rf"split 'mini' has 2 scene tokens.*did you mean {token}"):
        dataset.load_scene(typo)
    with pytest.raises(SceneNotFound, match="has 2 scene tokens.*goalflow-viz list"):
        dataset.load_scene("zzzzzzzzzzzzzzzz")
    frame_only = dataset.log_frames(LOG_NAMES[0])[0]["token"]
    with pytest.raises(SceneNotFound, match=f"{frame_only} is a frame of log {LOG_NAMES[0]} but not the current"):
        dataset.load_scene(frame_only)


def test_missing_sensor_file_names_the_path(small_split_info: SmallSplit, tmp_path: Path) -> None:
    root = _copy(small_split_info, tmp_path)
    ds = NavsimDataset(root, "mini", index_cache_path=tmp_path / "i.json")
    frame = ds.load_scene(ds.tokens()[0]).current_frame
    frame.cameras["CAM_L1"].image_path.unlink()
    frame.lidar.path.unlink()
    with pytest.raises(MissingFileError, match=r"CAM_L1.*CAM_L1/[0-9a-f]{16}\.jpg"):
        frame.cameras["CAM_L1"].load_image()
    with pytest.raises(MissingFileError, match=r"MergedPointCloud/[0-9a-f]{16}\.pcd"):
        frame.lidar.load()
    status = ds.sensor_status(ds.tokens()[0])
    assert not status.lidar and status.cameras_present == 8 and not status.complete


def test_corrupt_image_is_a_corrupt_log_error(small_split_info: SmallSplit, tmp_path: Path) -> None:
    root = _copy(small_split_info, tmp_path)
    ds = NavsimDataset(root, "mini", index_cache_path=tmp_path / "i.json")
    cam = ds.load_scene(ds.tokens()[0]).current_frame.cameras["CAM_F0"]
    cam.image_path.write_bytes(b"\x00garbage")
    with pytest.raises(CorruptLogError, match="CAM_F0"):
        cam.load_image()


@pytest.mark.parametrize("content", [b"\x80\x05garbage-not-a-pickle", pickle.dumps({"not": "a list"})])
def test_corrupt_pickle_names_the_path(small_split_info: SmallSplit, tmp_path: Path, content: bytes) -> None:
    root = _copy(small_split_info, tmp_path)
    bad = root / "navsim_logs" / "mini" / f"{LOG_NAMES[1]}.pkl"
    bad.write_bytes(content)
    with pytest.raises(CorruptLogError, match=str(bad).replace(".", r"\.")):
        NavsimDataset(root, "mini", use_index_cache=False)


def test_frame_missing_a_key_is_a_corrupt_log_error(small_split_info: SmallSplit) -> None:
    frames = pickle.loads((small_split_info.data_root / "navsim_logs/mini" / f"{LOG_NAMES[0]}.pkl").read_bytes())
    frame = dict(frames[0])
    del frame["ego2global_translation"]
    with pytest.raises(CorruptLogError, match="ego2global_translation"):
        frame_from_dict(frame, Path("/x"), "some.pkl")


def test_bad_roots_and_splits(small_split_info: SmallSplit, tmp_path: Path) -> None:
    with pytest.raises(DataRootError, match="does not exist.*--data-root"):
        NavsimDataset(tmp_path / "absent", "mini")
    (tmp_path / "empty_root").mkdir()
    with pytest.raises(DataRootError, match="no navsim_logs/ folder"):
        NavsimDataset(tmp_path / "empty_root", "mini")
    with pytest.raises(DataRootError, match="split 'trainval' not found.*available splits: mini"):
        NavsimDataset(small_split_info.data_root, "trainval")
    (tmp_path / "empty_root" / "navsim_logs" / "test").mkdir(parents=True)
    with pytest.raises(DataRootError, match="no log pickles"):
        NavsimDataset(tmp_path / "empty_root", "test")
    assert available_splits(small_split_info.data_root) == ["mini"]  # the hidden index cache is not a split
