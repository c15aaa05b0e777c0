"""Bad input data: every fault becomes one of our errors with a message that says what to do,
or a reported degradation; never a foreign exception type. Fixtures are the real formats, damaged by hand."""

from __future__ import annotations

import json
import pickle
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import torch

from goalflow_core.data import map_types as mt
from goalflow_core.data.gpkg import open_gpkg, read_gpkg_layer
from goalflow_core.data.index import build_split_index
from goalflow_core.data.nuplan_map import CityMap, MapRepository
from goalflow_core.data.openscene import NavsimDataset, check_split_layout
from goalflow_core.data.sensors import decode_jpeg_rgb, read_image_rgb, read_jpeg_bytes
from goalflow_core.data.types import DrivingCommand
from goalflow_core.errors import CheckpointMismatch, CorruptLogError, DataRootError, MapError
from goalflow_core.model.checkpoint import load_checkpoint, load_official_checkpoint
from tests.data_fixtures import LOCATION, SmallSplit

MAP_VERSION = "9.15.1915"


@pytest.fixture()
def split_copy(small_split_info: SmallSplit, tmp_path: Path) -> Path:
    """A writable copy of the small split (logs, sensors, map), without its index cache."""
    root = tmp_path / "root"
    shutil.copytree(small_split_info.data_root, root, ignore=shutil.ignore_patterns(".goalflow_index"))
    return root


def _map_file(root: Path) -> Path:
    return next((root / "maps" / LOCATION).glob("*/map.gpkg"))


# ------------------------------------------------------------------------------------------------ camera images
def test_a_zero_byte_jpeg_is_a_corrupt_log_error_not_a_cv2_assertion(tmp_path: Path) -> None:
    empty = tmp_path / "CAM_F0.jpg"
    empty.write_bytes(b"")
    with pytest.raises(CorruptLogError, match=r"empty \(0 bytes\)"):
        read_jpeg_bytes(empty, "CAM_F0")
    with pytest.raises(CorruptLogError, match="empty"):
        decode_jpeg_rgb(b"", "CAM_F0")
    with pytest.raises(CorruptLogError, match="could not be decoded"):
        decode_jpeg_rgb(b"\xff\xd8garbage", "CAM_F0")


def test_a_png_stored_as_jpg_decodes_like_navsims_pil_loader(tmp_path: Path) -> None:
    import cv2

    image = np.zeros((6, 10, 3), dtype=np.uint8)
    image[..., 0] = 200  # red in RGB
    path = tmp_path / "CAM_F0.jpg"
    ok, data = cv2.imencode(".png", image[..., ::-1])
    assert ok
    path.write_bytes(data.tobytes())
    rgb = read_image_rgb(path, "CAM_F0")
    assert rgb.shape == (6, 10, 3) and rgb[0, 0].tolist() == [200, 0, 0]


# ------------------------------------------------------------------------------------------------ maps
def test_a_gpkg_with_a_dropped_layer_table_is_a_map_error(split_copy: Path) -> None:
    path = _map_file(split_copy)
    with sqlite3.connect(path) as conn:  # the table goes, its gpkg_contents / gpkg_geometry_columns rows stay
        conn.execute(f'DROP TABLE "{mt.LAYER_LANES}"')
    conn = open_gpkg(path)
    try:
        with pytest.raises(MapError, match="damaged"):
            read_gpkg_layer(conn, mt.LAYER_LANES, str(path))
    finally:
        conn.close()
    with pytest.raises(MapError, match=f"lists layer '{mt.LAYER_LANES}' but has no such table"):
        CityMap(path, LOCATION)
    city, reason = MapRepository(split_copy / "maps").try_get(LOCATION)
    assert city is None and "re-download the nuPlan maps" in reason


@pytest.mark.parametrize("damage", ["random_gpkg", "garbage_json", "unknown_location"])
def test_a_broken_or_missing_map_gives_a_reason(split_copy: Path, damage: str) -> None:
    maps = split_copy / "maps"
    if damage == "random_gpkg":
        _map_file(split_copy).write_bytes(np.random.default_rng(0).bytes(4096))
        expected = "not a GeoPackage"
    elif damage == "garbage_json":
        (maps / "nuplan-maps-v1.0.json").write_text("{garbage")
        expected = "not valid nuPlan maps metadata"
    else:
        (maps / "nuplan-maps-v1.0.json").write_text(json.dumps({"us-ma-boston": {"version": MAP_VERSION}}))
        expected = f"no entry for '{LOCATION}'"
    city, reason = MapRepository(maps).try_get(LOCATION)
    assert city is None and expected in reason


# ------------------------------------------------------------------------------------------------ index cache
def test_an_index_cache_with_matching_key_but_bad_values_is_rebuilt(split_copy: Path) -> None:
    log_dir = split_copy / "navsim_logs" / "mini"
    cache_path = build_split_index(log_dir).stats.cache_path
    content = json.loads(cache_path.read_text())
    victim = sorted(content["logs"])[0]
    content["logs"][victim]["summary"]["commands"][0] = 7  # size and mtime of the pickle still match
    cache_path.write_text(json.dumps(content))
    rebuilt = build_split_index(log_dir)
    assert rebuilt.stats.rebuilt == [victim] and rebuilt.stats.unpickled == [victim]
    assert set(rebuilt.logs[victim].commands.tolist()) <= {c.value for c in DrivingCommand}
    assert json.loads(cache_path.read_text())["logs"][victim]["summary"]["commands"][0] != 7  # cache repaired
    ds = NavsimDataset(split_copy, "mini")
    assert all(isinstance(row.command, DrivingCommand) for row in ds.index_rows())


