"""Token index of a split: per-log frame summaries built once from the log pickles, cached on disk.

NAVSIM unpickles every log to list tokens (navsim_format.md §2.1.6). Here each pickle is unpickled once; its summary
(per frame: token, timestamp, has-route flag, driving command, ego speed, LiDAR path; per log: the camera folders)
goes to a JSON cache keyed by the pickle's size and mtime, so a later start reads only the JSON for unchanged logs.
A cache entry is used only when its values are valid (`validate_summary`); a damaged one is rebuilt from its pickle.
Sensor files are never touched.

Cache location: `<navsim_logs>/.goalflow_index/<split>.json` when that folder is writable, otherwise
`$XDG_CACHE_HOME/goalflow-viz/index/<hash of the split path>.json` (~/.cache when XDG_CACHE_HOME is unset).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from goalflow_core.data.fileio import atomic_write_bytes
from goalflow_core.data.map_types import canonical_map_location
from goalflow_core.data.types import NAVSIM_INTERVAL_US
from goalflow_core.errors import CorruptLogError, MissingFileError

INDEX_VERSION = 2  # 2: sensor paths as each frame names them (lidar_paths, camera_folders)
# Real nuPlan lidar_pc timestamps jitter by a few ms around 20 Hz, so keyframe deltas are not exactly 500 000 us;
# a dropped frame shows up as >= 1 s. Anything more than one 20 Hz sweep (50 ms) off 0.5 s counts as a gap.
TIME_GAP_TOLERANCE_US = 50_000

def find_time_gaps(
    timestamps_us: Sequence[int], tolerance_us: int = TIME_GAP_TOLERANCE_US
) -> tuple[tuple[int, int], ...]:
    """(i, t[i+1] - t[i]) for every consecutive pair whose delta is not 0.5 s within `tolerance_us` (pure)."""
    t = np.asarray(timestamps_us, dtype=np.int64)
    if t.size < 2:
        return ()
    deltas = np.diff(t)
    bad = np.flatnonzero(np.abs(deltas - NAVSIM_INTERVAL_US) > tolerance_us)
    return tuple((int(i), int(deltas[i])) for i in bad)


@dataclass(frozen=True)
class LogSummary:
    """Per-frame fields of one log (no sensors), enough to cut and list scenes.

    Attributes:
        log_name: the pickle stem.
        map_location: canonical nuPlan location of the log's first frame.
        tokens: F frame tokens in log order.
        timestamps_us: (F,) int64 Unix microseconds.
        has_route: (F,) bool, the frame's roadblock_ids are non-empty.
        commands: (F,) int64 argmax of the one-hot driving command (3 = unknown).
        speeds: (F,) float64 ego speed m/s (norm of ego_dynamic_state[:2]).
        lidar_paths: F LiDAR paths relative to sensor_blobs/<split> as the frames name them ("" = no LiDAR).
        camera_folders: the distinct folders (relative, sorted) of the log's camera images, from each frame's
            data_path; usually <log>/CAM_*, but a renamed or copied log keeps pointing at the original folders.
    """

    log_name: str
    map_location: str
    tokens: tuple[str, ...]
    timestamps_us: np.ndarray
    has_route: np.ndarray
    commands: np.ndarray
    speeds: np.ndarray
    lidar_paths: tuple[str, ...] = ()
    camera_folders: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.tokens)

    def to_json(self) -> dict[str, Any]:
        return {
            "log_name": self.log_name,
            "map_location": self.map_location,
            "tokens": list(self.tokens),
            "timestamps_us": [int(v) for v in self.timestamps_us],
            "has_route": [int(v) for v in self.has_route],
            "commands": [int(v) for v in self.commands],
            "speeds": [float(v) for v in self.speeds],
            "lidar_paths": list(self.lidar_paths),
            "camera_folders": list(self.camera_folders),
        }

    @staticmethod
    def from_json(content: dict[str, Any]) -> LogSummary:
        """The summary of a cache entry; ValueError when any value is not what `summarize_log` writes."""
        if not isinstance(content, dict):
            raise ValueError("a cache entry's summary is not a mapping")
        for key in ("log_name", "map_location"):
            if not isinstance(content[key], str):
                raise ValueError(f"{key} is not a string")
        for key in ("tokens", "lidar_paths", "camera_folders"):
            if not isinstance(content[key], list) or not all(isinstance(t, str) for t in content[key]):
                raise ValueError(f"{key} is not a list of strings")
        for key in ("timestamps_us", "has_route", "commands"):
            if not isinstance(content[key], list) or not all(type(v) is int for v in content[key]):
                raise ValueError(f"{key} is not a list of integers")
        if not isinstance(content["speeds"], list) or not all(type(v) in (int, float) for v in content["speeds"]):
            raise ValueError("speeds is not a list of numbers")
        summary = LogSummary(
            log_name=content["log_name"],
            map_location=content["map_location"],
            tokens=tuple(content["tokens"]),
            timestamps_us=np.asarray(content["timestamps_us"], dtype=np.int64),
            has_route=np.asarray(content["has_route"], dtype=np.int64).astype(bool),
            commands=np.asarray(content["commands"], dtype=np.int64),
            speeds=np.asarray(content["speeds"], dtype=np.float64),
            lidar_paths=tuple(content["lidar_paths"]),
            camera_folders=tuple(content["camera_folders"]),
        )
        validate_summary(summary, np.asarray(content["has_route"], dtype=np.int64))
        return summary


def validate_summary(summary: LogSummary, has_route_raw: np.ndarray | None = None) -> None:
    """ValueError naming the first value of `summary` that `summarize_log` could not have written (pure).

    The cache is keyed by the pickle's size and mtime only, so an edited or damaged cache file would otherwise
    feed impossible values (a driving command 7, a NaN speed) straight into the scene list.
    """
    n = len(summary.tokens)
    for name in ("timestamps_us", "has_route", "commands", "speeds"):
        if len(getattr(summary, name)) != n:
            raise ValueError(f"{name} has {len(getattr(summary, name))} values for {n} frames")
    if len(summary.lidar_paths) != n:
        raise ValueError(f"lidar_paths has {len(summary.lidar_paths)} values for {n} frames")
    if len(set(summary.tokens)) != n or not all(summary.tokens):
        raise ValueError("frame tokens are empty or repeated")
    if n and (summary.commands.min() < 0 or summary.commands.max() > 3):
        raise ValueError(f"a driving command is outside 0..3 (got {sorted(set(summary.commands.tolist()))})")
    if has_route_raw is not None and n and not np.isin(has_route_raw, (0, 1)).all():
        raise ValueError("has_route holds values other than 0 and 1")
    if not np.isfinite(summary.speeds).all() or (summary.speeds < 0).any():
        raise ValueError("an ego speed is negative or not finite")
    if (summary.timestamps_us < 0).any():
        raise ValueError("a timestamp is negative")


def shared_frame_tokens(logs: dict[str, LogSummary]) -> dict[str, tuple[str, ...]]:
    """Frame token -> the logs (in iteration order) that hold it, for tokens found in more than one log (pure).

    NAVSIM keys scenes by token, so a scene whose token is in two logs comes from the later one; a user who copied
    or re-exported a log should hear about it.
    """
    holders: dict[str, list[str]] = {}
    for name, summary in logs.items():
        for token in set(summary.tokens):
            holders.setdefault(token, []).append(name)
    return {token: tuple(names) for token, names in holders.items() if len(names) > 1}


def load_log_pickle(path: Path) -> list[dict[str, Any]]:
    """The frame dicts of one OpenScene log. MissingFileError / CorruptLogError naming `path`."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            frames = pickle.load(handle)
    except FileNotFoundError as exc:
        raise MissingFileError(f"log {path} does not exist") from exc
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, ValueError, TypeError) as exc:
        raise CorruptLogError(f"log {path} could not be unpickled ({type(exc).__name__}); re-download it") from exc
    if not isinstance(frames, list) or not all(isinstance(f, dict) for f in frames):
        raise CorruptLogError(f"log {path} does not hold a list of frame dicts (got {type(frames).__name__})")
    return frames


