"""Ground-truth agent boxes at 10 Hz in the current ego frame: the PDM scorer's observation. No I/O.

NAVSIM's metric cache takes the GT boxes of frames cur..cur+10 (2 Hz), interpolates each track linearly to 10 Hz
between its first and last observation, and keeps a track seen only once static at all times
(metric_cache_processor.py, metric_caching_utils.StateInterpolator). `unique_objects` keeps each track's first
observation; its speed decides "stopped track" and its class decides agent (NC 0) vs static object (NC 0.5).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import shapely

from goalflow_core.data.types import Annotations, Scene
from goalflow_core.geometry import box_corners_2d

# nuPlan AGENT_TYPES (tracked_objects_types.py): vehicle, pedestrian, bicycle. Everything else is static.
AGENT_CLASS_NAMES: frozenset[str] = frozenset({"vehicle", "pedestrian", "bicycle"})
OBSERVATION_HORIZON_S = 5.0
OBSERVATION_INTERVAL_S = 0.1


@dataclass(frozen=True)
class AgentObservation:
    """K tracks at T times 0, 0.1, ..., in the current ego frame.

    Attributes:
        times_s: (T,) float64 seconds after the current frame.
        boxes: (T, K, 7) float64 [x, y, z, length, width, height, yaw]; NaN where the track does not exist.
        valid: (T, K) bool, the track exists at that time.
        track_tokens: K track tokens.
        names: (K,) str class names (goalflow_core.data.types.AGENT_CLASSES).
        is_agent: (K,) bool, vehicle / pedestrian / bicycle (nuPlan AGENT_TYPES); False = static object.
        first_speed: (K,) float64 m/s at the track's first observation (NAVSIM's `unique_objects`).
    """

    times_s: np.ndarray
    boxes: np.ndarray
    valid: np.ndarray
    track_tokens: tuple[str, ...]
    names: np.ndarray
    is_agent: np.ndarray
    first_speed: np.ndarray
    _cache: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def num_tracks(self) -> int:
        return len(self.track_tokens)

    @property
    def num_times(self) -> int:
        return int(self.times_s.shape[0])

    @property
    def radii(self) -> np.ndarray:
        """(K,) bounding-circle radius of each track's box (half its diagonal), metres."""
        lengths = np.nanmax(self.boxes[..., 3], axis=0) if self.num_times else np.zeros(self.num_tracks)
        widths = np.nanmax(self.boxes[..., 4], axis=0) if self.num_times else np.zeros(self.num_tracks)
        return 0.5 * np.hypot(np.nan_to_num(lengths), np.nan_to_num(widths))

    def polygons(self) -> np.ndarray:
        """(T, K) object array of shapely box polygons (corners FL, RL, RR, FR); None where invalid. Cached."""
        cached = self._cache.get("polygons")
        if cached is None:
            cached = np.full(self.valid.shape, None, dtype=object)
            t_idx, k_idx = np.nonzero(self.valid)
            if len(t_idx):
                cached[t_idx, k_idx] = shapely.polygons(box_corners_2d(self.boxes[t_idx, k_idx]))
            self._cache["polygons"] = cached
        return cached

    def padded_centers(self, num_times: int) -> np.ndarray:
        """(num_times, K, 2) box centres, NaN where a track does not exist or past the last sample."""
        out = np.full((num_times, self.num_tracks, 2), np.nan)
        n = min(num_times, self.num_times)
        out[:n] = np.where(self.valid[:n, :, None], self.boxes[:n, :, :2], np.nan)
        return out


