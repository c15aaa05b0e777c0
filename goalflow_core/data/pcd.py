"""Binary PCD encode/decode for nuPlan's MergedPointCloud files (pure numpy, no open3d).

The reader follows nuPlan's `PointCloud.parse` (pointcloud.py L95-180): ASCII header lines up to `DATA`, a structured
dtype built from FIELDS/SIZE/TYPE, `POINTS` rows read with `np.frombuffer`, and the fields
x, y, z, intensity, ring, lidar_info stacked as float32. Like nuPlan it requires COUNT 1 and `DATA binary`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from goalflow_core.data.fileio import atomic_write_bytes
from goalflow_core.errors import CorruptLogError, MissingFileError

PCD_FIELDS: tuple[str, ...] = ("x", "y", "z", "intensity", "ring", "lidar_info")
# (TYPE, SIZE) per field; nuPlan's exact on-disk types are not documented (VERIFY on one real file), the reader
# honours whatever the header says.
DEFAULT_FIELD_TYPES: dict[str, tuple[str, int]] = {name: ("F", 4) for name in PCD_FIELDS}

_NUMPY_KIND = {"F": "f", "I": "i", "U": "u"}


def encode_binary_pcd(points: np.ndarray, field_types: Mapping[str, tuple[str, int]] | None = None) -> bytes:
    """Encode (N, 6) points [x, y, z, intensity, ring, lidar_info] as a PCD v0.7 file with binary data.

    Args:
        points: (N, 6) array, any float/int dtype; each column is cast to its field's TYPE/SIZE.
        field_types: field -> (TYPE in 'F'/'I'/'U', SIZE in bytes); defaults to float32 for every field.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != len(PCD_FIELDS):
        raise ValueError(f"points must be (N, {len(PCD_FIELDS)}), got {points.shape}")
    types = dict(DEFAULT_FIELD_TYPES)
    if field_types:
        types.update(field_types)
    dtype = np.dtype([(name, f"<{_NUMPY_KIND[types[name][0]]}{types[name][1]}") for name in PCD_FIELDS])
    records = np.empty(points.shape[0], dtype=dtype)
    for i, name in enumerate(PCD_FIELDS):
        records[name] = points[:, i]
    n = points.shape[0]
    header = "\n".join(
        [
            "# .PCD v0.7 - Point Cloud Data file format",
            "VERSION 0.7",
            "FIELDS " + " ".join(PCD_FIELDS),
            "SIZE " + " ".join(str(types[f][1]) for f in PCD_FIELDS),
            "TYPE " + " ".join(types[f][0] for f in PCD_FIELDS),
            "COUNT " + " ".join("1" for _ in PCD_FIELDS),
            f"WIDTH {n}",
            "HEIGHT 1",
            "VIEWPOINT 0 0 0 1 0 0 0",
            f"POINTS {n}",
            "DATA binary",
        ]
    )
    return header.encode("ascii") + b"\n" + records.tobytes()


def write_binary_pcd(path: Path, points: np.ndarray, field_types: Mapping[str, tuple[str, int]] | None = None) -> Path:
    """Write (N, 6) points to `path` as a binary PCD (atomic). See `encode_binary_pcd`."""
    return atomic_write_bytes(Path(path), encode_binary_pcd(points, field_types))


def parse_pcd_fields(data: bytes, source: str = "<bytes>") -> dict[str, np.ndarray]:
    """Parse a binary PCD into field name -> (N,) array of the stored dtype. Raises CorruptLogError naming `source`."""
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = data.find(b"\n", offset)
        if end < 0:
            raise CorruptLogError(f"PCD {source}: header has no DATA line; the file is truncated or not a PCD")
        line = data[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    data_kind = header["DATA"][0].lower() if header["DATA"] else ""
    if data_kind != "binary":
        raise CorruptLogError(
            f"PCD {source}: DATA {data_kind or '?'} is not supported; nuPlan MergedPointCloud files are 'DATA binary'"
        )
    try:
        fields = header["FIELDS"]
        sizes = [int(v) for v in header["SIZE"]]
        types = [v.upper() for v in header["TYPE"]]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        num_points = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(
            header.get("HEIGHT", ["1"])[0]
        )
    except (KeyError, ValueError, IndexError) as exc:
        raise CorruptLogError(f"PCD {source}: malformed header ({exc!r}); expected FIELDS/SIZE/TYPE/POINTS") from exc
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise CorruptLogError(f"PCD {source}: FIELDS, SIZE, TYPE and COUNT have different lengths")
    if any(c != 1 for c in counts):
        raise CorruptLogError(f"PCD {source}: COUNT {counts} is not supported (nuPlan requires COUNT 1 per field)")
    try:
        dtype = np.dtype([(name, f"<{_NUMPY_KIND[t]}{s}") for name, t, s in zip(fields, types, sizes, strict=True)])
    except (KeyError, TypeError) as exc:
        raise CorruptLogError(f"PCD {source}: unsupported TYPE/SIZE {types}/{sizes}") from exc
    needed = num_points * dtype.itemsize
    if len(data) - offset < needed:
        raise CorruptLogError(
            f"PCD {source}: {len(data) - offset} data bytes for {num_points} points of {dtype.itemsize} bytes; "
            "the file is truncated"
        )
    records = np.frombuffer(data, dtype=dtype, count=num_points, offset=offset)
    return {name: records[name] for name in fields}


def decode_pcd_points(data: bytes, source: str = "<bytes>") -> np.ndarray:
    """(N, 6) float32 [x, y, z, intensity, ring, lidar_info] of PCD bytes (nuPlan's `to_pcd_bin2`, transposed)."""
    fields = parse_pcd_fields(data, source)
    missing = [f for f in PCD_FIELDS if f not in fields]
    if missing:
        raise CorruptLogError(f"PCD {source}: missing fields {missing}; expected {list(PCD_FIELDS)}")
    return np.stack([fields[f].astype(np.float32) for f in PCD_FIELDS], axis=1)


def read_pcd_points(path: Path) -> np.ndarray:
    """(N, 6) float32 points of the binary PCD at `path` (sensor frame as stored)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise MissingFileError(f"LiDAR file {path} does not exist; check this split's sensor_blobs folder") from exc
    return decode_pcd_points(data, str(path))
