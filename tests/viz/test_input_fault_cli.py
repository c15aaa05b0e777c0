"""Bad input data as a user meets it on the command line: a fault that stops a scene is one
`error:` line and a non-zero exit; a fault that only degrades it is one `warning:` line on stderr and the recording
is still written. Never a traceback."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest

from goalflow_viz import camera_images
from goalflow_viz.recording import paths
from tests.data_fixtures import LOCATION, build_small_split
from tests.viz.scene_fixture import Recording, run_cli

LOG = "2021.05.12.22.00.38_veh-35_01008_01518"


@pytest.fixture(scope="module")
def one_log_split(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One real-format log of 14 frames = one scene (4 history + 10 future), with its map."""
    root = tmp_path_factory.mktemp("one_log")
    build_small_split(root, num_logs=1, frames_per_log=14)
    return root


@pytest.fixture()
def root(one_log_split: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "root"
    shutil.copytree(one_log_split, copy, ignore=shutil.ignore_patterns(".goalflow_index"))
    return copy


def _camera_files(root: Path, camera: str) -> list[Path]:
    return sorted((root / "sensor_blobs" / "mini" / LOG / camera).glob("*.jpg"))


def _scene(monkeypatch, capsys, root: Path, *extra: str) -> tuple[int, str, str, Path]:  # noqa: ANN001
    out = root.parent / "out.rrd"
    code, stdout, stderr = run_cli(monkeypatch, capsys, "scene", "--data-root", str(root), "--split", "mini",
                                   "--save", str(out), "--no-metrics", *extra)
    assert "Traceback" not in stderr
    return code, stdout, stderr, out


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("warning: ")]


def _errors(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("error: ")]


def test_a_zero_byte_model_camera_is_one_error_line(monkeypatch, capsys, root: Path) -> None:
    for path in _camera_files(root, "CAM_F0"):
        path.write_bytes(b"")
    code, _, stderr, out = _scene(monkeypatch, capsys, root)
    assert code == 4 and not out.exists()
    assert len(_errors(stderr)) == 1 and "CAM_F0" in _errors(stderr)[0] and "empty (0 bytes)" in stderr
    assert stderr.strip().splitlines() == _errors(stderr)  # no "left out" warning before the error


def test_a_zero_byte_or_missing_display_camera_is_a_warning(monkeypatch, capsys, root: Path) -> None:
    for path in _camera_files(root, "CAM_B0"):
        path.write_bytes(b"")
    for path in _camera_files(root, "CAM_L2"):
        path.unlink()
    code, _, stderr, out = _scene(monkeypatch, capsys, root)
    assert code == 0 and out.is_file()
    lines = _warnings(stderr)
    assert any("camera CAM_B0 left out" in line and "empty" in line for line in lines), stderr
    assert any("camera CAM_L2 left out" in line and "not found" in line for line in lines), stderr


def test_a_png_stored_as_jpg_is_recorded_as_png(monkeypatch, capsys, root: Path) -> None:
    image = np.full((90, 160, 3), 77, dtype=np.uint8)
    ok, data = cv2.imencode(".png", image)
    assert ok
    for path in _camera_files(root, "CAM_F0"):
        path.write_bytes(data.tobytes())
    code, _, stderr, out = _scene(monkeypatch, capsys, root)
    assert code == 0 and out.is_file() and not _errors(stderr)
    assert camera_images.image_header(data.tobytes()) == ("image/png", 160, 90)
    recording = Recording(out)
    assert recording.last(paths.camera("CAM_F0"), "EncodedImage:media_type") == ["image/png"]
    assert recording.last(paths.camera("CAM_F0"), "Pinhole:resolution") == [[160.0, 90.0]]


