"""What a recording weighs against the sensor data it shows, and where its bytes go (benchmarks and size tests).

A scene's **sensor bytes** are the on-disk bytes of the sensor files of the frames whose sensors the recording
logs: the current frame only (`recording.log_replan` logs that frame's cameras and LiDAR and nothing of the other
frames' sensors), i.e. each camera image file the recording shows (`paths.camera(name)` holds an image) plus the
frame's LiDAR file when the recording has the cloud (`paths.LIDAR`). The ratio `.rrd bytes / sensor bytes` is
what `benchmarks/bench_scene.py` reports and `tests/viz/test_record_size.py` bounds.

`rrd_parts` splits an `.rrd` by Rerun 0.41's framing (a 12-byte stream header, then messages of a 16-byte header
`kind: u64, length: u64` and a protobuf body; kind 2 is a chunk, kind 0 ends the stream and is followed by the
footer: one manifest per store, each with the store's whole column schema). It reads only those headers and the
store kind of each chunk, so it is a measurement aid, not a reader: Rerun's `RrdReader` reads the data.
"""

from __future__ import annotations

import struct
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

from goalflow_core.data.types import Scene
from goalflow_viz.recording import paths

STREAM_HEADER_BYTES = 12  # b"RRF2", the SDK version, the encoding options
MESSAGE_HEADER = struct.Struct("<QQ")  # kind, length of the body that follows
KIND_END, KIND_ARROW = 0, 2
STORE_KIND_RECORDING, STORE_KIND_BLUEPRINT = 1, 2


def scene_sensor_bytes(scene: Scene, cameras: Collection[str], with_lidar: bool) -> int:
    """The on-disk bytes of the current frame's sensor files that a recording of `scene` shows: the image files of
    `cameras` (the camera names whose image the recording holds) and, `with_lidar`, the LiDAR file. Files that
    are not on disk (an edited scene's rendered sensors) count 0."""
    frame = scene.current_frame
    total = 0
    for name in cameras:
        camera = frame.cameras.get(name)
        path = None if camera is None else camera.image_path
        total += _file_bytes(path)
    if with_lidar and frame.lidar is not None:
        total += _file_bytes(frame.lidar.path)
    return total


def recorded_sensors(path: str | Path) -> tuple[tuple[str, ...], bool]:
    """(the cameras whose image a recording holds, whether it holds the LiDAR cloud), read with `RrdReader`."""
    from rerun.chunk import RrdReader

    prefix = f"{paths.CAMERAS}/"
    cameras: set[str] = set()
    lidar = False
    for chunk in RrdReader(str(path)).stream().to_chunks():
        names = chunk.to_record_batch().schema.names
        if chunk.entity_path.startswith(prefix) and "EncodedImage:blob" in names:
            cameras.add(chunk.entity_path.removeprefix(prefix))
        lidar = lidar or (chunk.entity_path == paths.LIDAR and "Points3D:positions" in names)
    return tuple(sorted(cameras)), lidar


def _file_bytes(path: Path | None) -> int:
    return path.stat().st_size if path is not None and path.is_file() else 0


@dataclass(frozen=True)
class RrdParts:
    """Where an `.rrd`'s bytes go.

    Attributes:
        total: the file's size.
        recording: the recording store's chunk messages (the data, each chunk with its Arrow schema).
        blueprint: the blueprint store's chunk messages (the default layout).
        footer: the end marker and the footer after it (Rerun's per-store manifests of every chunk and column,
            which `RrdReader(...).store()` needs).
        other: the stream header and the store-info messages.
    """

    total: int
    recording: int
    blueprint: int
    footer: int
    other: int


def rrd_parts(data: bytes) -> RrdParts:
    """Split `data` (a whole `.rrd`) into its parts (`RrdParts`); ValueError when it is not an RRD stream."""
    if data[:4] != b"RRF2":
        raise ValueError("not an RRD stream (no RRF2 header)")
    position, recording, blueprint, other = STREAM_HEADER_BYTES, 0, 0, STREAM_HEADER_BYTES
    while position + MESSAGE_HEADER.size <= len(data):
        kind, length = MESSAGE_HEADER.unpack_from(data, position)
        if kind == KIND_END:
            break
        size = MESSAGE_HEADER.size + length
        if kind == KIND_ARROW:
            body = data[position + MESSAGE_HEADER.size : position + size]
            if _store_kind(body) == STORE_KIND_BLUEPRINT:
                blueprint += size
            else:
                recording += size
        else:
            other += size
        position += size
    footer = len(data) - position
    return RrdParts(len(data), recording, blueprint, footer, other)


def _varint(data: bytes, index: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[index]
        index += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, index


def _store_kind(body: bytes) -> int | None:
    """The store kind of a chunk message: its field 1 (the store id), whose field 1 is the kind."""
    key, index = _varint(body, 0)
    if key != (1 << 3 | 2):  # field 1, length-delimited
        return None
    length, index = _varint(body, index)
    store_id = body[index : index + length]
    if not store_id:
        return None
    key, index = _varint(store_id, 0)
    if key != (1 << 3 | 0):  # field 1, varint
        return None
    kind, _ = _varint(store_id, index)
    return kind
