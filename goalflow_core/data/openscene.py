"""Read a NAVSIM / OpenScene split without nuplan-devkit: token index, scene windows, lazy sensors, map attached.

Layout (navsim_format.md §1): <data_root>/navsim_logs/<split>/<log>.pkl and <data_root>/sensor_blobs/<split>/...;
maps under NUPLAN_MAPS_ROOT (default <data_root>/maps).

    dataset = NavsimDataset(data_root, "mini", scene_filter=SceneFilter.from_yaml("navtest.yaml"))
    for row in dataset.index_rows(): ...
    scene = dataset.load_scene(dataset.tokens()[0])   # frames built, images / LiDAR loaded on demand
"""

from __future__ import annotations

import difflib
import os
from collections import OrderedDict
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from goalflow_core.data.index import (
    SplitIndex,
    build_split_index,
    find_time_gaps,
    load_log_pickle,
)
from goalflow_core.data.map_types import canonical_map_location
from goalflow_core.data.scene_filter import SceneFilter, SceneWindow, filter_scenes
from goalflow_core.data.types import (
    CAMERA_NAMES,
    Annotations,
    Camera,
    DrivingCommand,
    EgoState,
    Frame,
    Lidar,
    Scene,
    SceneMetadata,
)
from goalflow_core.errors import CorruptLogError, DataRootError, SceneNotFound
from goalflow_core.geometry import wrap_angle, yaw_from_quaternion

if TYPE_CHECKING:
    from goalflow_core.data.nuplan_map import MapRepository

ENV_DATA_ROOT = "OPENSCENE_DATA_ROOT"
ENV_MAPS_ROOT = "NUPLAN_MAPS_ROOT"
LOGS_FOLDER = "navsim_logs"
SENSORS_FOLDER = "sensor_blobs"
_LOG_CACHE_SIZE = 2


def resolve_data_root(flag: Path | None) -> Path | None:
    """The data root: the flag, else $OPENSCENE_DATA_ROOT, else None."""
    if flag is not None:
        return Path(flag).expanduser()
    env = os.environ.get(ENV_DATA_ROOT)
    return Path(env).expanduser() if env else None


def resolve_maps_root(flag: Path | None, data_root: Path) -> Path:
    """The maps root: the flag, else $NUPLAN_MAPS_ROOT, else <data_root>/maps (NAVSIM's layout)."""
    if flag is not None:
        return Path(flag).expanduser()
    env = os.environ.get(ENV_MAPS_ROOT)
    return Path(env).expanduser() if env else Path(data_root) / "maps"


def available_splits(data_root: Path) -> list[str]:
    """Split folders under <data_root>/navsim_logs (sorted; hidden folders such as the index cache excluded)."""
    logs = Path(data_root) / LOGS_FOLDER
    if not logs.is_dir():
        return []
    return sorted(p.name for p in logs.iterdir() if p.is_dir() and not p.name.startswith("."))


def check_split_layout(data_root: Path, split: str) -> Path:
    """navsim_logs/<split> of `data_root`, or a DataRootError saying what is wrong and what exists."""
    data_root = Path(data_root)
    if data_root.exists() and not data_root.is_dir():
        raise DataRootError(f"data root {data_root} is a file, not a folder; pass the folder that holds "
                            f"{LOGS_FOLDER}/ and {SENSORS_FOLDER}/ as --data-root or {ENV_DATA_ROOT}")
    if not data_root.is_dir():
        raise DataRootError(f"data root {data_root} does not exist; pass --data-root or set {ENV_DATA_ROOT}")
    logs = data_root / LOGS_FOLDER
    if logs.exists() and not logs.is_dir():
        raise DataRootError(f"{logs} is a file, not a folder; expected <root>/{LOGS_FOLDER}/<split>/<log>.pkl")
    if not logs.is_dir():
        raise DataRootError(
            f"data root {data_root} has no {LOGS_FOLDER}/ folder; expected <root>/{LOGS_FOLDER}/<split>/<log>.pkl"
        )
    log_dir = logs / split
    if not log_dir.is_dir():
        splits = available_splits(data_root)
        listed = ", ".join(splits) if splits else "none"
        raise DataRootError(f"split {split!r} not found in {logs}; available splits: {listed}")
    if not any(log_dir.glob("*.pkl")):
        raise DataRootError(f"split {split!r} at {log_dir} has no log pickles (*.pkl)")
    return log_dir


