"""Recordings that can be re-scored: every ego trajectory a recording draws carries its (x, y, heading) poses in the
current ego frame as `goalflow.TrajectoryPoses` components, and Rerun's own reader gives back exactly the arrays
the planner produced (batch `scene` recordings, the interactive `replan` timeline and its saved snapshot)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
import viser

from goalflow_core.geometry import local_to_global, wrap_angle
from goalflow_core.model.types import PlanParams, PlanResult, SceneEncoding
from goalflow_viz.interactive.session import InteractiveSession
from goalflow_viz.model_source import LoadedPlanner
from goalflow_viz.planned_scene import LoadedScene, plan_scene
from goalflow_viz.recording import paths, streams, trajectory_poses
from goalflow_viz.recording.batch import batch_replan
from goalflow_viz.recording.log_replan import log_replan
from goalflow_viz.recording.trajectory_poses import (
    PLAN_POSE_TIMES_S,
    latest_poses,
    pose_components,
    read_recorded_poses,
)
from tests.viz import scene_fixture as sf
from tests.viz.replan_fixtures import DictSource, TinyPlanner

NUM_SAMPLES = 5


def with_headings(result: PlanResult) -> PlanResult:
    """The plan with a distinct heading at every (sample, pose), some near +-pi, so a swapped row, field or pose,
    or a re-wrapped angle, changes the numbers; chosen / shadow / output stay the planner's own picks."""
    m, p = result.samples.shape[:2]
    heading = wrap_angle(2.9 + 0.37 * np.arange(m)[:, None] + 0.05 * np.arange(p)[None]).astype(np.float32)
    samples = result.samples.copy()
    samples[..., 2] = heading
    chosen = samples.mean(0) if result.chosen_index is None else samples[result.chosen_index]
    changes: dict[str, object] = {"samples": samples, "chosen": chosen}
    output = chosen
    if result.shadow_samples is not None:
        shadow_samples = result.shadow_samples.copy()
        shadow_samples[..., 2] = -heading
        changes.update(shadow_samples=shadow_samples, shadow=shadow_samples.mean(0))
        output = changes["shadow"] if result.used_shadow else chosen
    changes["output"] = output
    return dataclasses.replace(result, **changes)


class HeadingPlanner(TinyPlanner):
    """TinyPlanner whose trajectories carry non-trivial headings."""

    def plan(self, encoding: SceneEncoding, params: PlanParams, cache: object | None = None) -> PlanResult:
        result = with_headings(super().plan(encoding, params, cache))
        if not params.keep_denoise_steps:
            return result
        # x_t from the start noise (scaled to 0) to the plan, as the real planner's "keep x_t steps" returns them
        fractions = np.linspace(0.0, 1.0, params.steps + 1, dtype=np.float32)
        return dataclasses.replace(result, denoise_steps=np.stack([result.samples * f for f in fractions]))


def curved_scene(folder: Path, token: str = "00000000000000c4"):
    """The fixture scene with a future that turns left 0.1 rad per frame on a 20 m radius (human headings != 0)."""
    scene = sf.make_scene(folder, token=token)
    origin = scene.current_frame.ego.pose_global
    for k, frame in enumerate(scene.frames[scene.current_index + 1 :], start=1):
        theta = 0.1 * k
        local = np.array([20.0 * np.sin(theta), 20.0 * (1 - np.cos(theta)), theta])
        ego = dataclasses.replace(frame.ego, pose_global=local_to_global(local, origin))
        scene.frames[scene.current_index + k] = dataclasses.replace(frame, ego=ego)
    return scene


def _assert_poses(record, expected: np.ndarray) -> None:
    """Equal to the planner's array at float32 precision (the planner's float32 arrays come back bit for bit)."""
    expected = np.asarray(expected, dtype=np.float32)
    expected = expected[None] if expected.ndim == 2 else expected
    assert record is not None
    assert record.poses.dtype == np.float32 and record.poses.shape == expected.shape
    np.testing.assert_array_equal(record.poses, expected)


# ----------------------------------------------------------------------------------------------------------------
# The batch `scene` recording (log_replan.log_replan, the path `scene` / `record` take)


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recorded_poses")
    scene = curved_scene(tmp / "scene")
    model = LoadedPlanner(HeadingPlanner(), "in-process HeadingPlanner", "tiny", False, 0.0)
    scene_session = LoadedScene(scene, model, "test scene")
    # a low shadow threshold makes the output the shadow, so output, chosen and shadow are three different arrays
    params = PlanParams(samples=NUM_SAMPLES, steps=2, keep_denoise_steps=True, shadow_threshold=0.3)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="recorded-poses", send_properties=False)
    stream = rec.binary_stream()
    planned = plan_scene(scene_session, params)
    log_replan(rec, batch_replan(planned))
    result = planned.result
    assert result.used_shadow and not np.array_equal(result.output, result.chosen)
    path = tmp / "scene.rrd"
    path.write_bytes(stream.read(flush=True) or b"")
    return path, scene, result