def summarize_log(frames: Sequence[dict[str, Any]], log_name: str, source: str = "<log>") -> LogSummary:
    """The LogSummary of unpickled frame dicts (pure). CorruptLogError names the first missing key."""
    try:
        tokens = tuple(str(f["token"]) for f in frames)
        timestamps = np.array([int(f["timestamp"]) for f in frames], dtype=np.int64)
        has_route = np.array([len(f.get("roadblock_ids") or []) > 0 for f in frames], dtype=bool)
        commands = np.array(
            [_command_index(f.get("driving_command")) for f in frames], dtype=np.int64
        )
        speeds = np.array(
            [float(np.hypot(*np.asarray(f["ego_dynamic_state"], dtype=np.float64)[:2])) for f in frames],
            dtype=np.float64,
        )
        location = canonical_map_location(str(frames[0]["map_location"])) if frames else ""
        lidar_paths = tuple(str(f.get("lidar_path") or "") for f in frames)
        camera_folders = tuple(sorted({
            str(Path(str(cam["data_path"])).parent)
            for f in frames for cam in (f.get("cams") or {}).values()
            if isinstance(cam, dict) and cam.get("data_path")
        }))
    except KeyError as exc:
        raise CorruptLogError(f"log {source}: a frame lacks key {exc}; not an OpenScene log") from exc
    except (TypeError, ValueError) as exc:
        raise CorruptLogError(f"log {source}: a frame holds a value of the wrong type ({exc}); the log is corrupt, "
                              "re-download it") from exc
    return LogSummary(log_name, location, tokens, timestamps, has_route, commands, speeds, lidar_paths,
                      camera_folders)


