"""Binary PCD writing and reading (nuPlan MergedPointCloud format)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from goalflow_core.data.pcd import (
    PCD_FIELDS,
    decode_pcd_points,
    encode_binary_pcd,
    parse_pcd_fields,
    read_pcd_points,
    write_binary_pcd,
)
from goalflow_core.data.sensors import read_lidar_points
from goalflow_core.errors import CorruptLogError, MissingFileError


def _points(n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-40, 40, (n, 6)).astype(np.float32)
    pts[:, 4] = rng.integers(0, 64, n)
    pts[:, 5] = rng.integers(0, 5, n)
    return pts


def test_header_declares_fields_size_type_and_binary_data(tmp_path: Path) -> None:
    path = write_binary_pcd(tmp_path / "a.pcd", _points(7))
    header = path.read_bytes().split(b"DATA binary\n")[0].decode()
    assert "FIELDS x y z intensity ring lidar_info" in header
    assert "SIZE 4 4 4 4 4 4" in header and "TYPE F F F F F F" in header and "COUNT 1 1 1 1 1 1" in header
    assert "POINTS 7" in header
    assert len(path.read_bytes()) == len(header) + len("DATA binary\n") + 7 * 24


def test_round_trip_float32(tmp_path: Path) -> None:
    points = _points()
    path = write_binary_pcd(tmp_path / "a.pcd", points)
    np.testing.assert_array_equal(read_pcd_points(path), points)


def test_reader_honours_mixed_sizes_and_types() -> None:
    points = _points()
    data = encode_binary_pcd(points, {"intensity": ("F", 8), "ring": ("U", 2), "lidar_info": ("U", 1)})
    fields = parse_pcd_fields(data)
    assert fields["intensity"].dtype == np.float64 and fields["ring"].dtype == np.uint16
    assert fields["lidar_info"].dtype == np.uint8
    decoded = decode_pcd_points(data)
    assert decoded.dtype == np.float32 and decoded.shape == (50, 6)
    np.testing.assert_allclose(decoded, points, rtol=1e-6)


def test_ascii_pcd_is_rejected_with_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "ascii.pcd"
    path.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n"
                    "POINTS 1\nDATA ascii\n1 2 3\n")
    with pytest.raises(CorruptLogError, match=r"ascii\.pcd.*DATA ascii is not supported"):
        read_pcd_points(path)


def test_truncated_and_count_errors() -> None:
    data = encode_binary_pcd(_points(10))
    with pytest.raises(CorruptLogError, match="truncated"):
        decode_pcd_points(data[:-5], "cut.pcd")
    counted = data.replace(b"COUNT 1 1 1 1 1 1", b"COUNT 1 1 1 1 1 2")
    with pytest.raises(CorruptLogError, match="COUNT"):
        decode_pcd_points(counted)
    missing_field = encode_binary_pcd(_points(3)).replace(b"lidar_info", b"other_info")
    with pytest.raises(CorruptLogError, match="missing fields"):
        decode_pcd_points(missing_field)


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="nope.pcd"):
        read_pcd_points(tmp_path / "nope.pcd")


def test_lidar_points_are_moved_to_the_ego_frame(tmp_path: Path) -> None:
    points = _points(5)
    path = write_binary_pcd(tmp_path / "a.pcd", points)
    ego_from_lidar = np.eye(4)
    ego_from_lidar[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 deg about z
    ego_from_lidar[:3, 3] = [1.0, 2.0, 3.0]
    moved = read_lidar_points(path, ego_from_lidar)
    np.testing.assert_allclose(moved[:, 0], -points[:, 1] + 1.0, atol=1e-5)
    np.testing.assert_allclose(moved[:, 1], points[:, 0] + 2.0, atol=1e-5)
    np.testing.assert_allclose(moved[:, 2], points[:, 2] + 3.0, atol=1e-5)
    np.testing.assert_array_equal(moved[:, 3:], points[:, 3:])
    assert PCD_FIELDS[3:] == ("intensity", "ring", "lidar_info")