def build_observation(frame_times_s: np.ndarray, frames: list[Annotations],
                      horizon_s: float = OBSERVATION_HORIZON_S,
                      dt: float = OBSERVATION_INTERVAL_S) -> AgentObservation:
    """Interpolate per-frame annotations (already in the current ego frame) to 10 Hz by track token.

    Args:
        frame_times_s: (F,) seconds after now of each frame (0 for the current one), increasing.
        frames: F annotations with boxes and velocities in the current ego frame.
        horizon_s: last sample time (NAVSIM samples 0..5 s: 4 s of proposal + 1 s for TTC).
    """
    frame_times_s = np.asarray(frame_times_s, dtype=np.float64)
    if len(frame_times_s) != len(frames) or len(frames) == 0:
        raise ValueError("build_observation needs one time per frame and at least one frame")
    tokens: list[str] = []
    index: dict[str, int] = {}
    names: list[str] = []
    speeds: list[float] = []
    for ann in frames:
        for j, token in enumerate(ann.track_tokens):
            if token not in index:
                index[token] = len(tokens)
                tokens.append(token)
                names.append(str(ann.names[j]))
                speeds.append(float(np.hypot(*ann.velocities_ego[j, :2])))
    k = len(tokens)
    f = len(frames)
    seen = np.zeros((f, k), dtype=bool)
    frame_boxes = np.full((f, k, 7), np.nan)
    for i, ann in enumerate(frames):
        cols = np.array([index[t] for t in ann.track_tokens], dtype=np.int64)
        if len(cols):
            seen[i, cols] = True
            frame_boxes[i, cols] = ann.boxes_ego[:, :7]
    times = np.arange(int(round(horizon_s / dt)) + 1, dtype=np.float64) * dt
    boxes = np.full((len(times), k, 7), np.nan)
    valid = np.zeros((len(times), k), dtype=bool)
    for col in range(k):
        rows = np.flatnonzero(seen[:, col])
        track_times = frame_times_s[rows]
        track_boxes = frame_boxes[rows, col].copy()
        if len(rows) == 1:
            boxes[:, col] = track_boxes[0]
            valid[:, col] = True
            continue
        track_boxes[:, 6] = np.unwrap(track_boxes[:, 6])
        inside = (times >= track_times[0] - 1e-9) & (times <= track_times[-1] + 1e-9)
        for d in range(7):
            boxes[inside, col, d] = np.interp(times[inside], track_times, track_boxes[:, d])
        valid[inside, col] = True
    names_arr = np.array(names, dtype=object)
    is_agent = np.array([n in AGENT_CLASS_NAMES for n in names], dtype=bool)
    return AgentObservation(times, boxes, valid, tuple(tokens), names_arr, is_agent,
                            np.array(speeds, dtype=np.float64))


def observation_from_scene(scene: Scene, horizon_s: float = OBSERVATION_HORIZON_S) -> AgentObservation:
    """The observation of a scene: frames cur..end re-expressed in the current ego frame, at 10 Hz.

    Frame times come from the timestamps, so dropped frames are interpolated over.
    """
    cur = scene.current_index
    t0 = scene.frames[cur].timestamp_us
    indices = [i for i in range(cur, len(scene.frames))
               if (scene.frames[i].timestamp_us - t0) / 1e6 <= horizon_s + 1e-6]
    times = np.array([(scene.frames[i].timestamp_us - t0) / 1e6 for i in indices])
    return build_observation(times, [scene.boxes_in_current_frame(i) for i in indices], horizon_s)


@dataclass(frozen=True)
class PerSampleObservation:
    """An observation that differs per candidate (reactive traffic): the same K tracks, boxes per sample.

    Attributes:
        times_s: (T,) seconds after the current frame.
        boxes: (M, T, K, 7) float64 [x, y, z, length, width, height, yaw]; NaN where a track does not exist.
        valid: (M, T, K) bool.
        track_tokens / names / is_agent / first_speed: as AgentObservation (one per track, the same for every
            sample: a track's first observation is the logged t = 0 one or, for one appearing later, replayed).
    """

    times_s: np.ndarray
    boxes: np.ndarray
    valid: np.ndarray
    track_tokens: tuple[str, ...]
    names: np.ndarray
    is_agent: np.ndarray
    first_speed: np.ndarray

    per_sample = True

    @property
    def num_tracks(self) -> int:
        return len(self.track_tokens)

    @property
    def num_samples(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def num_times(self) -> int:
        return int(self.times_s.shape[0])

    @property
    def radii(self) -> np.ndarray:
        """(K,) bounding-circle radius of each track's box (half its diagonal), metres."""
        if not self.num_times or not self.num_samples:
            return np.zeros(self.num_tracks)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a track absent everywhere: NaN -> 0
            lengths = np.nanmax(self.boxes[..., 3], axis=(0, 1))
            widths = np.nanmax(self.boxes[..., 4], axis=(0, 1))
        return 0.5 * np.hypot(np.nan_to_num(lengths), np.nan_to_num(widths))

    def padded_centers(self, num_times: int) -> np.ndarray:
        """(M, num_times, K, 2) box centres, NaN where a track does not exist or past the last sample."""
        out = np.full((self.num_samples, num_times, self.num_tracks, 2), np.nan)
        n = min(num_times, self.num_times)
        out[:, :n] = np.where(self.valid[:, :n, :, None], self.boxes[:, :n, :, :2], np.nan)
        return out

    def sample(self, i: int) -> AgentObservation:
        """Candidate i's observation as an AgentObservation."""
        return AgentObservation(self.times_s, self.boxes[i], self.valid[i], self.track_tokens, self.names,
                                self.is_agent, self.first_speed)

    def select(self, rows: np.ndarray) -> PerSampleObservation:
        """The observation of some candidates (rows)."""
        return PerSampleObservation(self.times_s, self.boxes[rows], self.valid[rows], self.track_tokens, self.names,
                                    self.is_agent, self.first_speed)
