"""`goalflow-viz scene TOKEN --edit ... --save`: a what-if recording read back with Rerun's reader.

Two real-format splits: a small demo-world split (its log is recovered, so the cameras and the LiDAR are re-rendered
with the edits) and the small real-format split (`small_split`: not demo-world data, so its cameras stay the logged
images and say so, its LiDAR is edited). Plan A is the edited scene's plan, the reference the logged scene's plan
with the same parameters.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import CAMERA_NAMES, Scene
from goalflow_core.edits.lidar import points_in_boxes
from goalflow_core.edits.types import AddVehicle, SceneEdits
from goalflow_core.geometry import global_to_local, local_to_global
from goalflow_core.world.generate import generate_dataset
from goalflow_viz import cli, palette
from goalflow_viz.recording import paths, whatif
from goalflow_viz.recording.blueprint import CAMERAS_NOT_EDITED_VIEW
from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses
from tests.viz.scene_fixture import Recording
from tests.viz.test_blueprint import _read_blueprint
from tests.world.conftest import small_config

PLAN_FLAGS = ("--samples", "8", "--steps", "2", "--seed", "3", "--no-denoise-steps")


def _run(args: list[str]) -> None:
    """The real console entry point, in this process; fails the test on a non-zero exit."""
    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setattr(sys, "argv", ["goalflow-viz", *args])
    try:
        cli.main()
    except SystemExit as exc:
        assert not exc.code, f"exit {exc.code}"
    finally:
        monkeypatch.undo()


def _at_frame(rec: Recording, entity: str, column: str, frame: int) -> list:
    """The value of `column` on `entity` in its row at `frame` on the frame timeline."""
    for batch in rec.batches[entity]:
        if column in batch.schema.names and paths.TIMELINE_FRAME in batch.schema.names:
            for row_frame, value in zip(batch.column(paths.TIMELINE_FRAME).to_pylist(),
                                        batch.column(column).to_pylist(), strict=True):
                if row_frame == frame and value is not None:
                    return value
    raise AssertionError(f"{entity} has no {column} at frame {frame}")


def _whatif_property(rec: Recording) -> dict:
    rows = [b.to_pylist()[0] for b in rec.batches["/__properties/whatif"]]
    return {k: v for row in rows for k, v in row.items() if not k.startswith("rerun.")}


def _camera_view_names(path: Path) -> list[str]:
    views, _, _ = _read_blueprint(path)
    return [v["ViewBlueprint:display_name"][0] for v in views.values()
            if str(v.get("ViewBlueprint:space_origin", [""])[0]).startswith(paths.CAMERAS)]


def _recorded_cloud(rec: Recording) -> np.ndarray:
    return np.array(rec.last(paths.LIDAR, "Points3D:positions"), dtype=np.float64).reshape(-1, 3)


@dataclass(frozen=True)
class WhatIf:
    """One split's what-if recording, the same scene recorded without edits, and the scene as logged."""

    rec: Recording
    path: Path
    plain: Path
    scene: Scene
    edits: SceneEdits
    removed: str
    moved: str


def _track_box(scene: Scene, track: str) -> np.ndarray:
    ann = scene.current_frame.annotations
    return np.asarray(ann.boxes_ego[list(ann.track_tokens).index(track)], dtype=np.float64)


def _record(data_args: list[str], scene: Scene, edits: list[str], removed: str, moved: str, folder: Path) -> WhatIf:
    out, plain = folder / "whatif.rrd", folder / "plain.rrd"
    base = ["scene", scene.token, *data_args, *PLAN_FLAGS]
    _run([*base, *(f"--edit={e}" for e in edits), "--save", str(out)])
    _run([*base, "--save", str(plain)])
    return WhatIf(Recording(out), out, plain, scene, SceneEdits.parse(edits), removed, moved)


