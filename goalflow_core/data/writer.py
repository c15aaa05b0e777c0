"""Write data in the real NAVSIM / OpenScene / nuPlan formats (used by the procedural demo world, tests, benchmarks).

Layout produced (navsim_format.md §1):
    <data_root>/navsim_logs/<split>/<log_name>.pkl                      list[dict], one dict per frame (§1.2.1)
    <data_root>/sensor_blobs/<split>/<log_name>/CAM_*/<imgtoken>.jpg     JPEG, RGB content
    <data_root>/sensor_blobs/<split>/<log_name>/MergedPointCloud/<token>.pcd  binary PCD
    <maps_root>/nuplan-maps-v1.0.json                                  {location: {"version": ...}}
    <maps_root>/<location>/<version>/map.gpkg                          GeoPackage + `meta` table

Every file is written to a temp path and renamed. Each frame dict has every key OpenScene v1.1's
create_openscene_metadata.py writes, with the same types; `anns.gt_boxes` yaw is stored unwrapped
(`wrap(global box yaw) - ego yaw`), exactly as OpenScene does.

Typical use:
    with LogWriter(data_root, "mini", "2021.05.12.22.00.38_veh-35_01008_01518") as log:
        for i in range(n):
            log.add_frame(FrameRecord(token=..., timestamp_us=..., ego_pose=np.array([x, y, yaw]), ...))
    write_gpkg_map(maps_root, "us-nv-las-vegas-strip", "9.15.1915", {"lane_groups_polygons": [(poly, {"fid": 1})]})
    write_maps_json(maps_root, {"us-nv-las-vegas-strip": "9.15.1915"})
"""

from __future__ import annotations

import hashlib
import io
import json
import pickle
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.fileio import atomic_write_bytes
from goalflow_core.data.gpkg import write_gpkg
from goalflow_core.data.pcd import encode_binary_pcd
from goalflow_core.data.types import CAMERA_NAMES
from goalflow_core.geometry import quaternion_from_yaw, wrap_angle, yaw_from_quaternion

MAPS_JSON_NAME = "nuplan-maps-v1.0.json"
LIDAR_FOLDER = "MergedPointCloud"
# nuPlan map versions per location (navsim_format.md §1.4) and their projected CRS (§4.2).
NUPLAN_MAP_VERSIONS: dict[str, str] = {
    "sg-one-north": "9.17.1964",
    "us-ma-boston": "9.12.1817",
    "us-nv-las-vegas-strip": "9.15.1915",
    "us-pa-pittsburgh-hazelwood": "9.17.1937",
}
NUPLAN_PROJECTED_CRS: dict[str, str] = {
    "sg-one-north": "EPSG:32648",
    "us-ma-boston": "EPSG:32619",
    "us-nv-las-vegas-strip": "EPSG:32611",
    "us-pa-pittsburgh-hazelwood": "EPSG:32617",
}


def deterministic_token(seed: str) -> str:
    """A 16-hex-char token (nuPlan's token length) derived from `seed`."""
    return hashlib.sha1(seed.encode("utf-8")).hexdigest()[:16]