@dataclass(frozen=True)
class SceneIndexRow:
    """One scene of the index (no sensor or map access needed).

    Attributes:
        token: scene token (current frame's token).
        log_name / split: where it lives.
        start / current: indices of the window's first frame and of the current frame in the log.
        num_frames: window length.
        map_location: canonical nuPlan location.
        timestamp_us: the current frame's Unix time, microseconds.
        command: the current frame's driving command.
        ego_speed: the current frame's ego speed, m/s.
        time_gaps: (index in scene of the earlier frame, delta_us) for deltas that are not 0.5 s.
    """

    token: str
    log_name: str
    split: str
    start: int
    current: int
    num_frames: int
    map_location: str
    timestamp_us: int
    command: DrivingCommand
    ego_speed: float
    time_gaps: tuple[tuple[int, int], ...]

    @property
    def time_utc(self) -> datetime:
        return datetime.fromtimestamp(self.timestamp_us / 1e6, tz=UTC)


@dataclass(frozen=True)
class SensorStatus:
    """Sensor files of a scene's current frame found on disk (checked by file existence, not decoding)."""

    lidar: bool
    cameras_present: int
    cameras_expected: int

    @property
    def complete(self) -> bool:
        return self.lidar and self.cameras_present == self.cameras_expected


def _array(frame: dict[str, Any], key: str, shape: tuple[int, ...], source: str) -> np.ndarray:
    try:
        arr = np.asarray(frame[key], dtype=np.float64)
    except KeyError as exc:
        raise CorruptLogError(f"{source}: frame {frame.get('token', '?')} lacks key {key!r}") from exc
    except (TypeError, ValueError) as exc:
        raise CorruptLogError(f"{source}: frame {frame.get('token', '?')} {key} is not numeric; the log is corrupt, "
                              "re-download it") from exc
    if arr.shape != shape:
        raise CorruptLogError(f"{source}: frame {frame.get('token', '?')} {key} has shape {arr.shape}, not {shape}")
    if not np.isfinite(arr).all():  # a NaN pose would only surface later, as a geometry error inside the metrics
        raise CorruptLogError(f"{source}: frame {frame.get('token', '?')} {key} is not finite ({arr.tolist()}); "
                              "the log is corrupt, re-download it")
    return arr


