"""LogWriter details not covered by the round trip: passthrough JPEGs, missing blobs, non-identity lidar2ego."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.data.writer import (
    FrameRecord,
    LogWriter,
    default_camera_rig,
    deterministic_token,
    encode_jpeg,
    quaternion_from_rotation_matrix,
)
from goalflow_core.errors import MissingFileError
from goalflow_core.geometry import rotation_matrix_from_quaternion


def _lidar2ego() -> np.ndarray:
    transform = np.eye(4)
    transform[:3, :3] = rotation_matrix_from_quaternion(np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)]))
    transform[:3, 3] = [0.5, 0.0, 1.8]
    return transform


def _write_log(root: Path) -> tuple[list[FrameRecord], bytes]:
    rig = default_camera_rig((64, 32))
    jpeg = encode_jpeg(np.full((32, 64, 3), (10, 200, 30), dtype=np.uint8))
    records = []
    with LogWriter(root, "test", "log_x", camera_rig=rig) as log:
        for i in range(5):
            record = FrameRecord(
                token=deterministic_token(f"x{i}"), timestamp_us=1_000_000 + 500_000 * i,
                ego_pose=np.array([10.0 + i, 5.0, 0.1]), roadblock_ids=["7"],
                boxes_ego=np.array([[3.0, 1.0, 0.5, 4.0, 2.0, 1.5, 0.3]]), names=["vehicle"],
                velocities_ego=np.array([[1.0, 2.0, 0.0]]), track_tokens=["a"],
                images={"CAM_F0": jpeg},  # only one camera has a blob
                lidar_points=np.array([[1.0, 2.0, 3.0, 9.0, 4.0, 1.0]], dtype=np.float32),
                lidar2ego=_lidar2ego(),
            )
            log.add_frame(record)
            records.append(record)
    return records, jpeg


def test_passthrough_jpeg_missing_blobs_and_lidar_frame(tmp_path: Path) -> None:
    records, jpeg = _write_log(tmp_path)
    raw = pickle.loads((tmp_path / "navsim_logs/test/log_x.pkl").read_bytes())
    np.testing.assert_allclose(raw[0]["lidar2ego_rotation"], [np.cos(0.2), 0, 0, np.sin(0.2)], atol=1e-12)
    np.testing.assert_allclose(raw[0]["lidar2global"], raw[0]["ego2global"] @ _lidar2ego(), atol=1e-12)
    ds = NavsimDataset(tmp_path, "test", scene_filter=SceneFilter(num_history_frames=2, num_future_frames=2),
                       use_index_cache=False)
    frame = ds.load_scene(records[1].token).current_frame
    assert frame.cameras["CAM_F0"].load_jpeg_bytes() == jpeg  # stored as given, not re-encoded
    with pytest.raises(MissingFileError, match="CAM_B0"):
        frame.cameras["CAM_B0"].load_image()
    # Points are stored in the lidar frame and come back in the ego frame; velocities likewise.
    np.testing.assert_allclose(frame.lidar.load()[0], [1.0, 2.0, 3.0, 9.0, 4.0, 1.0], atol=1e-5)
    np.testing.assert_allclose(frame.annotations.velocities_ego, [[1.0, 2.0, 0.0]], atol=1e-12)
    assert not np.allclose(raw[1]["anns"]["gt_velocity_3d"], [[1.0, 2.0, 0.0]])
    status = ds.sensor_status(records[1].token)
    assert status.lidar and status.cameras_present == 1 and not status.complete


def test_quaternion_from_rotation_matrix_round_trips() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(quaternion_from_rotation_matrix(rotation_matrix_from_quaternion(q)), q, atol=1e-9)


def test_record_length_mismatch_is_rejected(tmp_path: Path) -> None:
    with LogWriter(tmp_path, "s", "l") as log, pytest.raises(ValueError, match="equal length"):
        log.add_frame(FrameRecord(token="a" * 16, timestamp_us=0, ego_pose=np.zeros(3),
                                  boxes_ego=np.zeros((2, 7)), names=["vehicle"], track_tokens=["t"]))