@pytest.mark.parametrize("damage", ["dropped_table", "random_gpkg", "garbage_json", "unknown_location", "no_maps"])
def test_a_broken_or_missing_map_is_a_warning_on_stderr(monkeypatch, capsys, root: Path, damage: str) -> None:
    maps = root / "maps"
    gpkg = next((maps / LOCATION).glob("*/map.gpkg"))
    if damage == "dropped_table":
        with sqlite3.connect(gpkg) as conn:
            conn.execute('DROP TABLE "lanes_polygons"')
        why = "has no such table"
    elif damage == "random_gpkg":
        gpkg.write_bytes(np.random.default_rng(1).bytes(5000))
        why = "not a GeoPackage"
    elif damage == "garbage_json":
        (maps / "nuplan-maps-v1.0.json").write_text("{garbage")
        why = "not valid nuPlan maps metadata"
    elif damage == "unknown_location":
        (maps / "nuplan-maps-v1.0.json").write_text(json.dumps({"sg-one-north": {"version": "9.17.1964"}}))
        why = f"no entry for '{LOCATION}'"
    else:
        shutil.rmtree(maps)
        why = "does not exist"
    code, _, stderr, out = _scene(monkeypatch, capsys, root)
    assert code == 0 and out.is_file()
    lines = [line for line in _warnings(stderr) if "has no map" in line]
    assert len(lines) == 1 and why in lines[0], stderr


def test_junk_checkpoint_is_one_line_with_the_right_cause(monkeypatch, capsys, root: Path) -> None:
    junk = root.parent / "model.ckpt"
    junk.write_bytes(np.random.default_rng(2).bytes(3000))
    code, _, stderr, out = _scene(monkeypatch, capsys, root, "--checkpoint", str(junk))
    assert code == 7 and not out.exists()
    assert _errors(stderr) == [f"error: {junk} is not a torch checkpoint (neither a zip archive nor a pickle); pass "
                               "the .pt/.ckpt file that training or the GoalFlow release wrote"]


def test_a_nan_ego_pose_is_one_error_line(monkeypatch, capsys, root: Path) -> None:
    import pickle

    path = root / "navsim_logs" / "mini" / f"{LOG}.pkl"
    frames = pickle.loads(path.read_bytes())
    frames[3]["ego2global_translation"] = np.array([np.nan, np.nan, 0.0])  # the current frame
    path.write_bytes(pickle.dumps(frames))
    code, _, stderr, out = _scene(monkeypatch, capsys, root)
    assert code == 4 and not out.exists()
    assert len(_errors(stderr)) == 1 and "ego2global_translation is not finite" in stderr


def test_shared_frame_tokens_are_a_warning_and_the_scene_still_loads(monkeypatch, capsys, root: Path) -> None:
    logs = root / "navsim_logs" / "mini"
    copy = "2099.01.01.00.00.00_veh-99_00000_00001"
    shutil.copy(logs / f"{LOG}.pkl", logs / f"{copy}.pkl")
    code, stdout, stderr = run_cli(monkeypatch, capsys, "list", "--data-root", str(root), "--split", "mini")
    assert code == 0 and "Traceback" not in stderr
    lines = _warnings(stderr)
    assert len(lines) == 1 and f"logs {LOG}, {copy} share 14 frame tokens" in lines[0] and copy in lines[0]
    row = next(line for line in stdout.splitlines() if copy in line)
    assert " all " in row  # its sensors are where its frames say, under the original log's folder
    code, _, stderr, out = _scene(monkeypatch, capsys, root)
    assert code == 0 and out.is_file() and "share 14 frame tokens" in stderr


def test_a_data_root_that_is_a_file_is_one_line(monkeypatch, capsys, tmp_path: Path) -> None:
    not_a_folder = tmp_path / "openscene.tar"
    not_a_folder.write_bytes(b"x")
    code, _, stderr = run_cli(monkeypatch, capsys, "list", "--data-root", str(not_a_folder))
    assert code == 2 and "Traceback" not in stderr
    assert _errors(stderr) == [f"error: data root {not_a_folder} is a file, not a folder; pass the folder that holds "
                               "navsim_logs/ and sensor_blobs/ as --data-root or OPENSCENE_DATA_ROOT"]


def test_an_index_cache_with_bad_values_is_rebuilt_not_a_traceback(monkeypatch, capsys, root: Path) -> None:
    code, _, _ = run_cli(monkeypatch, capsys, "list", "--data-root", str(root), "--split", "mini")
    cache = root / "navsim_logs" / ".goalflow_index" / "mini.json"
    content = json.loads(cache.read_text())
    content["logs"][LOG]["summary"]["commands"] = [7] * len(content["logs"][LOG]["summary"]["commands"])
    cache.write_text(json.dumps(content))
    code, stdout, stderr = run_cli(monkeypatch, capsys, "list", "--data-root", str(root), "--split", "mini")
    assert code == 0 and "Traceback" not in stderr and "DrivingCommand" not in stderr
    assert "straight" in stdout or "left" in stdout