def frame_from_dict(frame: dict[str, Any], sensor_root: Path, source: str = "<log>") -> Frame:
    """A Frame from one OpenScene frame dict (no file access; sensor paths are joined to `sensor_root`).

    Box yaws are wrapped to (-pi, pi] (OpenScene stores box_yaw - ego_yaw unwrapped); agent velocities are rotated
    from the lidar frame OpenScene writes them in to the ego frame (identity for MergedPointCloud).
    """
    translation = _array(frame, "ego2global_translation", (3,), source)
    rotation = _array(frame, "ego2global_rotation", (4,), source)
    dynamic = _array(frame, "ego_dynamic_state", (4,), source)
    pose = np.array([translation[0], translation[1], yaw_from_quaternion(rotation)], dtype=np.float64)
    command = np.asarray(frame.get("driving_command", DrivingCommand.UNKNOWN.one_hot()), dtype=np.int64).reshape(-1)
    ego = EgoState(pose, dynamic[:2].copy(), dynamic[2:4].copy(), command)

    lidar2ego = np.asarray(frame.get("lidar2ego", np.eye(4)), dtype=np.float64)
    anns = frame.get("anns")
    if anns is None:
        annotations = Annotations.empty()
    else:
        boxes = np.asarray(anns["gt_boxes"], dtype=np.float64).reshape(-1, 7).copy()
        boxes[:, 6] = wrap_angle(boxes[:, 6])
        velocities = np.asarray(anns.get("gt_velocity_3d", np.zeros((len(boxes), 3))), dtype=np.float64)
        velocities = velocities.reshape(len(boxes), 3) @ lidar2ego[:3, :3].T
        track_tokens = [str(t) for t in anns.get("track_tokens", [""] * len(boxes))]
        instance_tokens = [str(t) for t in anns.get("instance_tokens", track_tokens)]
        names = np.asarray(anns.get("gt_names", ["generic_object"] * len(boxes)), dtype=object).reshape(-1)
        try:
            annotations = Annotations(boxes, names, velocities, track_tokens, instance_tokens)
        except ValueError as exc:
            raise CorruptLogError(f"{source}: frame {frame['token']} annotations differ in length") from exc

    cameras: dict[str, Camera] = {}
    for name, cam in (frame.get("cams") or {}).items():
        data_path = cam.get("data_path")
        cameras[name] = Camera(
            name=name,
            image_path=Path(sensor_root) / data_path if data_path else None,
            intrinsics=np.asarray(cam["cam_intrinsic"], dtype=np.float64),
            ego_from_camera_rotation=np.asarray(cam["sensor2lidar_rotation"], dtype=np.float64).reshape(3, 3),
            ego_from_camera_translation=np.asarray(cam["sensor2lidar_translation"], dtype=np.float64).reshape(3),
            distortion=np.asarray(cam.get("distortion", np.zeros(5)), dtype=np.float64).reshape(-1),
        )
    lidar_path = frame.get("lidar_path")
    lidar = Lidar(Path(sensor_root) / lidar_path, lidar2ego) if lidar_path else None
    return Frame(
        token=str(frame["token"]),
        timestamp_us=int(frame["timestamp"]),
        ego=ego,
        roadblock_ids=[str(r) for r in (frame.get("roadblock_ids") or [])],
        traffic_lights=[(str(c), bool(red)) for c, red in (frame.get("traffic_lights") or [])],
        annotations=annotations,
        cameras=cameras,
        lidar=lidar,
    )


