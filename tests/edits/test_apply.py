"""Edits applied to a demo-world scene in the real format: what the model and the metrics see changes exactly as the
edit says, nothing else changes, and the demo world re-renders the edited frame with its own renderer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from goalflow_core.data.types import DrivingCommand, Scene
from goalflow_core.edits.apply import apply_edits, known_tracks, light_connectors
from goalflow_core.edits.demo_world import DemoWorldSensors, recover_log, sensor_editor_for
from goalflow_core.edits.lidar import LoggedSensorEditor, points_in_boxes
from goalflow_core.edits.types import (
    AddVehicle,
    EditError,
    MoveAgent,
    RemoveAgent,
    SceneEdits,
    SetCommand,
    SetEgoSpeed,
    SetLight,
    ShiftAgent,
    ShiftEgoStart,
)
from goalflow_core.geometry import local_to_global, wrap_angle
from goalflow_core.model.features import FeatureConfig, build_model_inputs
from tests.edits.conftest import EditWorld


@pytest.fixture(scope="module")
def scene(edit_world: EditWorld) -> Scene:
    return edit_world.scene()


@pytest.fixture(scope="module")
def editor(edit_world: EditWorld, scene: Scene) -> DemoWorldSensors:
    sensors, note = sensor_editor_for(edit_world.root, "demo", scene)
    assert isinstance(sensors, DemoWorldSensors), note
    return sensors


def _global_boxes(scene: Scene, index: int) -> dict[str, np.ndarray]:
    frame = scene.frames[index]
    ann = frame.annotations
    out = {}
    for track, box in zip(ann.track_tokens, ann.boxes_ego, strict=True):
        pose = local_to_global(np.array([box[0], box[1], box[6]]), frame.ego.pose_global)
        out[track] = np.array([pose[0], pose[1], box[2], box[3], box[4], box[5], pose[2]])
    return out


def _nearest_agent(scene: Scene) -> tuple[str, np.ndarray]:
    """The vehicle closest in front of the ego (one the cameras and the LiDAR see)."""
    ann = scene.current_frame.annotations
    ahead = [(float(np.hypot(*b[:2])), i) for i, b in enumerate(ann.boxes_ego)
             if b[0] > 3.0 and ann.names[i] == "vehicle"]
    _, i = min(ahead)
    return ann.track_tokens[i], ann.boxes_ego[i]


def test_no_edits_is_the_scene_itself_and_the_same_model_inputs(scene: Scene, editor: DemoWorldSensors) -> None:
    edited = apply_edits(scene, SceneEdits(), editor)
    assert edited.scene is scene and edited.sensors is None
    a, b = build_model_inputs(scene, FeatureConfig.demo()), build_model_inputs(edited.scene, FeatureConfig.demo())
    for name in ("camera", "lidar", "status"):
        assert np.array_equal(getattr(a, name).numpy(), getattr(b, name).numpy())


def test_the_demo_world_is_recovered_from_the_log_on_disk(edit_world: EditWorld, scene: Scene) -> None:
    log, reason = recover_log(edit_world.root, "demo", scene)
    assert log is not None, reason
    assert log.config == edit_world.config
    assert log.frame_tokens.index(scene.current_frame.token) == scene.current_index


def test_remove_then_add_back_in_its_own_box_gives_the_logged_lidar_and_cameras(
        scene: Scene, editor: DemoWorldSensors) -> None:
    track, box = _nearest_agent(scene)
    back = AddVehicle(float(box[0]), float(box[1]), float(box[6]), 0.0, tuple(float(v) for v in box[3:6]),
                      token=track)
    edited = apply_edits(scene, SceneEdits((RemoveAgent(track), back)), editor)
    assert edited.cameras_edited and edited.sensors is not None and edited.sensors.lidar is not None
    logged, redrawn = scene.current_frame, edited.scene.current_frame
    assert redrawn.lidar.points is not None  # re-rendered in memory, not read from the file
    assert np.array_equal(redrawn.lidar.load(), logged.lidar.load())
    rendered = [name for name, camera in redrawn.cameras.items() if camera.image_bytes is not None]
    assert rendered  # the cameras that see the box are drawn again (the others cannot differ: nothing in view moved)
    for name, camera in logged.cameras.items():
        assert redrawn.cameras[name].load_jpeg_bytes() == camera.load_jpeg_bytes(), name


def test_remove_takes_the_agent_out_of_every_frame_and_its_points_out_of_the_cloud(
        scene: Scene, editor: DemoWorldSensors) -> None:
    track, box = _nearest_agent(scene)
    edited = apply_edits(scene, SceneEdits((RemoveAgent(track),)), editor)
    assert all(track not in f.annotations.track_tokens for f in edited.scene.frames)
    assert track in known_tracks(scene)
    for i, frame in enumerate(scene.frames):  # every other agent keeps its logged box bit for bit
        ann, new = frame.annotations, edited.scene.frames[i].annotations
        keep = [j for j, t in enumerate(ann.track_tokens) if t != track]
        assert np.array_equal(new.boxes_ego, ann.boxes_ego[keep])
    on_box = points_in_boxes(edited.scene.current_frame.lidar.load(), box[None])
    logged_on_box = points_in_boxes(scene.current_frame.lidar.load(), box[None])
    assert logged_on_box.sum() > 0 and on_box.sum() == 0
    redrawn = [name for name, camera in scene.current_frame.cameras.items()
               if edited.scene.current_frame.cameras[name].load_jpeg_bytes() != camera.load_jpeg_bytes()]
    assert 1 <= len(redrawn) < len(scene.current_frame.cameras)  # the cameras that saw it, and only those
    assert set(edited.change.removed) == {track}


def test_move_translates_and_turns_the_whole_track_in_the_current_ego_frame(scene: Scene) -> None:
    track, box = _nearest_agent(scene)
    edited = apply_edits(scene, SceneEdits((MoveAgent(track, 2.0, -1.0, 30.0),)))
    ann = edited.scene.current_frame.annotations
    moved = ann.boxes_ego[ann.track_tokens.index(track)]
    assert moved[:2] == pytest.approx(box[:2] + np.array([2.0, -1.0]), abs=1e-9)
    assert float(wrap_angle(moved[6] - box[6])) == pytest.approx(math.radians(30.0), abs=1e-9)
    before, after = _global_boxes(scene, 0), _global_boxes(edited.scene, 0)
    if track in before:  # its track is turned about its current centre: distances along it are kept
        now_before, now_after = _global_boxes(scene, scene.current_index), _global_boxes(edited.scene,
                                                                                          scene.current_index)
        assert np.hypot(*(after[track][:2] - now_after[track][:2])) == pytest.approx(
            np.hypot(*(before[track][:2] - now_before[track][:2])), abs=1e-9)
    assert edited.sensors is not None and not edited.cameras_edited  # no sensor editor: it says so
    assert "not edited" in edited.sensor_note


def test_shift_puts_an_agent_where_its_track_is_later(scene: Scene) -> None:
    ann = scene.current_frame.annotations
    track = next(t for t, v in zip(ann.track_tokens, ann.velocities_ego, strict=True) if np.hypot(*v[:2]) > 2.0
                 and all(t in f.annotations.track_tokens for f in scene.frames))
    edited = apply_edits(scene, SceneEdits((ShiftAgent(track, 0.5),)))
    for i in range(len(scene.frames) - 1):
        expected, got = _global_boxes(scene, i + 1)[track], _global_boxes(edited.scene, i)[track]
        assert got[:2] == pytest.approx(expected[:2], abs=1e-6)
    last = len(scene.frames) - 1  # past the track's end: constant velocity
    frame = scene.frames[last]
    ann_last = frame.annotations
    velocity = ann_last.velocities_ego[ann_last.track_tokens.index(track), :2]
    heading = frame.ego.pose_global[2]
    c, s = math.cos(heading), math.sin(heading)
    expected = _global_boxes(scene, last)[track][:2] + 0.5 * np.array([c * velocity[0] - s * velocity[1],
                                                                          s * velocity[0] + c * velocity[1]])
    assert _global_boxes(edited.scene, last)[track][:2] == pytest.approx(expected, abs=1e-6)


def test_add_puts_a_car_into_every_frame_driving_at_its_speed(scene: Scene, editor: DemoWorldSensors) -> None:
    car = AddVehicle(12.0, 0.0, 0.0, 4.0)
    edited = apply_edits(scene, SceneEdits((car,)), editor)
    positions = [_global_boxes(edited.scene, i)[car.track][:2] for i in range(len(scene.frames))]
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps == pytest.approx(np.full(len(steps), 2.0), abs=1e-6)  # 4 m/s over 0.5 s frames
    ann = edited.scene.current_frame.annotations
    assert ann.boxes_ego[ann.track_tokens.index(car.track)][:2] == pytest.approx([12.0, 0.0], abs=1e-9)
    points = edited.scene.current_frame.lidar.load()
    on_car = (np.abs(points[:, 0] - 12.0) < 2.5) & (np.abs(points[:, 1]) < 1.1) & (points[:, 2] > 0.5)
    assert on_car.sum() > 10


def test_a_light_is_set_in_every_frame(scene: Scene, editor: DemoWorldSensors) -> None:
    connector = light_connectors(scene)[0]
    state = dict(scene.current_frame.traffic_lights)[connector]
    edited = apply_edits(scene, SceneEdits((SetLight(connector, not state),)), editor)
    for frame, logged in zip(edited.scene.frames, scene.frames, strict=True):
        lights, before = dict(frame.traffic_lights), dict(logged.traffic_lights)
        if connector in before:
            assert lights[connector] is (not state)
            assert {k: v for k, v in lights.items() if k != connector} == \
                {k: v for k, v in before.items() if k != connector}
    assert edited.cameras_edited and "draws no traffic lights" in edited.sensor_note  # the demo world has no lamps


def test_command_and_ego_speed_change_exactly_the_model_status(scene: Scene) -> None:
    logged = build_model_inputs(scene, FeatureConfig.demo())
    edited = apply_edits(scene, SceneEdits((SetCommand(DrivingCommand.RIGHT), SetEgoSpeed(3.0, -1.0))))
    ego = edited.scene.current_frame.ego
    assert ego.command is DrivingCommand.RIGHT and ego.speed == pytest.approx(3.0)
    assert ego.acceleration_ego[0] == -1.0
    inputs = build_model_inputs(edited.scene, FeatureConfig.demo())
    assert np.array_equal(inputs.camera.numpy(), logged.camera.numpy())
    assert np.array_equal(inputs.lidar.numpy(), logged.lidar.numpy())
    assert not np.array_equal(inputs.status.numpy(), logged.status.numpy())
    assert edited.scene.frames[scene.current_index - 1].ego == scene.frames[scene.current_index - 1].ego


def test_ego_start_moves_the_ego_and_its_past_but_not_the_world_or_its_future(
        scene: Scene, editor: DemoWorldSensors) -> None:
    edited = apply_edits(scene, SceneEdits((ShiftEgoStart(1.0, 0.5, 5.0),)), editor)
    cur = scene.current_index
    expected = local_to_global(np.array([1.0, 0.5, math.radians(5.0)]), scene.current_frame.ego.pose_global)
    assert edited.scene.current_frame.ego.pose_global == pytest.approx(expected, abs=1e-9)
    for i in (0, cur):  # the agents stay where they are in the world
        before, after = _global_boxes(scene, i), _global_boxes(edited.scene, i)
        for track, box in before.items():
            assert after[track][:2] == pytest.approx(box[:2], abs=1e-6)
    assert edited.scene.frames[cur + 1].ego is scene.frames[cur + 1].ego
    assert edited.change.ego_moved and edited.cameras_edited
    assert not np.array_equal(edited.scene.current_frame.lidar.load(), scene.current_frame.lidar.load())


@pytest.mark.parametrize("edits, says", [
    (SceneEdits((RemoveAgent("ffffffffffffffff"),)), "has no agent with track token ffffffffffffffff"),
    (SceneEdits((SetLight("99999", True),)), "lane connector 99999 has no traffic light"),
])
def test_an_edit_that_does_not_fit_the_scene_is_one_line_exit_9(scene: Scene, edits: SceneEdits, says: str) -> None:
    with pytest.raises(EditError) as err:
        apply_edits(scene, edits)
    assert says in str(err.value) and "\n" not in str(err.value) and err.value.exit_code == 9


def test_an_agent_edited_after_its_removal_is_refused(scene: Scene) -> None:
    track, _ = _nearest_agent(scene)
    with pytest.raises(EditError, match="removed by an earlier edit"):
        apply_edits(scene, SceneEdits((RemoveAgent(track), MoveAgent(track, 1.0, 0.0))))


def test_a_log_the_world_did_not_write_gets_lidar_edits_and_says_cameras_not_edited(small_split) -> None:
    from goalflow_core.data.openscene import NavsimDataset

    data_root, split, maps_root = small_split
    scene = NavsimDataset(data_root, split, maps_root).load_scene(NavsimDataset(data_root, split,
                                                                                maps_root).tokens()[0])
    sensors, note = sensor_editor_for(data_root, split, scene)
    assert isinstance(sensors, LoggedSensorEditor) and "cameras not edited" in note
    car = AddVehicle(8.0, 0.0, 0.0, 0.0)
    edited = apply_edits(scene, SceneEdits((car,)), sensors)
    assert not edited.cameras_edited and "cameras not edited" in edited.sensor_note
    current = edited.scene.current_frame
    assert current.cameras is scene.current_frame.cameras or all(
        c.image_bytes is None for c in current.cameras.values())
    points = current.lidar.load()
    on_car = (np.abs(points[:, 0] - 8.0) < 2.5) & (np.abs(points[:, 1]) < 1.1) & (points[:, 2] > 0.2)
    assert on_car.sum() > 10