def test_scene_recording_carries_every_trajectory_as_the_planner_made_it(batch) -> None:
    path, scene, result = batch
    records = read_recorded_poses(path)
    frame = {paths.TIMELINE_FRAME: 0}
    samples = latest_poses(records, paths.PLAN_SAMPLES, **frame)
    _assert_poses(samples, result.samples)
    np.testing.assert_array_equal(samples.sample_index, np.arange(NUM_SAMPLES))
    for entity, expected in ((paths.PLAN_CHOSEN, result.chosen), (paths.PLAN_SHADOW, result.shadow),
                             (paths.PLAN_OUTPUT, result.output)):
        record = latest_poses(records, entity, **frame)
        _assert_poses(record, expected)
        assert record.sample_index is None
    _assert_poses(latest_poses(records, paths.PLAN_SHADOW_SAMPLES, **frame), result.shadow_samples)
    # every pose of a plan is at 0.5 .. 4.0 s, the first at 0.5 s
    np.testing.assert_array_equal(samples.times_s, np.tile(np.arange(1, 9) * 0.5, (NUM_SAMPLES, 1)))
    assert samples.time[paths.TIMELINE_TIMESTAMP] == scene.frames[0].timestamp_us * 1000  # ns on `timestamp`


def test_the_human_trajectory_is_the_one_the_scorer_grades(batch) -> None:
    path, scene, _ = batch
    human = latest_poses(read_recorded_poses(path), paths.EGO_HUMAN_FUTURE)
    assert human.time == {}  # static: the same at every frame and re-plan
    assert human.poses.shape == (1, sf.NUM_FUTURE, 3)
    scored = scene.future_trajectory(8)  # what LoadedScene.metrics scores as "human"
    np.testing.assert_array_equal(human.poses[0, :8], scored.astype(np.float32))
    np.testing.assert_allclose(human.poses[0, :8, 2], 0.1 * np.arange(1, 9), atol=1e-6)  # ego frame, radians
    np.testing.assert_allclose(human.times_s[0], 0.5 * np.arange(1, sf.NUM_FUTURE + 1), atol=1e-6)
    history = latest_poses(read_recorded_poses(path), paths.EGO_HISTORY)
    np.testing.assert_array_equal(history.poses[0], scene.history_trajectory().astype(np.float32))
    np.testing.assert_allclose(history.times_s[0], [-1.5, -1.0, -0.5, 0.0], atol=1e-6)


def test_denoise_steps_carry_each_x_t(batch) -> None:
    path, _, result = batch
    records = read_recorded_poses(path)
    assert result.denoise_steps is not None and len(result.denoise_steps) == 3  # steps = 2: x_0, x_0.5, x_1
    for step, x_t in enumerate(result.denoise_steps):
        record = latest_poses(records, paths.PLAN_DENOISE, denoise_step=step)
        _assert_poses(record, x_t)
        np.testing.assert_array_equal(record.sample_index, np.arange(NUM_SAMPLES))


def test_columns_read_with_the_plain_rrd_reader_have_the_documented_layout(batch) -> None:
    path, _, result = batch
    rec = sf.Recording(path)
    batches = [b for b in rec.batches[paths.PLAN_SAMPLES] if trajectory_poses.column_name("x") in b.schema.names]
    column = batches[-1].column(trajectory_poses.column_name("heading"))
    assert column.type == pa.list_(pa.list_(pa.float32(), 8))  # per log call: M instances of 8 headings
    assert rec.last(paths.PLAN_SAMPLES, "goalflow.TrajectoryPoses:heading") == result.samples[..., 2].tolist()
    assert rec.last(paths.PLAN_OUTPUT, "goalflow.TrajectoryPoses:x") == [result.output[:, 0].tolist()]
    assert rec.last(paths.PLAN_OUTPUT, "goalflow.TrajectoryPoses:time_s") == [PLAN_POSE_TIMES_S.tolist()]
    assert rec.last(paths.PLAN_SAMPLES, "goalflow.TrajectoryPoses:sample_index") == list(range(NUM_SAMPLES))
    # one strip per trajectory: instance i of the poses is strip i
    strips = np.array(rec.last(paths.PLAN_SAMPLES, "LineStrips3D:strips"))
    np.testing.assert_array_equal(strips[..., :2], result.samples[..., :2])


# ----------------------------------------------------------------------------------------------------------------
# Logger-level cases the scene path does not reach