class NavsimDataset:
    """The scenes of one split under a SceneFilter.

    Args:
        data_root: OPENSCENE_DATA_ROOT (holds navsim_logs/ and sensor_blobs/).
        split: e.g. "mini", "test", "trainval".
        maps_root: NUPLAN_MAPS_ROOT; None -> $NUPLAN_MAPS_ROOT, else <data_root>/maps.
        scene_filter: NAVSIM's windowing/filter parameters.
        index_cache_path: JSON cache of the token index (default: see index.default_index_cache_path).
        use_index_cache: False -> unpickle every log, write no cache.
        map_repository: share one across datasets to load each city once.
    Raises DataRootError when the root or split is missing.
    """

    def __init__(
        self,
        data_root: Path,
        split: str,
        maps_root: Path | None = None,
        scene_filter: SceneFilter | None = None,
        index_cache_path: Path | None = None,
        use_index_cache: bool = True,
        map_repository: MapRepository | None = None,
    ) -> None:
        self.data_root = Path(data_root)
        self.split = split
        self.log_dir = check_split_layout(self.data_root, split)
        self.sensor_root = self.data_root / SENSORS_FOLDER / split
        self.maps_root = resolve_maps_root(maps_root, self.data_root)
        self.scene_filter = scene_filter if scene_filter is not None else SceneFilter()
        self.index: SplitIndex = build_split_index(self.log_dir, index_cache_path, use_index_cache)
        self._windows = self._cut(self.index, self.scene_filter)
        self._by_token = {w.token: w for w in self._windows}
        self._map_repository = map_repository
        self._log_cache: OrderedDict[str, list[dict[str, Any]]] = OrderedDict()
        self._camera_folders: dict[str, int] = {}  # log -> CAM folders holding a JPEG (for sensor_status)

    @staticmethod
    def _cut(index: SplitIndex, scene_filter: SceneFilter) -> list[SceneWindow]:
        logs = ((name, s.tokens, s.has_route) for name, s in index.logs.items())
        return filter_scenes(logs, scene_filter)

    # ------------------------------------------------------------------------------------------------ index
    def tokens(self) -> list[str]:
        """Scene tokens in log order, then window order."""
        return [w.token for w in self._windows]

    def __len__(self) -> int:
        return len(self._windows)

    def __contains__(self, token: object) -> bool:
        return token in self._by_token

    def log_names(self) -> list[str]:
        return list(self.index.logs)

    def index_row(self, token: str) -> SceneIndexRow:
        return self._row(self._window(token))

    def index_rows(self) -> list[SceneIndexRow]:
        return [self._row(w) for w in self._windows]

    def _row(self, window: SceneWindow) -> SceneIndexRow:
        summary = self.index.logs[window.log_name]
        stamps = summary.timestamps_us[window.start : window.start + window.num_frames]
        return SceneIndexRow(
            token=window.token,
            log_name=window.log_name,
            split=self.split,
            start=window.start,
            current=window.current,
            num_frames=window.num_frames,
            map_location=summary.map_location,
            timestamp_us=int(summary.timestamps_us[window.current]),
            command=DrivingCommand(int(summary.commands[window.current])),
            ego_speed=float(summary.speeds[window.current]),
            time_gaps=find_time_gaps(stamps),
        )

    def previous_token(self, token: str) -> str | None:
        """The frame 0.5 s before `token`'s in the same log, as a scene (None when there is none): v2.2's
        extended comfort pairs a scene with it (`load_previous_scene`)."""
        window = self._previous_window(self._window(token))
        return None if window is None else window.token

    def load_previous_scene(self, token: str, with_map: bool = True) -> Scene | None:
        """The scene one frame before `token`'s, cut with this split's window (`previous_token`), or None."""
        window = self._previous_window(self._window(token))
        return None if window is None else self._load_window(window, with_map)

    def _previous_window(self, window: SceneWindow) -> SceneWindow | None:
        """The window one frame earlier in the log: the scene NAVSIM's predecessor rule pairs `window` with on an
        every-frame split (`metrics.v2.previous_tokens`: the same log, at most 0.55 s earlier). It need not be a
        scene of this split: a strided filter skips it, and then NAVSIM has no predecessor (EC NaN) where this has
        one. None at the log's start, across a time gap, or where the filter wants a route and that frame has none."""
        from goalflow_core.metrics.v2.extended_comfort import previous_tokens

        summary = self.index.logs[window.log_name]
        current = window.current - 1
        if window.start < 1 or (self.scene_filter.has_route and not summary.has_route[current]):
            return None
        tokens = [summary.tokens[current], window.token]
        stamps = [int(summary.timestamps_us[current]), int(summary.timestamps_us[window.current])]
        if not previous_tokens(tokens, [window.log_name] * 2, stamps):
            return None
        return SceneWindow(tokens[0], window.log_name, window.start - 1, current, window.num_frames)

    def _window(self, token: str) -> SceneWindow:
        window = self._by_token.get(token)
        if window is not None:
            return window
        raise SceneNotFound(self._not_found_message(token))

    def _not_found_message(self, token: str) -> str:
        count = len(self._windows)
        where = f"split {self.split!r} has {count} scene tokens under this filter"
        for name, summary in self.index.logs.items():
            if token in summary.tokens:
                return (f"token {token} is a frame of log {name} but not the current frame of any scene; {where}; "
                        "run `goalflow-viz list` for valid tokens")
        near = difflib.get_close_matches(token, self.tokens(), n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(near)}?" if near else "; run `goalflow-viz list` for valid tokens"
        return f"token {token} not found: {where}{hint}"

    # ------------------------------------------------------------------------------------------------ scenes
    def log_frames(self, log_name: str) -> list[dict[str, Any]]:
        """The raw frame dicts of a log (unpickled on demand; the last few logs are kept)."""
        if log_name in self._log_cache:
            self._log_cache.move_to_end(log_name)
            return self._log_cache[log_name]
        frames = load_log_pickle(self.log_dir / f"{log_name}.pkl")
        self._log_cache[log_name] = frames
        while len(self._log_cache) > _LOG_CACHE_SIZE:
            self._log_cache.popitem(last=False)
        return frames

    def load_scene(self, token: str, with_map: bool = True) -> Scene:
        """The scene whose current frame is `token`; sensors stay lazy, the city map is attached when available."""
        return self._load_window(self._window(token), with_map)

    def _load_window(self, window: SceneWindow, with_map: bool) -> Scene:
        token = window.token
        source = str(self.log_dir / f"{window.log_name}.pkl")
        frames_raw = self.log_frames(window.log_name)[window.start : window.start + window.num_frames]
        if len(frames_raw) != window.num_frames or str(frames_raw[window.current - window.start]["token"]) != token:
            raise CorruptLogError(f"log {source} changed since it was indexed; restart to rebuild the index")
        frames = [frame_from_dict(f, self.sensor_root, source) for f in frames_raw]
        current = frames_raw[window.current - window.start]
        location = canonical_map_location(str(current.get("map_location", "")))
        metadata = SceneMetadata(
            token=token,
            log_name=window.log_name,
            scene_token=str(current.get("scene_token", "")),
            map_location=location,
            split=self.split,
            num_history_frames=self.scene_filter.num_history_frames,
            num_future_frames=self.scene_filter.num_future_frames,
            time_gaps=find_time_gaps([f.timestamp_us for f in frames]),
        )
        scene = Scene(metadata, frames)
        if with_map:
            scene.map, scene.map_missing_reason = self.map_repository.try_get(location)
        else:
            scene.map_missing_reason = "map not requested"
        return scene

    # ------------------------------------------------------------------------------------------------ status
    @property
    def map_repository(self) -> MapRepository:
        if self._map_repository is None:
            from goalflow_core.data.nuplan_map import MapRepository

            self._map_repository = MapRepository(self.maps_root)
        return self._map_repository

    def sensor_status(self, token: str) -> SensorStatus:
        """Which sensor files of the scene's current frame exist (file-existence check, no decoding).

        Follows the paths the frames themselves name (kept in the index, so no pickle is read), not the
        <log>/... convention: a copied or renamed log still points at its original sensor folders, and that is
        where `load_scene` reads. LiDAR = the current frame's file exists; cameras = the log's camera folders
        that hold at least one file.
        """
        window = self._window(token)
        summary = self.index.logs[window.log_name]
        lidar_path = summary.lidar_paths[window.current] if summary.lidar_paths else ""
        lidar = bool(lidar_path) and (self.sensor_root / lidar_path).is_file()
        if window.log_name not in self._camera_folders:
            self._camera_folders[window.log_name] = sum(
                1 for folder in summary.camera_folders
                if (self.sensor_root / folder).is_dir() and any((self.sensor_root / folder).iterdir())
            )
        return SensorStatus(lidar, self._camera_folders[window.log_name], len(CAMERA_NAMES))

    def shared_tokens(self) -> dict[tuple[str, ...], int]:
        """(logs that share frame tokens, in index order) -> how many tokens they share; empty when none.

        Scenes with a shared token come from the last of those logs, as in NAVSIM (it keys scenes by token).
        """
        from goalflow_core.data.index import shared_frame_tokens

        wanted = self.scene_filter.log_names
        logs_in_use = {n: s for n, s in self.index.logs.items() if wanted is None or n in set(wanted)}
        counts: dict[tuple[str, ...], int] = {}
        for logs in shared_frame_tokens(logs_in_use).values():
            counts[logs] = counts.get(logs, 0) + 1
        return counts
