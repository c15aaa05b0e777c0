"""Trajectory poses as data in a recording: how they are laid out, and how to read them back.

A strip in the viewer is only its geometry (x, y and a drawing height); the heading is gone. So every entity that
draws ego trajectories also carries the full poses under the component archetype `goalflow.TrajectoryPoses`, on
the same entity and in the same log call as the strips. With N trajectories on the entity and P poses each:

| component `goalflow.TrajectoryPoses:<name>` | per instance (N instances)  | unit | meaning               |
|----------------------------------------------|-----------------------------|------|-----------------------|
| `x`                                          | fixed_size_list<float32>[P] | m    | forward               |
| `y`                                          | fixed_size_list<float32>[P] | m    | left                  |
| `heading`                                    | fixed_size_list<float32>[P] | rad  | counter-clockwise     |
| `time_s`                                     | fixed_size_list<float32>[P] | s    | after current frame   |
| `sample_index` (sample batches only)         | int32                       |      | row of the (M, 8, 3)  |

- Frame: the ego frame of the scene's *current* frame (NAVSIM's `initial_token`), rear axle, x forward, y left,
  the frame NAVSIM's `Trajectory.poses` is in. Plans and the human future do not include the current pose
  (0, 0, 0) as a row; the ego history ends with it, at 0 s.
- Instance i of every component belongs to strip i of the entity's `LineStrips3D:strips`, so one trajectory
  (N = 1) and M samples (N = M) read back the same way, and hovering a strip shows its own poses.
- Planner trajectories have P = 8 poses at 0.5, 1.0, ..., 4.0 s (`PLAN_POSE_TIMES_S`; the first pose is at
  0.5 s). The human future (all the scene's future frames; its first 8 are the human trajectory NAVSIM scores)
  and the ego history carry their frames' real time offsets (negative for the history).
- Headings are logged as produced, never re-wrapped or unwrapped: the planner's are tanh(.) * pi in (-pi, pi),
  means of samples (shadow, goal-free chosen) are means of those, the human's are wrapped to (-pi, pi].
- Values are the arrays as the planner returned them, cast to float32 (the planner's are float32 already, so
  they come back bit for bit).

`read_recorded_poses` reads an `.rrd` with Rerun's own `rerun.chunk.RrdReader`; `PoseRecord.poses` is then the
(N, P, 3) array to hand to NAVSIM (`Trajectory(poses=record.poses[i])`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

ARCHETYPE = "goalflow.TrajectoryPoses"
X, Y, HEADING, TIME_S, SAMPLE_INDEX = "x", "y", "heading", "time_s", "sample_index"
POSE_FIELDS: tuple[str, str, str] = (X, Y, HEADING)
CLEAR_COLUMN = "Clear:is_recursive"
ROW_ID_COLUMN = "rerun.controls.RowId"  # 16 bytes, big-endian (time ns, counter): byte order is log order
# NAVSIM's TrajectorySampling(time_horizon=4, interval_length=0.5): pose k (k = 1..8) is at 0.5 k s.
PLAN_POSE_TIMES_S = (0.5 * np.arange(1, 9)).astype(np.float32)


def column_name(component: str) -> str:
    """The record-batch column of one component, e.g. `goalflow.TrajectoryPoses:heading`."""
    return f"{ARCHETYPE}:{component}"


def _per_instance(values: np.ndarray) -> pa.FixedSizeListArray:
    """(N, P) -> N instances of P-long float32 lists."""
    values = np.ascontiguousarray(values, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def pose_components(
    poses: np.ndarray, times_s: np.ndarray, sample_index: np.ndarray | None = None
) -> dict[str, pa.Array | np.ndarray]:
    """The `goalflow.TrajectoryPoses` components of N trajectories (component name -> per-instance column), which
    `recording.streams` logs as one `ARCHETYPE` next to their strips.

    Args:
        poses: (P, 3) one trajectory or (N, P, 3) several, (x, y, heading), ego frame (see module docstring).
        times_s: (P,) seconds after the current frame of each pose, shared by all N, or (N, P).
        sample_index: (N,) row of each trajectory in the planner's sample batch (sample batches only).
    """
    poses = np.asarray(poses)
    if poses.ndim == 2:
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[-1] != 3 or poses.shape[1] == 0:
        raise ValueError(f"poses must be (P, 3) or (N, P, 3) with P > 0, got {poses.shape}")
    times = np.broadcast_to(np.asarray(times_s, dtype=np.float32), poses.shape[:2])
    components: dict[str, pa.Array | np.ndarray] = {
        name: _per_instance(poses[..., k]) for k, name in enumerate(POSE_FIELDS)}
    components[TIME_S] = _per_instance(times)
    if sample_index is not None:
        index = np.asarray(sample_index, dtype=np.int32).reshape(-1)
        if len(index) != len(poses):
            raise ValueError(f"{len(index)} sample indices for {len(poses)} trajectories")
        components[SAMPLE_INDEX] = index
    return components


def frame_times_s(timestamps_us: Sequence[int], origin_us: int) -> np.ndarray:
    """(P,) float32 seconds of each frame's timestamp after the current frame's (`origin_us`)."""
    return ((np.asarray(timestamps_us, dtype=np.int64) - int(origin_us)) * 1e-6).astype(np.float32)


# ----------------------------------------------------------------------------------------------------------------
# Reading back


@dataclass(frozen=True)
class PoseRecord:
    """One log call's trajectories on one entity, as read back from a recording.

    Attributes:
        entity: the entity path, e.g. `/world/plan/samples` (`recording.paths`).
        poses: (N, P, 3) float32 (x, y, heading), ego frame of the current frame; (0, 0, 3) when the entity was
            cleared at this time (e.g. the shadow trajectory with shadow off).
        times_s: (N, P) float32 seconds after the current frame.
        sample_index: (N,) int32 rows of the planner's sample batch, or None on single trajectories.
        time: timeline name -> value at which it was logged (`frame`, `replan`, `denoise_step` sequences; the
            `timestamp` timeline as int nanoseconds since the epoch); empty for static data. `log_time` is left out.
        row_id: Rerun's RowId of the row (16 big-endian bytes, increasing in log order: the viewer's tie-break
            between rows at the same time); b"" when unknown.
    """

    entity: str
    poses: np.ndarray
    times_s: np.ndarray
    sample_index: np.ndarray | None
    time: Mapping[str, int]
    row_id: bytes = b""

    @property
    def cleared(self) -> bool:
        return len(self.poses) == 0


def _fixed_lists(column: pa.Array, row: int) -> np.ndarray:
    """One row of a list<fixed_size_list<float32>[P]> column -> (N, P) float32."""
    instances = column[row].values  # FixedSizeListArray of N instances
    size = instances.type.list_size
    return np.asarray(instances.flatten().to_numpy(zero_copy_only=False), dtype=np.float32).reshape(-1, size)


def _records_of(entity: str, batch: pa.RecordBatch) -> list[PoseRecord]:
    names = batch.schema.names
    index_columns = [
        name for name in names
        if (batch.schema.field(name).metadata or {}).get(b"rerun:kind") == b"index" and name != "log_time"
    ]
    times = {name: batch.column(name).cast(pa.int64()).to_pylist() for name in index_columns}
    has_poses, has_clear = column_name(X) in names, CLEAR_COLUMN in names
    row_ids = batch.column(ROW_ID_COLUMN).to_pylist() if ROW_ID_COLUMN in names else [b""] * batch.num_rows
    out = []
    for row in range(batch.num_rows):
        time = {name: int(values[row]) for name, values in times.items() if values[row] is not None}
        if has_poses and batch.column(column_name(X))[row].is_valid:
            fields = [_fixed_lists(batch.column(column_name(name)), row) for name in POSE_FIELDS]
            index = None
            if column_name(SAMPLE_INDEX) in names and batch.column(column_name(SAMPLE_INDEX))[row].is_valid:
                index = np.asarray(batch.column(column_name(SAMPLE_INDEX))[row].values.to_numpy(), dtype=np.int32)
            out.append(PoseRecord(entity, np.stack(fields, axis=-1), _fixed_lists(batch.column(column_name(TIME_S)),
                                                                                  row), index, time, row_ids[row]))
        elif has_clear and batch.column(CLEAR_COLUMN)[row].is_valid:
            out.append(PoseRecord(entity, np.zeros((0, 0, 3), np.float32), np.zeros((0, 0), np.float32), None, time,
                                  row_ids[row]))
    return out


def read_recorded_poses(path: str | Path) -> list[PoseRecord]:
    """Every `goalflow.TrajectoryPoses` log call (and every Clear of an entity that carries them) in an `.rrd`,
    in stream order, read with Rerun's `RrdReader`."""
    records: list[PoseRecord] = []
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        batch = chunk.to_record_batch()
        if column_name(X) in batch.schema.names or CLEAR_COLUMN in batch.schema.names:
            records.extend(_records_of(chunk.entity_path, batch))
    carriers = {r.entity for r in records if not r.cleared}
    return [r for r in records if r.entity in carriers]


def latest_poses(records: Sequence[PoseRecord], entity: str, **time: int) -> PoseRecord | None:
    """What the viewer shows on `entity` with its time cursor at `time` (e.g. `replan=3`): Rerun's latest-at.

    Static data wins over temporal data (as in Rerun). Otherwise the record with the greatest time at or before
    `time` on the given timelines, on a tie the one logged later (its RowId, as the viewer decides; the chunks of
    a stream need not come in log order), then the later one in the stream; records without one of those
    timelines are not shown on it. None when nothing is logged there, or when the entity was cleared last.
    """
    candidates = [r for r in records if r.entity == entity]
    static = [r for r in candidates if not r.time]
    if static:
        chosen = max(enumerate(static), key=lambda item: (item[1].row_id, item[0]))[1]
    else:
        visible = [(tuple(r.time[k] for k in time), r.row_id, order, r) for order, r in enumerate(candidates)
                   if all(k in r.time and r.time[k] <= v for k, v in time.items())]
        if not visible:
            return None
        chosen = max(visible, key=lambda item: item[:3])[3]
    return None if chosen.cleared else chosen