def test_outcome_groups_carry_their_samples_and_rows(tmp_path: Path) -> None:
    result = with_headings(sf.make_plan_result(6, 2))
    outcome = np.array(["safe", "collision", "safe", "off_road", "safe", "collision"])
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="outcome-poses", send_properties=False)
    stream = rec.binary_stream()
    streams.log_sample_outcomes(rec, result.samples, outcome, {"pdms": np.linspace(0, 1, 6)},
                                streams.StreamTime(0, 0))
    path = tmp_path / "outcomes.rrd"
    path.write_bytes(stream.read(flush=True) or b"")
    records = read_recorded_poses(path)
    for group in ("safe", "collision", "off_road"):
        rows = np.flatnonzero(outcome == group)
        record = latest_poses(records, paths.plan_outcome(group))
        _assert_poses(record, result.samples[rows])
        np.testing.assert_array_equal(record.sample_index, rows)
    assert latest_poses(records, paths.plan_outcome("other_failure")) is None  # cleared, no poses


def test_one_trajectory_and_a_batch_have_one_layout_and_bad_shapes_are_refused() -> None:
    single = pose_components(np.zeros((8, 3)), PLAN_POSE_TIMES_S)
    batch = pose_components(np.zeros((3, 8, 3)), PLAN_POSE_TIMES_S, np.arange(3))
    assert {name: len(column) for name, column in single.items()} == {n: 1 for n in ("x", "y", "heading", "time_s")}
    lengths = {name: len(column) for name, column in batch.items()}
    assert set(lengths.values()) == {3} and "sample_index" in lengths
    with pytest.raises(ValueError):
        pose_components(np.zeros((8, 2)), PLAN_POSE_TIMES_S)
    with pytest.raises(ValueError):
        pose_components(np.zeros((3, 8, 3)), PLAN_POSE_TIMES_S, np.arange(2))


# ----------------------------------------------------------------------------------------------------------------
# The interactive `replan` timeline


class _Recordings:
    def __init__(self) -> None:
        self.streams: dict[str, rr.BinaryStream] = {}

    def __call__(self, token: str) -> rr.RecordingStream:
        rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=f"poses-{token}", send_properties=False)
        self.streams[token] = rec.binary_stream()
        return rec


def test_every_replan_keeps_its_own_poses_and_a_saved_snapshot_too(tmp_path: Path) -> None:
    source = DictSource(tmp_path / "scenes")
    recordings = _Recordings()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, source, HeadingPlanner(), recordings,
                             defaults=PlanParams(samples=NUM_SAMPLES, steps=2)).start()
    try:
        assert app.wait_idle(30)
        app.plan_controls.numeric["sigma"].value = 0.3
        assert app.wait_idle(30)
        app.plan_controls.numeric["shadow_threshold"].value = 0.3
        assert app.wait_idle(30)
        app.plan_controls.toggles["shadow"].value = False
        assert app.wait_idle(30)
        app.actions.save_button.value = True
        assert app.wait_idle(30)
        token = app.loaded_token
        path = tmp_path / "live.rrd"
        path.write_bytes(recordings.streams[token].read(flush=True) or b"")
    finally:
        app.close()
        server.stop()
    assert [r.index for r in app.history] == [1, 2, 3, 4]
    assert [r.result.used_shadow for r in app.history] == [False, False, True, False]
    assert app.history[-1].result.shadow is None
    records = read_recorded_poses(path)
    for record in app.history:
        at = {paths.TIMELINE_REPLAN: record.index}
        _assert_poses(latest_poses(records, paths.PLAN_SAMPLES, **at), record.result.samples)
        _assert_poses(latest_poses(records, paths.PLAN_CHOSEN, **at), record.result.chosen)
        _assert_poses(latest_poses(records, paths.PLAN_OUTPUT, **at), record.result.output)
        if record.result.shadow is None:
            # shadow off: cleared, so what the viewer shows at this re-plan is no shadow, not the last one's
            assert latest_poses(records, paths.PLAN_SHADOW, **at) is None
            assert latest_poses(records, paths.PLAN_SHADOW_SAMPLES, **at) is None
        else:
            _assert_poses(latest_poses(records, paths.PLAN_SHADOW, **at), record.result.shadow)
    assert not np.array_equal(app.history[0].result.samples, app.history[1].result.samples)  # sigma changed them
    human = latest_poses(records, paths.EGO_HUMAN_FUTURE)
    scene = source.load_scene(token)
    np.testing.assert_array_equal(human.poses[0, :8], scene.future_trajectory(8).astype(np.float32))
    # the saved snapshot (the page's "save" button) is re-scorable on its own
    assert app.last_saved is not None
    snapshot = tmp_path / "snapshot.rrd"
    snapshot.write_bytes(app.last_saved[1])
    saved = read_recorded_poses(snapshot)
    last = app.history[-1]
    _assert_poses(latest_poses(saved, paths.PLAN_OUTPUT, replan=last.index), last.result.output)
    _assert_poses(latest_poses(saved, paths.EGO_HUMAN_FUTURE), scene.future_trajectory(sf.NUM_FUTURE))
