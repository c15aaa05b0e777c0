"""`latest_poses` answers as Rerun's latest-at does: at equal times the row logged later (its RowId) wins, whatever
order the chunks of a stream come back in (the pin test once read a start-up clear after the pin's own poses)."""

from __future__ import annotations

import numpy as np
import rerun as rr

from goalflow_viz.recording import paths
from goalflow_viz.recording.trajectory_poses import (
    ARCHETYPE,
    PLAN_POSE_TIMES_S,
    PoseRecord,
    latest_poses,
    pose_components,
    read_recorded_poses,
)


def _poses(value: float) -> PoseRecord:
    return PoseRecord("/e", np.full((1, 8, 3), value, np.float32), np.zeros((1, 8), np.float32), None, {"replan": 1})


def test_at_equal_times_the_later_row_id_wins_not_the_later_chunk():
    cleared = PoseRecord("/e", np.zeros((0, 0, 3), np.float32), np.zeros((0, 0), np.float32), None, {"replan": 1},
                         row_id=bytes(15) + b"\x01")
    drawn = PoseRecord("/e", np.ones((1, 8, 3), np.float32), np.zeros((1, 8), np.float32), None, {"replan": 1},
                       row_id=bytes(15) + b"\x02")
    assert latest_poses([drawn, cleared], "/e", replan=1) is drawn  # listed last, logged first: the clear loses
    assert latest_poses([cleared, drawn], "/e", replan=1) is drawn
    assert latest_poses([_poses(1.0), _poses(2.0)], "/e", replan=1).poses[0, 0, 0] == 2.0  # no RowId: stream order


def test_recorded_rows_carry_increasing_row_ids(tmp_path):
    path = tmp_path / "two.rrd"
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="row-ids", send_properties=False)
    rec.save(str(path))
    rec.set_time("replan", sequence=1)
    for value in (1.0, 2.0):
        columns = pose_components(np.full((1, 8, 3), value), PLAN_POSE_TIMES_S[None])
        rec.log(paths.PLAN_OUTPUT, rr.DynamicArchetype(ARCHETYPE, components=columns))
    rec.flush()
    rec.disconnect()
    records = [r for r in read_recorded_poses(path) if r.entity == paths.PLAN_OUTPUT]
    assert len(records) == 2 and records[0].row_id < records[1].row_id and len(records[0].row_id) == 16
    assert latest_poses(records, paths.PLAN_OUTPUT, replan=1).poses[0, 0, 0] == 2.0