@pytest.mark.parametrize("field, value", [("speeds", float("nan")), ("tokens", 5), ("has_route", 3),
                                          ("lidar_paths", None)])
def test_other_bad_cache_values_are_rebuilt_too(split_copy: Path, field: str, value: object) -> None:
    log_dir = split_copy / "navsim_logs" / "mini"
    cache_path = build_split_index(log_dir).stats.cache_path
    content = json.loads(cache_path.read_text())
    victim = sorted(content["logs"])[1]
    content["logs"][victim]["summary"][field][0] = value
    cache_path.write_text(json.dumps(content))
    assert build_split_index(log_dir).stats.rebuilt == [victim]


# ------------------------------------------------------------------------------------------------ logs
def _rewrite_log(root: Path, edit) -> str:  # noqa: ANN001
    path = sorted((root / "navsim_logs" / "mini").glob("*.pkl"))[0]
    frames = pickle.loads(path.read_bytes())
    edit(frames)
    path.write_bytes(pickle.dumps(frames))
    return path.stem


@pytest.mark.parametrize("key, value", [("ego2global_translation", [np.nan, 0.0, 0.0]),
                                        ("ego2global_rotation", [np.inf, 0.0, 0.0, 0.0]),
                                        ("ego_dynamic_state", [np.nan, np.nan, 0.0, 0.0])])
def test_a_non_finite_ego_pose_is_a_corrupt_log_error(split_copy: Path, key: str, value: list) -> None:
    def poison(frames: list[dict]) -> None:
        for frame in frames:
            frame[key] = np.asarray(value)

    log = _rewrite_log(split_copy, poison)
    ds = NavsimDataset(split_copy, "mini", use_index_cache=False)
    token = next(t for t in ds.tokens() if ds.index_row(t).log_name == log)
    with pytest.raises(CorruptLogError, match=f"{key} is not finite.*re-download"):
        ds.load_scene(token)


def test_logs_sharing_frame_tokens_are_reported_and_read_their_own_sensor_paths(split_copy: Path) -> None:
    logs = split_copy / "navsim_logs" / "mini"
    original = sorted(logs.glob("*.pkl"))[0]
    copy_name = "2099.01.01.00.00.00_veh-99_00000_00001"  # sorts last: it takes the scenes over, as in NAVSIM
    shutil.copy(original, logs / f"{copy_name}.pkl")
    ds = NavsimDataset(split_copy, "mini", use_index_cache=False)
    shared = ds.shared_tokens()
    assert list(shared) == [(original.stem, copy_name)] and shared[(original.stem, copy_name)] > 0
    taken = [t for t in ds.tokens() if ds.index_row(t).log_name == copy_name]
    assert taken and not any(ds.index_row(t).log_name == original.stem for t in taken)
    assert len(ds.tokens()) == len(set(ds.tokens()))
    # the copy's frames point at the original's sensor folders; there is no <copy_name>/ folder at all
    assert not (split_copy / "sensor_blobs" / "mini" / copy_name).exists()
    assert ds.sensor_status(taken[0]).complete
    assert ds.load_scene(taken[0]).current_frame.cameras["CAM_F0"].load_jpeg_bytes()[:2] == b"\xff\xd8"


def test_a_data_root_that_is_a_file_says_so(tmp_path: Path) -> None:
    root = tmp_path / "root.tar"
    root.write_bytes(b"not a folder")
    with pytest.raises(DataRootError, match="is a file, not a folder"):
        check_split_layout(root, "mini")
    (tmp_path / "r2").mkdir()
    (tmp_path / "r2" / "navsim_logs").write_text("")
    with pytest.raises(DataRootError, match="navsim_logs is a file, not a folder"):
        check_split_layout(tmp_path / "r2", "mini")


# ------------------------------------------------------------------------------------------------ checkpoints
def test_random_bytes_as_a_checkpoint_are_always_checkpoint_mismatch(tmp_path: Path) -> None:
    rng = np.random.default_rng(13)
    path = tmp_path / "junk.ckpt"
    heads = [b"", b"\x80\x02", b"PK\x03\x04", b"\x80\x04\x95"]  # bare junk, legacy pickle, zip, protocol 4
    for i in range(60):
        path.write_bytes(heads[i % len(heads)] + rng.bytes(int(rng.integers(1, 3000))))
        for load in (load_checkpoint, lambda p: load_official_checkpoint(torch.nn.Linear(1, 1), p),
                     lambda p: load_official_checkpoint(torch.nn.Linear(1, 1), p, trust_pickle=True)):
            with pytest.raises(CheckpointMismatch) as info:
                load(path)
            message = str(info.value)
            assert "trust_pickle" not in message and "beyond tensors" not in message, message
            assert "checkpoint" in message and "\n" not in message


def test_a_checkpoint_with_pickled_objects_names_the_cli_flag(tmp_path: Path) -> None:
    import argparse

    path = tmp_path / "lightning.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": argparse.Namespace(lr=1e-4)}, path)
    with pytest.raises(CheckpointMismatch, match=r"argparse\.Namespace.*--trust-checkpoint"):
        load_official_checkpoint(torch.nn.Linear(1, 1), path)
    with pytest.raises(CheckpointMismatch, match=r"--vocabulary FILE\.npy.*--trust-checkpoint"):
        load_checkpoint(path)  # our loader: the file is an official one, which needs the vocabulary too


def test_a_damaged_goalflow_checkpoint_is_a_mismatch(tmp_path: Path) -> None:
    path = tmp_path / "ours.pt"
    torch.save({"format": "goalflow-viz", "version": 1, "config": {"name": 3}, "traj": [], "vocabulary": 1}, path)
    with pytest.raises(CheckpointMismatch, match="damaged goalflow-viz checkpoint"):
        load_checkpoint(path)
