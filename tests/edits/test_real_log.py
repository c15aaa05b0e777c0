"""Every edit on a real-format log the demo world did not write (the shared small split): the annotations, lights
and ego status change exactly; the LiDAR is edited where a box goes or comes; the cameras stay the logged ones and
the result says "cameras not edited"."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import DrivingCommand, Scene
from goalflow_core.edits.apply import apply_edits
from goalflow_core.edits.demo_world import sensor_editor_for
from goalflow_core.edits.lidar import LoggedSensorEditor, hidden_by_boxes, points_in_boxes
from goalflow_core.edits.types import (
    AddVehicle,
    Edit,
    MoveAgent,
    RemoveAgent,
    SceneEdits,
    SetCommand,
    SetEgoSpeed,
    SetLight,
    ShiftAgent,
    ShiftEgoStart,
)
from goalflow_core.model.features import FeatureConfig, build_model_inputs


@pytest.fixture(scope="module")
def scene(small_split) -> Scene:
    data_root, split, maps_root = small_split
    dataset = NavsimDataset(data_root, split, maps_root)
    return dataset.load_scene(dataset.tokens()[0])


@pytest.fixture(scope="module")
def editor(small_split, scene: Scene) -> LoggedSensorEditor:
    data_root, split, _ = small_split
    sensors, note = sensor_editor_for(data_root, split, scene)
    assert isinstance(sensors, LoggedSensorEditor), note
    return sensors


def _lead(scene: Scene) -> tuple[str, np.ndarray]:
    ann = scene.current_frame.annotations
    i = int(np.argmin(np.where(ann.boxes_ego[:, 0] > 0, np.hypot(ann.boxes_ego[:, 0], ann.boxes_ego[:, 1]), np.inf)))
    return ann.track_tokens[i], ann.boxes_ego[i]


def _edits(scene: Scene) -> list[Edit]:
    track, _ = _lead(scene)
    connector, red = scene.current_frame.traffic_lights[0]
    return [RemoveAgent(track), MoveAgent(track, 0.0, 3.0, 10.0), ShiftAgent(track, 1.0),
            AddVehicle(8.0, -3.5, 0.0, 2.0), SetLight(str(connector), not red), SetCommand(DrivingCommand.RIGHT),
            SetEgoSpeed(1.0), ShiftEgoStart(0.5, 0.0, 0.0)]


@pytest.mark.parametrize("kind", ["remove", "move", "shift", "add", "light", "command", "ego_speed", "ego_start"])
def test_each_edit_on_a_real_log_reaches_the_model_inputs_and_never_claims_new_cameras(
        scene: Scene, editor: LoggedSensorEditor, kind: str) -> None:
    edit = {e.text.split("=")[0]: e for e in _edits(scene)}[kind]
    edited = apply_edits(scene, SceneEdits((edit,)), editor)
    sees_it = kind in ("remove", "move", "shift", "add", "ego_start")  # what the LiDAR would see changes
    # True only where the logged images still show the edited scene; a real camera would see a light's colour
    assert edited.cameras_edited is not (sees_it or kind == "light")
    if not edited.cameras_edited:
        assert "cameras not edited" in edited.sensor_note
    for name, camera in edited.scene.current_frame.cameras.items():
        assert camera.image_bytes is None and camera.image_path == scene.current_frame.cameras[name].image_path
    logged = build_model_inputs(scene, FeatureConfig.demo())
    inputs = build_model_inputs(edited.scene, FeatureConfig.demo())
    assert np.array_equal(inputs.camera.numpy(), logged.camera.numpy())
    lidar_changed = not np.array_equal(inputs.lidar.numpy(), logged.lidar.numpy())
    status_changed = not np.array_equal(inputs.status.numpy(), logged.status.numpy())
    if sees_it:
        assert lidar_changed and "cameras not edited" in edited.sensor_note
    if kind in ("command", "ego_speed"):
        assert status_changed and not lidar_changed
    if kind == "light":
        assert edited.scene.current_frame.traffic_lights != scene.current_frame.traffic_lights
        assert not lidar_changed and not status_changed


def test_removing_a_box_takes_its_points_and_adding_one_casts_its_surface_and_hides_what_is_behind(
        scene: Scene, editor: LoggedSensorEditor) -> None:
    track, box = _lead(scene)
    logged = scene.current_frame.lidar.load()
    assert points_in_boxes(logged, box[None]).sum() > 0
    removed = apply_edits(scene, SceneEdits((RemoveAgent(track),)), editor).scene.current_frame.lidar.load()
    assert points_in_boxes(removed, box[None]).sum() == 0
    kept = ~points_in_boxes(logged, box[None])
    assert np.array_equal(removed, logged[kept])  # nothing else is touched
    wall = np.array([[6.0, 0.0, 1.0, 1.0, 8.0, 2.0, 0.0]])  # a box across the road in front of the sensor
    added = apply_edits(scene, SceneEdits((AddVehicle(6.0, 0.0, 0.0, 0.0, (1.0, 8.0, 2.0)),)), editor)
    points = added.scene.current_frame.lidar.load()
    on_wall = points_in_boxes(points, wall, margin=0.05, ground_keep=0.0)
    assert on_wall.sum() > 10
    behind = hidden_by_boxes(points, wall, np.array([1.3, 0.0, 1.95])) & ~on_wall
    assert behind.sum() == 0


def test_hidden_by_boxes_is_the_ray_through_a_box_before_the_point() -> None:
    box = np.array([[10.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0]])
    origin = np.array([0.0, 0.0, 1.0])
    points = np.array([[20.0, 0.0, 1.0], [5.0, 0.0, 1.0], [20.0, 5.0, 1.0], [20.0, 0.0, 30.0]], dtype=np.float32)
    assert hidden_by_boxes(points, box, origin).tolist() == [True, False, False, False]