def _command_index(one_hot: Any) -> int:
    if one_hot is None:
        return 3
    arr = np.asarray(one_hot).reshape(-1)
    return int(np.argmax(arr)) if arr.size == 4 and arr.max() > 0 else 3


def index_cache_path_for(log_dir: Path, local_writable: bool, user_cache_home: Path) -> Path:
    """The cache file of `log_dir` (pure): beside the split when writable, else under the user cache home."""
    log_dir = Path(log_dir)
    if local_writable:
        return log_dir.parent / ".goalflow_index" / f"{log_dir.name}.json"
    digest = hashlib.sha1(str(log_dir.resolve()).encode("utf-8")).hexdigest()[:16]
    return Path(user_cache_home) / "goalflow-viz" / "index" / f"{log_dir.name}-{digest}.json"


def default_index_cache_path(log_dir: Path) -> Path:
    """Where the index of `log_dir` (= navsim_logs/<split>) is cached; see the module docstring."""
    log_dir = Path(log_dir)
    local = log_dir.parent / ".goalflow_index"
    writable = os.access(local if local.exists() else log_dir.parent, os.W_OK)
    cache_home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return index_cache_path_for(log_dir, writable, cache_home)


@dataclass
class IndexBuildStats:
    """How an index was built: which logs were unpickled and which came from the cache."""

    unpickled: list[str] = field(default_factory=list)
    from_cache: list[str] = field(default_factory=list)
    rebuilt: list[str] = field(default_factory=list)  # logs whose cache entry was invalid (also in `unpickled`)
    cache_path: Path | None = None
    cache_written: bool = False


@dataclass(frozen=True)
class SplitIndex:
    """Summaries of every log of a split, in sorted log-name order."""

    log_dir: Path
    logs: dict[str, LogSummary]
    stats: IndexBuildStats

    @property
    def num_frames(self) -> int:
        return sum(len(s) for s in self.logs.values())


def _file_key(path: Path) -> dict[str, int]:
    st = path.stat()
    return {"size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def _read_cache(cache_path: Path) -> dict[str, Any]:
    try:
        content = json.loads(cache_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(content, dict) or content.get("version") != INDEX_VERSION:
        return {}
    logs = content.get("logs")
    return logs if isinstance(logs, dict) else {}


def build_split_index(log_dir: Path, cache_path: Path | None = None, use_cache: bool = True) -> SplitIndex:
    """Index every `*.pkl` of `log_dir`, reusing cached summaries of pickles whose size and mtime are unchanged.

    Args:
        log_dir: navsim_logs/<split>.
        cache_path: the JSON cache (default `default_index_cache_path(log_dir)`).
        use_cache: False -> unpickle every log and write nothing.
    """
    log_dir = Path(log_dir)
    stats = IndexBuildStats()
    cache_path = (cache_path or default_index_cache_path(log_dir)) if use_cache else None
    stats.cache_path = cache_path
    cached = _read_cache(cache_path) if cache_path is not None else {}
    logs: dict[str, LogSummary] = {}
    new_cache: dict[str, Any] = {}
    changed = False
    for pkl in sorted(log_dir.glob("*.pkl")):
        name = pkl.stem
        key = _file_key(pkl)
        entry = cached.get(name)
        if isinstance(entry, dict) and entry.get("key") == key:
            try:
                summary = LogSummary.from_json(entry["summary"])
                if summary.log_name != name:
                    raise ValueError(f"the entry of {name} describes {summary.log_name}")
                logs[name] = summary
                new_cache[name] = entry
                stats.from_cache.append(name)
                continue
            except (KeyError, TypeError, ValueError, OverflowError):
                stats.rebuilt.append(name)  # a damaged entry is rebuilt from the pickle (and the cache rewritten)
        summary = summarize_log(load_log_pickle(pkl), name, str(pkl))
        logs[name] = summary
        new_cache[name] = {"key": key, "summary": summary.to_json()}
        stats.unpickled.append(name)
        changed = True
    if set(cached) != set(new_cache):
        changed = True
    if cache_path is not None and changed:
        payload = json.dumps({"version": INDEX_VERSION, "log_dir": str(log_dir.resolve()), "logs": new_cache})
        try:
            atomic_write_bytes(cache_path, payload.encode("utf-8"))
            stats.cache_written = True
        except OSError:
            stats.cache_written = False  # a read-only location only costs the next start a rebuild
    return SplitIndex(log_dir, logs, stats)