def quaternion_from_rotation_matrix(rotation: np.ndarray) -> np.ndarray:
    """[w, x, y, z] unit quaternion (w >= 0) of a (3, 3) rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q_arr = np.asarray(q, dtype=np.float64)
    q_arr /= np.linalg.norm(q_arr)
    return -q_arr if q_arr[0] < 0 else q_arr


@dataclass(frozen=True)
class CameraCalibration:
    """Calibration of one camera, as OpenScene stores it in `cams[C]`.

    Attributes:
        intrinsics: (3, 3) float64 K (`cam_intrinsic`), pixels.
        ego_from_camera_rotation: (3, 3) float64 rotation matrix, p_ego = R @ p_cam + t (`sensor2lidar_rotation`).
            Camera axes are OpenCV's: x right, y down, z forward.
        ego_from_camera_translation: (3,) float64 metres (`sensor2lidar_translation`).
        distortion: (5,) float64 (k1, k2, p1, p2, k3) (`distortion`).
    """

    intrinsics: np.ndarray
    ego_from_camera_rotation: np.ndarray
    ego_from_camera_translation: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))


# Yaw (rad, CCW from ego +x) and mounting position (ego frame, m) of each camera; a plausible nuPlan-like rig
# (F0 front; L0/R0 front-left/right; L1/R1 left/right; L2/R2 rear-left/right; B0 back, navsim_format.md §3.2).
_RIG_LAYOUT: dict[str, tuple[float, tuple[float, float, float]]] = {
    "CAM_F0": (0.0, (1.9, 0.0, 1.6)),
    "CAM_L0": (np.deg2rad(55.0), (1.8, 0.5, 1.6)),
    "CAM_L1": (np.deg2rad(90.0), (1.2, 0.9, 1.6)),
    "CAM_L2": (np.deg2rad(145.0), (0.2, 0.9, 1.6)),
    "CAM_R0": (np.deg2rad(-55.0), (1.8, -0.5, 1.6)),
    "CAM_R1": (np.deg2rad(-90.0), (1.2, -0.9, 1.6)),
    "CAM_R2": (np.deg2rad(-145.0), (0.2, -0.9, 1.6)),
    "CAM_B0": (np.pi, (-0.8, 0.0, 1.6)),
}


def camera_rotation_from_yaw(yaw: float) -> np.ndarray:
    """(3, 3) ego_from_camera rotation of a level OpenCV camera looking along ego heading `yaw`."""
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    return np.stack([right, down, forward], axis=1)


def default_camera_rig(image_size: tuple[int, int] = (1920, 1080)) -> dict[str, CameraCalibration]:
    """Calibrations of 8 level pinhole cameras (CAMERA_NAMES) for images of `image_size` = (width, height).

    The focal length scales nuPlan's ~1545 px at 1920 px width; the principal point is the image centre.
    """
    width, height = image_size
    focal = 1545.0 * width / 1920.0
    rig = {}
    for name in CAMERA_NAMES:
        yaw, position = _RIG_LAYOUT[name]
        K = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
        rig[name] = CameraCalibration(K, camera_rotation_from_yaw(yaw), np.asarray(position, dtype=np.float64))
    return rig


@dataclass
class FrameRecord:
    """Everything one OpenScene frame holds, in the reader's conventions (writer converts to OpenScene's).

    Attributes:
        token: 16-hex frame token (the `lidar_pc` token; the NAVSIM scene token if it is a current frame).
        timestamp_us: Unix time, integer microseconds.
        ego_pose: (3,) float64 global (x, y, heading) of the rear axle, map CRS metres.
        ego_z: rear-axle height in the global frame, metres.
        velocity_ego / acceleration_ego: (2,) float64 (vx, vy) m/s and (ax, ay) m/s^2 in the ego frame.
        yaw_rate: rad/s (can_bus wz).
        driving_command: (4,) int one-hot (left, forward, right, unknown).
        roadblock_ids: route roadblock ids (GPKG fids as strings); empty -> no route (has_route filters it).
        traffic_lights: (lane_connector_fid, is_red) pairs.
        boxes_ego: (N, 7) float64 [x, y, z, length, width, height, yaw] in this frame's ego frame; yaw in any range.
        names: N class names (AGENT_CLASSES).
        velocities_ego: (N, 3) float64 m/s in this frame's ego frame.
        track_tokens: N stable track ids; instance_tokens: N ids (default = track_tokens).
        images: camera name -> (H, W, 3) uint8 RGB array, or already-encoded JPEG bytes (written as-is).
            A camera with no entry gets its `cams` record but no file (a missing sensor blob).
        cameras: camera name -> calibration; None -> the LogWriter's rig. Sets the `cams` keys of the frame.
        lidar_points: (N, 6) float32 [x, y, z, intensity, ring, lidar_id] in the ego frame, or None (no file).
        lidar2ego: (4, 4) float64 ego_from_lidar (identity for MergedPointCloud).
        scene_token / scene_name / frame_idx: the nuPlan scene (<= 20 s snippet) and index in it;
            empty / None -> derived from the log.
        map_location / vehicle_name: log attributes.
    """

    token: str
    timestamp_us: int
    ego_pose: np.ndarray
    ego_z: float = 0.0
    velocity_ego: np.ndarray = field(default_factory=lambda: np.zeros(2))
    acceleration_ego: np.ndarray = field(default_factory=lambda: np.zeros(2))
    yaw_rate: float = 0.0
    driving_command: np.ndarray = field(default_factory=lambda: np.array([0, 1, 0, 0]))
    roadblock_ids: Sequence[str] = ()
    traffic_lights: Sequence[tuple[int | str, bool]] = ()
    boxes_ego: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    names: Sequence[str] = ()
    velocities_ego: np.ndarray | None = None
    track_tokens: Sequence[str] = ()
    instance_tokens: Sequence[str] | None = None
    images: Mapping[str, np.ndarray | bytes] = field(default_factory=dict)
    cameras: Mapping[str, CameraCalibration] | None = None
    lidar_points: np.ndarray | None = None
    lidar2ego: np.ndarray = field(default_factory=lambda: np.eye(4))
    scene_token: str = ""
    scene_name: str = ""
    frame_idx: int | None = None
    map_location: str = "us-nv-las-vegas-strip"
    vehicle_name: str = "veh-35"


def encode_jpeg(image_rgb: np.ndarray, quality: int = 90) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 RGB image (cv2 encodes BGR, hence the swap)."""
    image_rgb = np.asarray(image_rgb)
    if image_rgb.dtype != np.uint8 or image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {image_rgb.shape} {image_rgb.dtype}")
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("cv2 failed to encode the image as JPEG")
    return buf.tobytes()