@pytest.fixture(scope="module")
def demo_whatif(tmp_path_factory: pytest.TempPathFactory) -> WhatIf:
    """A 1-log, 14-frame demo-world split: the vehicle with the most LiDAR returns removed, the next one moved 3 m
    ahead, a light turned green, the command turned left and the ego's speed set to 4 m/s."""
    root = tmp_path_factory.mktemp("whatif_world")
    config = small_config(frames_per_log=14)
    generate_dataset(root, config)
    dataset = NavsimDataset(root, config.split)
    scene = dataset.load_scene(dataset.tokens()[0])
    ann, cloud = scene.current_frame.annotations, scene.current_frame.lidar.load()
    vehicles = [t for t, n in zip(ann.track_tokens, ann.names, strict=True) if str(n) == "vehicle"]
    returns = {t: int(points_in_boxes(cloud, _track_box(scene, t)[None]).sum()) for t in vehicles}
    removed, moved = sorted(vehicles, key=returns.__getitem__, reverse=True)[:2]
    assert returns[removed] >= 10 and returns[moved] >= 1  # the removal is visible in the cloud
    connector = str(scene.current_frame.traffic_lights[0][0])
    edits = [f"remove={removed}", f"move={moved}:3,0", f"light={connector}:green", "command=left", "ego_speed=4"]
    folder = tmp_path_factory.mktemp("whatif_demo_out")
    return _record(["--data-root", str(root), "--split", config.split], scene, edits, removed, moved, folder)


