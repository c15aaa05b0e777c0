"""A batch recording's size against its scene's sensor bytes (`recording.rrd_size`), what keeps it small (no
`log_time` column, no Clear of an entity a batch never drew; an interactive re-plan recolours the score cloud
without its points), and that recording with numpy's BLAS on one thread (what `ThreadPolicy` sets for every
command) stores the same numbers as on two."""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.model_source import ModelSpec, load_planner
from goalflow_viz.planned_scene import open_loaded_scene, plan_scene
from goalflow_viz.recording import paths
from goalflow_viz.recording.batch import RecordJob, batch_replan, record_scenes
from goalflow_viz.recording.log_replan import log_replan
from goalflow_viz.recording.rrd_size import recorded_sensors, rrd_parts, scene_sensor_bytes
from goalflow_viz.recording.sinks import atomic_rrd, memory_recording
from goalflow_viz.replan import RecordingKind, Replan
from tests.data_fixtures import build_small_split
from tests.viz.scene_fixture import Recording

# The fixture's sensors sit near a demo scene's (eight 640 x 360 JPEGs and a cloud whose PCD file is most of the
# bytes: 517 kB here, 400-650 kB there), so the ratio moves with the recording's own overhead (blueprint, Rerun's
# footer, per-chunk schemas, duplicated data) as a demo scene's does. Measured when this test was written: 2.237x;
# with the recording's `log_time` and the batch's no-op Clears back (as before issue 27) 2.286x, and the demo
# scenes were 2.11-2.55x. A new stream or a bigger layout must raise the bound on purpose.
MAX_RATIO = 2.25
PLAN_FLAGS = {"samples": 64, "steps": 5, "keep_denoise_steps": True}


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    info = build_small_split(tmp_path_factory.mktemp("size_split"), num_logs=3, image_size=(640, 360),
                             num_points=20000)
    opened = open_dataset(DataSpec(info.data_root, info.maps_root, info.split))
    return info, opened, load_planner(ModelSpec())


@pytest.fixture(scope="module")
def recorded(split, tmp_path_factory):
    """One scene recorded the way `record` does (in this process, `record_scenes`)."""
    info, opened, model = split
    token = opened.dataset.tokens()[0]
    out = tmp_path_factory.mktemp("size_out")
    job = RecordJob(data=DataSpec(info.data_root, info.maps_root, info.split), model=ModelSpec(),
                    plan_changes=tuple(PLAN_FLAGS.items()), out_dir=out)
    summary = record_scenes(job, [token], opened=opened, model=model)
    assert not summary.failed, summary.text()
    return token, out / f"{token}.rrd"


def test_recording_bytes_over_sensor_bytes_stay_below_the_bound(split, recorded):
    _, opened, _ = split
    token, path = recorded
    cameras, lidar = recorded_sensors(path)
    assert len(cameras) == 8 and lidar
    sensors = scene_sensor_bytes(opened.dataset.load_scene(token), cameras, lidar)
    frame = opened.dataset.load_scene(token).current_frame
    expected = sum(c.image_path.stat().st_size for c in frame.cameras.values()) + frame.lidar.path.stat().st_size
    assert sensors == expected  # every camera file and the LiDAR file of the current frame
    size = path.stat().st_size
    parts = rrd_parts(path.read_bytes())
    assert parts.total == size == parts.recording + parts.blueprint + parts.footer + parts.other
    assert parts.blueprint > 0 and parts.footer > 0  # the layout and Rerun's manifest are in the file
    assert size / sensors <= MAX_RATIO, (
        f"{path.name}: {size} bytes = {size / sensors:.2f}x its sensor bytes ({sensors}); recording chunks "
        f"{parts.recording}, blueprint {parts.blueprint}, footer {parts.footer}")


def test_batch_recording_has_no_log_time_and_no_clears(recorded):
    _, path = recorded
    rec = Recording(path)
    for entity, batches in rec.batches.items():
        for batch in batches:
            assert "log_time" not in batch.schema.names, entity
            assert "Clear:is_recursive" not in batch.schema.names, entity
    # what the recording promises is there
    for entity in (paths.LIDAR, paths.camera("CAM_F0"), paths.PLAN_SAMPLES, paths.PLAN_OUTPUT, paths.PLAN_DENOISE,
                   paths.score_map("final"), paths.score_map("distance"), paths.score_map("dac"), paths.BEV_FEATURE,
                   paths.SUMMARY):
        assert entity in rec.entity_paths, entity
    assert rec.timeline_values(paths.TIMELINE_DENOISE_STEP) == set(range(PLAN_FLAGS["steps"] + 1))


def _data_columns(path) -> dict[tuple[str, str], list]:
    """Every entity's data columns, the summary (it holds the stage timings) and the start time left out."""
    out: dict[tuple[str, str], list] = {}
    rec = Recording(path)
    for entity, batches in rec.batches.items():
        if entity in (paths.SUMMARY, "/__properties"):
            continue
        for batch in batches:
            for field in batch.schema:
                if (field.metadata or {}).get(b"rerun:kind") == b"data":
                    out.setdefault((entity, field.name), []).extend(batch.column(field.name).to_pylist())
    return out


def test_one_blas_thread_records_the_same_numbers(split, recorded, tmp_path):
    _, opened, model = split
    token, _ = recorded
    columns = []
    for threads in (1, 2):
        with threadpool_limits(threads, user_api="blas"):
            assert {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"} == {threads}
            session = open_loaded_scene(opened, token, model)
            planned = plan_scene(session, session.default_params(**PLAN_FLAGS))
            path = tmp_path / f"blas_{threads}.rrd"
            with atomic_rrd(path) as rec:
                log_replan(rec, batch_replan(planned))
            columns.append(_data_columns(path))
    assert columns[0] == columns[1]


def test_interactive_replans_recolour_the_final_cloud_without_its_points(split, tmp_path):
    _, opened, model = split
    session = open_loaded_scene(opened, opened.dataset.tokens()[0], model)
    first = plan_scene(session, session.default_params(samples=8, steps=1))
    second = plan_scene(session, session.default_params(samples=8, steps=1, distance_weight=5.0))
    with memory_recording() as (rec, data):
        log_replan(rec, Replan(first, kind=RecordingKind.INTERACTIVE, index=1))
        log_replan(rec, Replan(second, kind=RecordingKind.INTERACTIVE, index=2), with_scene=False)
    rows: dict[int, dict] = {}
    for batch in Recording(data[0], tmp_path).batches[paths.score_map("final")]:
        for i, replan in enumerate(batch.column(paths.TIMELINE_REPLAN).to_pylist()):
            rows[replan] = {name: batch.column(name)[i].as_py() for name in batch.schema.names}
    assert sorted(rows) == [0, 1, 2]
    vocabulary = session.encoding.goal_scores.vocabulary
    assert len(rows[0]["Points3D:positions"]) == len(vocabulary)  # the scene's cloud, once
    for replan, planned in ((1, first), (2, second)):
        assert rows[replan].get("Points3D:positions") is None  # no second copy of the points
        assert len(rows[replan]["Points3D:colors"]) == len(vocabulary)
        assert rows[replan]["score"] == pytest.approx(planned.result.goal_final_score.tolist())
    assert rows[1]["score"] != rows[2]["score"]  # the weights changed the cloud