def _homogeneous(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def build_frame_dict(
    record: FrameRecord,
    log_name: str,
    log_token: str,
    frame_idx: int,
    cameras: Mapping[str, CameraCalibration],
) -> dict[str, Any]:
    """The OpenScene frame dict of `record` (pure: no I/O). `sample_prev/next` are left None (LogWriter links them).

    Paths (`lidar_path`, `cams[C].data_path`) are relative to sensor_blobs/<split>, as OpenScene writes them.
    """
    x, y, yaw = (float(v) for v in np.asarray(record.ego_pose, dtype=np.float64))
    q_e2g = quaternion_from_yaw(float(wrap_angle(yaw)))
    ego_yaw = yaw_from_quaternion(q_e2g)  # OpenScene's ego yaw comes from the quaternion: in (-pi, pi]
    t_e2g = np.array([x, y, float(record.ego_z)])
    vel = np.asarray(record.velocity_ego, dtype=np.float64)
    acc = np.asarray(record.acceleration_ego, dtype=np.float64)
    can_bus = np.zeros(18, dtype=np.float64)
    can_bus[0:3] = t_e2g
    can_bus[3:7] = q_e2g
    can_bus[7:9] = acc
    can_bus[10:12] = vel
    can_bus[15] = record.yaw_rate
    lidar2ego = np.asarray(record.lidar2ego, dtype=np.float64)
    ego2global = _homogeneous(np.array([[np.cos(ego_yaw), -np.sin(ego_yaw), 0], [np.sin(ego_yaw), np.cos(ego_yaw), 0],
                                        [0, 0, 1.0]]), t_e2g)

    cams: dict[str, dict[str, Any]] = {}
    for name, calib in cameras.items():
        cams[name] = {
            "data_path": f"{log_name}/{name}/{deterministic_token(record.token + '/' + name)}.jpg",
            "sensor2lidar_rotation": np.asarray(calib.ego_from_camera_rotation, dtype=np.float64),
            "sensor2lidar_translation": np.asarray(calib.ego_from_camera_translation, dtype=np.float64),
            "cam_intrinsic": np.asarray(calib.intrinsics, dtype=np.float64),
            "distortion": np.asarray(calib.distortion, dtype=np.float64),
        }

    boxes = np.asarray(record.boxes_ego, dtype=np.float64).reshape(-1, 7).copy()
    n = boxes.shape[0]
    # OpenScene: yaw = box_yaw_global - ego_yaw with box_yaw_global a quaternion yaw in (-pi, pi]; never re-wrapped.
    boxes[:, 6] = wrap_angle(boxes[:, 6] + ego_yaw) - ego_yaw
    velocities = (np.zeros((n, 3)) if record.velocities_ego is None
                  else np.asarray(record.velocities_ego, dtype=np.float64).reshape(n, 3))
    velocities_lidar = velocities @ lidar2ego[:3, :3]  # = (R_l2e^T @ v^T)^T, OpenScene's lidar-frame velocity
    track_tokens = list(record.track_tokens)
    instance_tokens = list(record.instance_tokens) if record.instance_tokens is not None else list(track_tokens)
    if not (len(record.names) == len(track_tokens) == len(instance_tokens) == n):
        raise ValueError(f"frame {record.token}: boxes, names and track tokens must have equal length")

    return {
        "token": record.token,
        "frame_idx": int(frame_idx if record.frame_idx is None else record.frame_idx),
        "timestamp": int(record.timestamp_us),
        "log_name": log_name,
        "log_token": log_token,
        "scene_name": record.scene_name or f"log-0000-{log_name}",
        "scene_token": record.scene_token or deterministic_token(log_name + "/scene"),
        "map_location": record.map_location,
        "roadblock_ids": [str(r) for r in record.roadblock_ids],
        "vehicle_name": record.vehicle_name,
        "can_bus": can_bus,
        "lidar_path": f"{log_name}/{LIDAR_FOLDER}/{record.token}.pcd",
        "lidar2ego_translation": lidar2ego[:3, 3].copy(),
        "lidar2ego_rotation": [float(v) for v in quaternion_from_rotation_matrix(lidar2ego[:3, :3])],
        "ego2global_translation": t_e2g,
        "ego2global_rotation": q_e2g,
        "ego_dynamic_state": [float(vel[0]), float(vel[1]), float(acc[0]), float(acc[1])],
        "traffic_lights": [(int(c) if str(c).lstrip("-").isdigit() else c, bool(r)) for c, r in record.traffic_lights],
        "driving_command": np.asarray(record.driving_command, dtype=np.int64).reshape(4),
        "cams": cams,
        "sample_prev": None,
        "sample_next": None,
        "ego2global": ego2global,
        "lidar2ego": lidar2ego.copy(),
        "lidar2global": ego2global @ lidar2ego,
        "anns": {
            "gt_boxes": boxes,
            "gt_names": np.array(list(record.names), dtype=str) if n else np.zeros((0,), dtype="<U1"),
            "gt_velocity_3d": velocities_lidar,
            "instance_tokens": instance_tokens,
            "track_tokens": track_tokens,
        },
    }


_NUMPY2_CORE, _NUMPY1_CORE = "numpy._core", "numpy.core"


class NumpyPortablePickler(pickle._Pickler):
    """A pickler whose numpy references load under numpy 1.x and 2.x alike (NAVSIM pins numpy 1.x).

    Under numpy 2 the stdlib pickler names `numpy._core.multiarray._reconstruct` / `.scalar` and, at protocol 5,
    `numpy._core.numeric._frombuffer`; numpy 1.x has no `numpy._core` and fails with ModuleNotFoundError. This one
    (1) reduces every exact ndarray through `ndarray.__reduce__` (numpy's own protocol-2 form: `_reconstruct`, then
    `__setstate__` with shape, dtype, order and the raw bytes), so no `_frombuffer` / PickleBuffer is written, and
    (2) writes any global from `numpy._core.<sub>` under `numpy.core.<sub>`, the name numpy 1.x defines and numpy 2
    keeps as a shim (`numpy.core.multiarray` exports `_reconstruct` and `scalar` without a warning, for old
    pickles). Numpy scalars reduce to `numpy.core.multiarray.scalar`, dtypes to `numpy.dtype`. (numpy 1.x's own
    protocol-5 pickles, like OpenScene's, name `numpy.core.numeric._frombuffer`, which numpy 2 loads with a
    DeprecationWarning; the `_reconstruct` form loads silently under both.)

    It subclasses the pure-Python `pickle._Pickler`, because the C pickler offers no hook on how a global is named
    (its save_global requires `obj.__module__` to be the module written). Log pickles hold small arrays only, so
    the slower pickler costs little.
    """

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is np.ndarray:
            return obj.__reduce__()
        return NotImplemented

    def save_global(self, obj: Any, name: str | None = None) -> None:
        module = getattr(obj, "__module__", None) or ""
        if module != _NUMPY2_CORE and not module.startswith(_NUMPY2_CORE + "."):
            super().save_global(obj, name)
            return
        module = _NUMPY1_CORE + module[len(_NUMPY2_CORE):]
        qualname = name or obj.__qualname__
        if self.proto >= 4:
            self.save(module)
            self.save(qualname)
            self.write(pickle.STACK_GLOBAL)
        else:
            self.write(pickle.GLOBAL + f"{module}\n{qualname}\n".encode())
        self.memoize(obj)


def dumps_numpy_portable(obj: Any, protocol: int = pickle.HIGHEST_PROTOCOL) -> bytes:
    """`pickle.dumps` with NumpyPortablePickler; the bytes reference no `numpy._core` module."""
    buffer = io.BytesIO()
    NumpyPortablePickler(buffer, protocol=protocol).dump(obj)
    data = buffer.getvalue()
    if _NUMPY2_CORE.encode() in data:  # a numpy object reduced through a path this pickler does not rename
        raise pickle.PicklingError(f"pickle still references {_NUMPY2_CORE}; numpy 1.x could not load it")
    return data


def write_log_pickle(path: Path, frames: Sequence[Mapping[str, Any]]) -> Path:
    """Pickle `frames` (list of frame dicts) atomically with OpenScene's protocol (HIGHEST_PROTOCOL).

    Numpy objects are written under names numpy 1.x and 2.x both load (see NumpyPortablePickler), as in the real
    OpenScene logs, which were written under numpy 1.x.
    """
    return atomic_write_bytes(Path(path), dumps_numpy_portable(list(frames)))


class LogWriter:
    """Write one OpenScene log: sensor blobs as frames arrive, the pickle on `close()` (or leaving a `with`).

    Args:
        data_root: the OPENSCENE_DATA_ROOT (gets navsim_logs/ and sensor_blobs/).
        split: split folder name, e.g. "mini".
        log_name: pickle stem and sensor folder name.
        camera_rig: calibrations used for frames whose `cameras` is None (default: `default_camera_rig()` at
            1920x1080; pass `default_camera_rig((w, h))` for small images).
        jpeg_quality: quality for images given as arrays.
        log_token: nuPlan log token (default derived from log_name).
    """

    def __init__(
        self,
        data_root: Path,
        split: str,
        log_name: str,
        camera_rig: Mapping[str, CameraCalibration] | None = None,
        jpeg_quality: int = 90,
        log_token: str | None = None,
    ) -> None:
        self.data_root = Path(data_root)
        self.split = split
        self.log_name = log_name
        self.camera_rig = dict(camera_rig) if camera_rig is not None else default_camera_rig()
        self.jpeg_quality = jpeg_quality
        self.log_token = log_token or deterministic_token(log_name + "/log")
        self.frames: list[dict[str, Any]] = []
        self._closed = False

    @property
    def pickle_path(self) -> Path:
        return self.data_root / "navsim_logs" / self.split / f"{self.log_name}.pkl"

    @property
    def sensor_root(self) -> Path:
        """sensor_blobs/<split>: the folder the frame dicts' relative paths start from."""
        return self.data_root / "sensor_blobs" / self.split

    def add_frame(self, record: FrameRecord) -> dict[str, Any]:
        """Write the frame's JPEGs and PCD now and queue its dict for the pickle. Returns the frame dict."""
        if self._closed:
            raise RuntimeError(f"log {self.log_name} is already closed")
        cameras = record.cameras if record.cameras is not None else self.camera_rig
        frame = build_frame_dict(record, self.log_name, self.log_token, len(self.frames), cameras)
        for name, image in record.images.items():
            if name not in frame["cams"]:
                raise ValueError(f"frame {record.token}: image for {name} but no calibration")
            data = bytes(image) if isinstance(image, bytes | bytearray) else encode_jpeg(image, self.jpeg_quality)
            atomic_write_bytes(self.sensor_root / frame["cams"][name]["data_path"], data)
        if record.lidar_points is not None:
            points = np.asarray(record.lidar_points, dtype=np.float64).reshape(-1, 6).copy()
            lidar_from_ego = np.linalg.inv(frame["lidar2ego"])
            points[:, :3] = points[:, :3] @ lidar_from_ego[:3, :3].T + lidar_from_ego[:3, 3]
            atomic_write_bytes(self.sensor_root / frame["lidar_path"], encode_binary_pcd(points))
        if self.frames:
            self.frames[-1]["sample_next"] = frame["token"]
            frame["sample_prev"] = self.frames[-1]["token"]
        self.frames.append(frame)
        return frame

    def close(self) -> Path:
        """Write navsim_logs/<split>/<log_name>.pkl (atomic) and return its path. Idempotent."""
        if not self._closed:
            write_log_pickle(self.pickle_path, self.frames)
            self._closed = True
        return self.pickle_path

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()


def gpkg_map_path(maps_root: Path, location: str, version: str) -> Path:
    """<maps_root>/<location>/<version>/map.gpkg (nuPlan's GPKGMapsDB layout)."""
    return Path(maps_root) / location / version / "map.gpkg"


def write_gpkg_map(
    maps_root: Path,
    location: str,
    version: str,
    layers: Mapping[str, Sequence[tuple[BaseGeometry, Mapping[str, Any]]]],
    projected_crs: str = "EPSG:32611",
    stored_srs: int | None = 4326,
    meta: Mapping[str, str] | None = None,
) -> Path:
    """Write a nuPlan-style map GeoPackage at <maps_root>/<location>/<version>/map.gpkg (atomic).

    Args:
        layers: GPKG layer name (see map_types.LAYER_*) -> [(geometry in `projected_crs` metres, attributes)].
            Attributes may hold "fid" (int, the feature id nuPlan reads as a string id) and the nuPlan columns
            (lanes_polygons: lane_group_fid, lane_index, ...; baseline_paths: lane_fid / lane_connector_fid as
            floats, None for the other kind; gen_lane_connectors_scaled_width_polygons: lane_connector_fid; ...).
        projected_crs: the metric CRS (`meta.projectedCoordSystem`), e.g. NUPLAN_PROJECTED_CRS[location].
        stored_srs: EPSG code the geometries are stored in. 4326 (lon/lat, like nuPlan's non-metric storage)
            reprojects with pyproj (always_xy); None or the projected EPSG stores the metric coordinates as given.
        meta: extra `meta` key/value rows.
    """
    import pyproj

    projected = pyproj.CRS.from_user_input(projected_crs)
    projected_epsg = projected.to_epsg()
    if stored_srs is None or stored_srs == projected_epsg:
        srs_id = int(projected_epsg) if projected_epsg is not None else 99999
        srs = projected
        stored_layers = {name: list(features) for name, features in layers.items()}
    else:
        srs_id = int(stored_srs)
        srs = pyproj.CRS.from_epsg(srs_id)
        transformer = pyproj.Transformer.from_crs(projected, srs, always_xy=True)
        stored_layers = {}
        for name, features in layers.items():
            geoms = np.array([g for g, _ in features], dtype=object)
            moved = shapely.transform(geoms, lambda xy, t=transformer: np.column_stack(t.transform(xy[:, 0], xy[:, 1])))
            stored_layers[name] = [(g, attrs) for g, (_, attrs) in zip(moved, features, strict=True)]
    meta_rows = {"projectedCoordSystem": projected_crs, "version": version, "location": location}
    meta_rows.update(meta or {})
    return write_gpkg(
        gpkg_map_path(maps_root, location, version),
        stored_layers,
        srs_id=srs_id,
        srs_definition=srs.to_wkt(),
        srs_name=srs.name,
        attribute_tables={"meta": [{"key": k, "value": str(v)} for k, v in meta_rows.items()]},
    )


def write_maps_json(maps_root: Path, versions: Mapping[str, str]) -> Path:
    """Write <maps_root>/nuplan-maps-v1.0.json as {location: {"version": v}}, merged with any existing entries."""
    path = Path(maps_root) / MAPS_JSON_NAME
    content: dict[str, Any] = {}
    if path.is_file():
        content = json.loads(path.read_text())
    for location, version in versions.items():
        content.setdefault(location, {})["version"] = version
    return atomic_write_bytes(path, json.dumps(content, indent=2, sort_keys=True).encode("utf-8"))