@pytest.fixture(scope="module")
def real_whatif(small_split, tmp_path_factory: pytest.TempPathFactory) -> WhatIf:
    """The small real-format split (not demo-world data): one agent removed, one shifted 1.5 s along its track, a
    parked car added, its light turned green and the ego's start moved (so the recording's frame is the edited
    one)."""
    data_root, split, maps_root = small_split
    dataset = NavsimDataset(data_root, split, maps_root=maps_root)
    scene = dataset.load_scene(dataset.tokens()[0])
    removed, moved = list(scene.current_frame.annotations.track_tokens)[:2]
    connector = str(scene.current_frame.traffic_lights[0][0])
    edits = [f"remove={removed}", f"shift={moved}:1.5", "add=12,-3.5,0,0", f"light={connector}:green",
             "ego_start=1,0.5,5"]
    folder = tmp_path_factory.mktemp("whatif_real_out")
    args = ["--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split]
    return _record(args, scene, edits, removed, moved, folder)


# ---------------------------------------------------------------------------------------------------- the plans


def test_plan_a_is_the_edited_scenes_plan_and_the_reference_the_logged_scenes(demo_whatif: WhatIf) -> None:
    records = read_recorded_poses(demo_whatif.path)
    plan_a = latest_poses(records, paths.PLAN_OUTPUT).poses
    reference = latest_poses(records, paths.PLAN_REFERENCE_OUTPUT).poses
    logged = latest_poses(read_recorded_poses(demo_whatif.plain), paths.PLAN_OUTPUT).poses
    np.testing.assert_allclose(reference, logged, atol=1e-5)  # the reference: the logged scene, same parameters
    assert not np.allclose(plan_a, reference, atol=1e-3)  # the edits (command left, an agent gone) change the plan
    rec = demo_whatif.rec
    assert rec.last(paths.PLAN_REFERENCE_OUTPUT, "LineStrips3D:colors") == [
        int.from_bytes(bytes((*palette.REFERENCE.colour, 255)), "big")]
    a_pdms = rec.last(paths.compare_metric("a", "output", "pdms"), "Scalars:scalars")[0]
    b_pdms = rec.last(paths.compare_metric("b", "output", "pdms"), "Scalars:scalars")[0]
    plain_pdms = Recording(demo_whatif.plain).last(paths.trajectory_metric("output", "pdms"), "Scalars:scalars")[0]
    assert b_pdms == pytest.approx(plain_pdms)
    assert a_pdms == pytest.approx(rec.last(paths.trajectory_metric("output", "pdms"), "Scalars:scalars")[0])


def test_the_summary_lists_the_edits_and_compares_what_if_with_logged(demo_whatif: WhatIf) -> None:
    summary = demo_whatif.rec.last(paths.SUMMARY, "TextDocument:text")[0]
    section = summary.split("## What-if edits", 1)[1].split("## Comparison", 1)[0]
    for edit in demo_whatif.edits:
        assert f"{edit.describe()} (`--edit {edit.text}`)" in section
    assert "re-rendered by the demo world" in section and "cameras not edited" not in summary
    changed = next(line for line in summary.splitlines() if line.startswith("changed: "))
    assert changed == "changed: " + "; ".join(demo_whatif.edits.describe())  # the edits, no parameter changed
    assert "**Δ PDMS (what-if − logged scene): " in summary and "| metric | logged scene | what-if | Δ |" in summary
    assert "driving command: **left**, speed 4.00 m/s" in summary  # the scene section describes the edited scene
    log = [line[0] for line in demo_whatif.rec.column(paths.LOG, "TextLog:text")]
    for i, edit in enumerate(demo_whatif.edits, 1):
        assert f"what-if edit {i}: {edit.describe()} (--edit {edit.text})" in log
    assert f"what-if ({len(demo_whatif.edits)} edits)" in (demo_whatif.rec.recording_name() or "")


def test_the_saved_file_says_what_was_edited(demo_whatif: WhatIf, real_whatif: WhatIf) -> None:
    for case, cameras_edited in ((demo_whatif, True), (real_whatif, False)):
        prop = _whatif_property(case.rec)
        assert SceneEdits.parse(prop["edits"]) == case.edits  # the --edit texts read back into the same edits
        assert prop["descriptions"] == case.edits.describe()
        assert prop["cameras_edited"] == [cameras_edited]
    assert "/__properties/whatif" not in Recording(demo_whatif.plain).entity_paths


# ---------------------------------------------------------------------------------------------------- sensors


def test_the_recorded_lidar_is_the_edited_cloud(demo_whatif: WhatIf) -> None:
    removed, moved = _track_box(demo_whatif.scene, demo_whatif.removed), _track_box(demo_whatif.scene,
                                                                                     demo_whatif.moved)
    moved_to = moved.copy()
    moved_to[0] += 3.0
    logged = demo_whatif.scene.current_frame.lidar.load()
    recorded = _recorded_cloud(demo_whatif.rec)
    plain = _recorded_cloud(Recording(demo_whatif.plain))
    np.testing.assert_allclose(plain, logged[:, :3], atol=1e-4)  # a plain recording holds the logged cloud
    assert points_in_boxes(logged, removed[None]).sum() >= 10
    assert points_in_boxes(recorded, removed[None]).sum() == 0  # the removed car's returns are gone
    assert points_in_boxes(recorded, moved_to[None]).sum() > 0  # the moved car is hit where it is now


def test_the_recorded_cameras_are_what_the_model_saw(demo_whatif: WhatIf, real_whatif: WhatIf) -> None:
    def changed(case: WhatIf) -> list[str]:
        cameras = case.scene.current_frame.cameras
        return [name for name in CAMERA_NAMES if bytes(case.rec.last(paths.camera(name), "EncodedImage:blob")[0])
                != cameras[name].load_jpeg_bytes()]

    assert "CAM_F0" in changed(demo_whatif)  # re-rendered by the demo world: the edited cars ahead are seen
    assert changed(real_whatif) == []  # a real log's images, as logged


def test_the_recorded_agent_boxes_are_the_edited_ones(demo_whatif: WhatIf) -> None:
    current = demo_whatif.scene.current_index
    centres = np.array(_at_frame(demo_whatif.rec, paths.AGENT_BOXES, "Boxes3D:centers", current))
    removed, moved = _track_box(demo_whatif.scene, demo_whatif.removed), _track_box(demo_whatif.scene,
                                                                                     demo_whatif.moved)
    distance = lambda xy: np.min(np.hypot(*(centres[:, :2] - xy).T))  # noqa: E731
    assert distance(removed[:2]) > 0.5 and distance(moved[:2]) > 0.5
    assert distance(moved[:2] + [3.0, 0.0]) < 1e-3
    plain = np.array(_at_frame(Recording(demo_whatif.plain), paths.AGENT_BOXES, "Boxes3D:centers", current))
    assert len(centres) == len(plain) - 1
    labels = _at_frame(demo_whatif.rec, paths.AGENT_BOXES, "Boxes3D:labels", current)
    tracks = [label.split()[-1] for label in labels]  # hovering a box shows the track token an --edit names
    assert demo_whatif.moved in tracks and demo_whatif.removed not in tracks and len(tracks) == len(centres)


# ---------------------------------------------------------------------------------------------------- the marks


def test_a_removed_agent_is_a_grey_ghost_labelled_with_its_track(demo_whatif: WhatIf) -> None:
    rec, box = demo_whatif.rec, _track_box(demo_whatif.scene, demo_whatif.removed)
    np.testing.assert_allclose(rec.last(paths.WHATIF_REMOVED, "Boxes3D:centers"), [box[:3]], atol=1e-4)
    np.testing.assert_allclose(rec.last(paths.WHATIF_REMOVED, "Boxes3D:half_sizes"), [box[3:6] / 2], atol=1e-4)
    assert rec.last(paths.WHATIF_REMOVED, "Boxes3D:labels") == [f"removed {demo_whatif.removed}"]
    assert rec.last(paths.WHATIF_REMOVED, "Boxes3D:colors") == [
        int.from_bytes(bytes((*whatif.GHOST_COLOUR, 255)), "big")]


def _on_outline(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(N,) bool: which points lie on the surface edges of a (7,) box (within 1 cm)."""
    local = global_to_local(np.stack([points[:, 0], points[:, 1], np.zeros(len(points))], 1),
                            np.array([box[0], box[1], box[6]]))
    offsets = np.abs(np.stack([local[:, 0], local[:, 1], points[:, 2] - box[2]], 1)) - box[3:6] / 2
    on_face = np.abs(offsets) < 0.01
    return (on_face.sum(1) >= 2) & np.all(offsets < 0.01, axis=1)


def test_a_moved_agents_logged_box_is_dashed_with_an_arrow_to_where_it_is(demo_whatif: WhatIf) -> None:
    rec, box = demo_whatif.rec, _track_box(demo_whatif.scene, demo_whatif.moved)
    dashes = np.array(rec.last(paths.WHATIF_MOVED_FROM, "LineStrips3D:strips"), dtype=np.float64)
    assert dashes.shape[1:] == (2, 3) and len(dashes) > 12 * 3  # each of the 12 edges drawn as several dashes
    assert _on_outline(dashes.reshape(-1, 3), box).all()  # every dash lies on the logged box's edges
    lengths = np.linalg.norm(dashes[:, 1] - dashes[:, 0], axis=1)
    assert lengths.max() <= whatif.DASH_M + 1e-5
    edge_total = 4 * (box[3] + box[4] + box[5])
    assert lengths.sum() < 0.8 * edge_total  # gaps: not a solid outline
    labels = rec.last(paths.WHATIF_MOVED_FROM, "LineStrips3D:labels")
    assert set(labels) == {f"{demo_whatif.moved}: where the log has it"}
    np.testing.assert_allclose(np.array(rec.last(paths.WHATIF_MOVES, "Arrows3D:vectors"))[0, :2], [3.0, 0.0],
                               atol=1e-4)
    assert paths.WHATIF_EGO_LOGGED not in rec.entity_paths  # the ego's start was not moved


def test_a_plain_recording_draws_no_what_if_marks(demo_whatif: WhatIf) -> None:
    plain = Recording(demo_whatif.plain)
    assert not {p for p in plain.entity_paths if p.startswith(paths.WHATIF) or p.endswith("whatif_note")}
    summary = plain.last(paths.SUMMARY, "TextDocument:text")[0]
    assert "What-if" not in summary and "## Comparison" not in summary


# ---------------------------------------------------------------------------------------------------- a real log


def test_a_real_logs_cameras_say_they_were_not_edited(real_whatif: WhatIf, demo_whatif: WhatIf) -> None:
    rec = real_whatif.rec
    for name in CAMERA_NAMES:
        assert rec.last(paths.camera_note(name), "Points2D:labels") == [whatif.CAMERAS_NOT_EDITED_NOTE]
    assert all(CAMERAS_NOT_EDITED_VIEW in n for n in _camera_view_names(real_whatif.path))
    assert len(_camera_view_names(real_whatif.path)) == len(CAMERA_NAMES)
    summary = rec.last(paths.SUMMARY, "TextDocument:text")[0]
    assert "**cameras not edited**" in summary.split("## Comparison", 1)[0]
    warnings = [t[0] for t, level in zip(rec.column(paths.LOG, "TextLog:text"), rec.column(paths.LOG, "TextLog:level"),
                                          strict=True) if level == ["WARN"]]
    assert any(t.startswith("what-if sensors: cameras not edited") for t in warnings)
    # the demo world's re-rendered cameras carry no such note
    assert not any(p.endswith("whatif_note") for p in demo_whatif.rec.entity_paths)
    assert not any(CAMERAS_NOT_EDITED_VIEW in n for n in _camera_view_names(demo_whatif.path))


def test_a_moved_ego_start_draws_everything_in_the_edited_frame(real_whatif: WhatIf) -> None:
    scene, rec = real_whatif.scene, real_whatif.rec
    logged_pose = np.asarray(scene.current_frame.ego.pose_global, dtype=np.float64)
    edited_pose = local_to_global(np.array([1.0, 0.5, np.radians(5.0)]), logged_pose)

    def in_view(local_xy_yaw: np.ndarray) -> np.ndarray:  # logged ego frame -> the edited one
        return global_to_local(local_to_global(local_xy_yaw, logged_pose), edited_pose)

    box = _track_box(scene, real_whatif.removed)
    ghost = np.array(rec.last(paths.WHATIF_REMOVED, "Boxes3D:centers"))[0]
    np.testing.assert_allclose(ghost[:2], in_view(box[[0, 1, 6]])[:2], atol=1e-3)
    shifted = np.array(rec.last(paths.WHATIF_MOVED_FROM, "LineStrips3D:strips"), dtype=np.float64).reshape(-1, 3)
    logged_box = _track_box(scene, real_whatif.moved)
    view_box = logged_box.copy()
    view_box[[0, 1, 6]] = in_view(logged_box[[0, 1, 6]])
    assert _on_outline(shifted, view_box).all()
    ego = np.array(rec.last(paths.WHATIF_EGO_LOGGED, "LineStrips3D:strips"), dtype=np.float64).reshape(-1, 3)
    assert _on_outline(ego, whatif.ego_box(in_view(np.zeros(3)))).all()
    # the reference (the logged scene's plan) is drawn in the edited frame too
    reference = latest_poses(read_recorded_poses(real_whatif.path), paths.PLAN_REFERENCE_OUTPUT).poses[0]
    logged = latest_poses(read_recorded_poses(real_whatif.plain), paths.PLAN_OUTPUT).poses[0]
    np.testing.assert_allclose(reference, in_view(logged.astype(np.float64)), atol=1e-3)


def _added(case: WhatIf) -> AddVehicle:
    return next(e for e in case.edits if isinstance(e, AddVehicle))


def test_an_added_vehicle_is_outlined_and_labelled_where_the_edit_put_it(real_whatif: WhatIf) -> None:
    rec, add = real_whatif.rec, _added(real_whatif)
    assert rec.last(paths.WHATIF_ADDED, "Boxes3D:labels") == [f"added {add.track}"]
    np.testing.assert_allclose(np.array(rec.last(paths.WHATIF_ADDED, "Boxes3D:centers"))[0, :2],
                               _edited_frame(real_whatif.scene, np.array([12.0, -3.5, 0.0]))[:2], atol=1e-3)


def _edited_frame(scene: Scene, logged_local: np.ndarray) -> np.ndarray:
    """(..., 3) poses of the logged current ego frame in the edited one (the ego's start moved by 1, 0.5, 5°)."""
    logged_pose = np.asarray(scene.current_frame.ego.pose_global, dtype=np.float64)
    edited_pose = local_to_global(np.array([1.0, 0.5, np.radians(5.0)]), logged_pose)
    return global_to_local(local_to_global(logged_local, logged_pose), edited_pose)


def test_a_real_logs_lidar_loses_the_removed_agent_and_gains_the_added_one(real_whatif: WhatIf) -> None:
    scene, rec = real_whatif.scene, real_whatif.rec
    recorded = _recorded_cloud(rec)
    box = _track_box(scene, real_whatif.removed)
    box[[0, 1, 6]] = _edited_frame(scene, box[[0, 1, 6]])
    assert points_in_boxes(recorded, box[None]).sum() == 0
    add = _added(real_whatif)
    added = np.array([*_edited_frame(scene, np.array([12.0, -3.5, 0.0]))[:2], add.size[2] / 2, *add.size, 0.0])
    added[6] = _edited_frame(scene, np.array([12.0, -3.5, 0.0]))[2]
    logged = scene.current_frame.lidar.load()
    assert points_in_boxes(logged, added[None]).sum() <= 2  # (a random logged point or two may fall there)
    assert points_in_boxes(recorded, added[None]).sum() > 20  # the added car is cast into the logged cloud
