"""The interactive session end to end: a real Viser server on a free port, the real GoalFlowPlanner (demo config,
random init) over a real-format split, real Rerun recordings read back with RrdReader, and a websocket client
speaking Viser's protocol for browser-side events (pool-thread callbacks, ground clicks, handle drags)."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import torch
import viser
from typer.testing import CliRunner

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.errors import CorruptLogError, SceneNotFound
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import GoalSource, PlanParams
from goalflow_core.model.vocabulary import synthetic_vocabulary
from goalflow_viz.cli import app
from goalflow_viz.data_source import DataSpec
from goalflow_viz.interactive.servers import ServeConfig, serve_interactive, serve_split
from goalflow_viz.interactive.session import InteractiveSession
from goalflow_viz.model_source import ModelSpec
from goalflow_viz.ports import pick_port
from goalflow_viz.recording import paths
from tests.viz.replan_fixtures import DictSource, TinyPlanner
from tests.viz.scene_fixture import Recording
from tests.viz.viser_probe import probe

# Small enough for a loaded 2-core CI box; the benchmark measures the demo config (128 samples, T = 5, shadow on).
TEST_DEFAULTS = PlanParams(samples=8, steps=2)


class MemoryRecordings:
    """One in-memory Rerun recording per token; `read(token)` parses everything logged so far."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.streams: dict[str, rr.BinaryStream] = {}
        self.data: dict[str, bytes] = {}
        self.made: list[str] = []

    def __call__(self, token: str) -> rr.RecordingStream:
        rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=f"test-{token}", send_properties=False)
        self.streams[token] = rec.binary_stream()
        self.data[token] = b""
        self.made.append(token)
        return rec

    def read(self, token: str) -> Recording:
        self.data[token] += self.streams[token].read(flush=True) or b""
        folder = self.tmp_path / f"rrd_{token}_{len(self.data[token])}"
        folder.mkdir(exist_ok=True)
        return Recording(self.data[token], folder)


@pytest.fixture(scope="module")
def planner() -> GoalFlowPlanner:
    torch.manual_seed(0)
    config = GoalFlowConfig.demo()
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size)
    return GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary, GoalFlowNaviModel(config, vocabulary))


@pytest.fixture(scope="module")
def dataset(small_split: tuple[Path, str, Path]) -> NavsimDataset:
    data_root, split, maps_root = small_split
    return NavsimDataset(data_root, split, maps_root)


@pytest.fixture
def recordings(tmp_path: Path) -> MemoryRecordings:
    return MemoryRecordings(tmp_path)


@pytest.fixture
def session(dataset: NavsimDataset, planner: GoalFlowPlanner,
            recordings: MemoryRecordings) -> Iterator[InteractiveSession]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, dataset, planner, recordings, defaults=TEST_DEFAULTS).start()
    assert app.wait_idle(60)
    yield app
    app.close()
    server.stop()


def _url(app: InteractiveSession) -> str:
    return f"http://127.0.0.1:{app.server.get_port()}"


def _wait_for_replans(app: InteractiveSession, count: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while len(app.history) < count and time.monotonic() < deadline:
        time.sleep(0.02)
    assert app.wait_idle(timeout)
    assert len(app.history) >= count, f"expected {count} re-plans, got {len(app.history)}"


def test_initial_plan_encodes_once_and_logs_replan_one(session: InteractiveSession,
                                                       recordings: MemoryRecordings) -> None:
    token = session.navigator.tokens[0]
    assert session.encode_count == 1 and session.loaded_token == token and len(session.history) == 1
    first = session.history[0]
    assert first.index == 1 and first.params == session.plan_controls.params()
    assert first.result.samples.shape == (8, 8, 3)
    assert {"plan", "selection", "rerun", "viser", "total"} <= set(first.latency_ms)
    rec = recordings.read(token)
    assert rec.timeline_values(paths.TIMELINE_REPLAN) == {0, 1}
    assert rec.last(paths.replan_param("sigma"), "Scalars:scalars") == pytest.approx([0.1])
    assert len(rec.last(paths.PLAN_SAMPLES, "LineStrips3D:strips")) == 8
    assert "Re-plan #1" in rec.last(paths.REPLAN_SUMMARY, "TextDocument:text")[0]
    assert "re-plan #1" in session.status.latency.content
    assert session.status.output.content.startswith("output: **")
    # the split has a map, so the output trajectory gets PDM metrics, shown on the page and in the summary
    assert first.output_row is not None and set(first.output_row) == {"nc", "dac", "ttc", "ep", "comfort", "pdms"}
    assert 0.0 <= first.output_row["pdms"] <= 1.0
    assert f"output: nc {first.output_row['nc']:.3f}" in session.status.metrics.content
    assert "; chosen: nc" in session.status.metrics.content
    # the snapshot streams are stamped at replan 0 so they stay visible while the replan timeline is scrubbed
    for entity in (paths.camera("CAM_F0"), paths.LIDAR, paths.BEV_SEMANTIC, paths.score_map("final")):
        stamps = [r for b in rec.batches[entity] if paths.TIMELINE_REPLAN in b.schema.names
                  for r in b.column(paths.TIMELINE_REPLAN).to_pylist()]
        # by time, not stream order: a re-plan's recoloured score cloud (colours and scores, no points) is a
        # chunk of its own, which the stream may hold before the scene's
        assert min(stamps) == 0, entity
    assert rec.timeline_values(paths.TIMELINE_REPLAN) == {0, 1}
    summary = rec.last(paths.SUMMARY, "TextDocument:text")[0]
    assert f"## Scene `{token}`" in summary and "sigma 0.1, steps 2, samples 8" in summary


CONTROL_VALUES: tuple[tuple[str, object], ...] = (
    ("sigma", 0.3), ("steps", 3), ("samples", 6), ("seed", 11), ("alpha", 2.0), ("top_k", 4),
    ("distance_weight", 0.5), ("dac_weight", 2.0), ("progress_weight", 0.0), ("scorer_lambda", 0.6),
    ("shadow_threshold", 0.3), ("shadow", False), ("keep_denoise_steps", True),
)


def test_each_control_triggers_exactly_one_replan_with_its_value(session: InteractiveSession,
                                                                 recordings: MemoryRecordings) -> None:
    controls = session.plan_controls
    for field, value in CONTROL_VALUES:
        before = len(session.history)
        handle = controls.toggles[field] if isinstance(value, bool) else controls.numeric[field]
        handle.value = value
        assert session.wait_idle(60)
        assert len(session.history) == before + 1, field
        record = session.history[-1]
        assert getattr(record.params, field) == pytest.approx(value), field
        assert record.result.params is record.params
    for value, field in ((GoalSource.GROUND_TRUTH, "goal_source"), ((6.0, -1.0), "goal_override_xy")):
        before = len(session.history)
        if field == "goal_source":
            controls.goal_source.value = value.value
        else:
            controls.goal_xy.value = value
        assert session.wait_idle(60) and len(session.history) == before + 1
        assert getattr(session.history[-1].params, field) == value
    last = session.history[-1].result
    assert last.samples.shape[0] == 6 and len(last.time_grid) == 3 + 1  # samples M and steps T reached the planner
    assert last.shadow is None and last.denoise_steps is not None
    token = session.loaded_token
    rec = recordings.read(token)
    assert rec.timeline_values(paths.TIMELINE_REPLAN) == set(range(0, len(session.history) + 1))
    assert rec.timeline_values(paths.TIMELINE_DENOISE_STEP) == {0, 1, 2, 3}  # "keep x_t steps" with T = 3
    for field, value in CONTROL_VALUES:
        logged = rec.last(paths.replan_param(field), "Scalars:scalars")[0]
        assert logged == pytest.approx(float(value)), field
    assert session.encode_count == 1  # slider moves never re-encode


def test_slider_moves_reuse_the_flows_they_leave_unchanged(session: InteractiveSession) -> None:
    controls = session.plan_controls
    controls.numeric["scorer_lambda"].value = 0.55  # selection only: both flows come from the scene's cache
    assert session.wait_idle(60)
    assert session.history[-1].result.reused_flows == ("flow", "shadow_flow")
    assert "reused unchanged: flow, shadow_flow" in session.status.latency.content
    controls.goal_source.value = GoalSource.OVERRIDE.value
    assert session.wait_idle(60)
    controls.goal_xy.value = (9.0, 1.5)  # a new goal token: the conditioned flow runs, the goal-free one is reused
    assert session.wait_idle(60)
    record = session.history[-1]
    assert record.params.goal_source is GoalSource.OVERRIDE and record.result.reused_flows == ("shadow_flow",)
    fresh = session.planner.plan(session.loaded_encoding, record.params)
    np.testing.assert_array_equal(record.result.samples, fresh.samples)  # reuse never changes the answer
    controls.numeric["sigma"].value = 0.25  # new start noise: everything runs
    assert session.wait_idle(60)
    assert session.history[-1].result.reused_flows == ()
    assert "reused" not in session.status.latency.content


def test_burst_of_fifty_browser_slider_updates_ends_in_the_last_value(session: InteractiveSession) -> None:
    before = len(session.history)
    values = [round(0.01 * i, 2) for i in range(1, 51)]
    with probe(_url(session)) as client:
        for value in values:
            client.set_value("noise sigma", value)  # each runs its callback on Viser's thread pool
        deadline = time.monotonic() + 30
        while session.plan_controls.numeric["sigma"].value != 0.5 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # let the last pool-thread callbacks submit
        assert session.wait_idle(60)
    new = session.history[before:]
    assert new[-1].params.sigma == pytest.approx(0.5)
    assert 1 <= len(new) < 25, f"{len(new)} re-plans for 50 updates: the queue did not coalesce"
    stats = session.worker.stats
    assert not session.worker.pending and stats.handled + stats.coalesced == stats.submitted
    assert [r.index for r in session.history] == list(range(1, len(session.history) + 1))


def test_ground_click_sets_the_override_and_the_next_plan_uses_it(session: InteractiveSession,
                                                                 recordings: MemoryRecordings) -> None:
    vocabulary = session.planner.vocabulary
    target = vocabulary[int(np.argmax(vocabulary[:, 0]))][:2] + np.array([0.3, -0.2])
    origin = np.array([0.0, 0.0, 40.0])
    direction = np.array([target[0], target[1], -40.0])
    before = len(session.history)
    with probe(_url(session)) as client:
        client.click_scene(origin, direction / np.linalg.norm(direction))
        _wait_for_replans(session, before + 1)
    record = session.history[-1]
    snapped = vocabulary[np.argmin(np.sum((vocabulary[:, :2] - target) ** 2, axis=1)), :2]
    assert record.reason == "ground_click" and len(session.history) == before + 1
    assert record.params.goal_source is GoalSource.OVERRIDE
    assert record.params.goal_override_xy == pytest.approx(tuple(snapped), abs=1e-4)
    assert record.result.goal_xy == pytest.approx(snapped, abs=1e-4)
    assert tuple(session.plan_controls.goal_handle.position[:2]) == pytest.approx(tuple(snapped), abs=1e-4)
    rec = recordings.read(session.loaded_token)
    goal = rec.last(paths.GOAL_SELECTED, "Points3D:positions")[0]
    assert goal[:2] == pytest.approx(list(snapped), abs=1e-4)


def test_dragging_the_goal_handle_plans_to_the_raw_point(session: InteractiveSession) -> None:
    before = len(session.history)
    with probe(_url(session)) as client:
        client.drag_transform("/controls/goal_handle", (15.0, 2.5, 0.0))
        _wait_for_replans(session, before + 1)
    record = session.history[-1]
    assert record.reason == "goal_handle" and record.params.goal_source is GoalSource.OVERRIDE
    assert record.params.goal_override_xy == pytest.approx((15.0, 2.5))
    assert record.result.goal_xy == pytest.approx([15.0, 2.5])


def test_scene_switch_reencodes_and_keeps_each_scene_history(session: InteractiveSession,
                                                             recordings: MemoryRecordings) -> None:
    first, second = session.navigator.tokens[:2]
    session.plan_controls.numeric["seed"].value = 3
    assert session.wait_idle(60)
    session.navigator.next_button.value = True
    assert session.wait_idle(60)
    assert session.loaded_token == second and session.encode_count == 2
    assert session.history[-1].token == second and session.history[-1].index == 1
    assert session.history[-1].params.seed == 3  # the parameters carry over to the new scene
    session.plan_controls.numeric["sigma"].value = 0.2
    assert session.wait_idle(60) and session.encode_count == 2
    session.navigator.token_box.value = first
    assert session.wait_idle(60)
    assert session.loaded_token == first and session.encode_count == 3
    assert session.history[-1].index == 3  # replan 1 (start), 2 (seed), then 3 back on the first scene
    assert recordings.made == [first, second]  # one recording per scene, reused on return
    assert recordings.read(second).timeline_values(paths.TIMELINE_REPLAN) == {0, 1, 2}  # 0: the scene snapshot
    assert recordings.read(first).timeline_values(paths.TIMELINE_REPLAN) == {0, 1, 2, 3}


def test_out_of_range_values_are_clamped_or_refused_visibly(session: InteractiveSession) -> None:
    before = len(session.history)
    session.plan_controls.numeric["sigma"].value = 5.0
    assert session.wait_idle(60) and len(session.history) == before + 1
    assert session.history[-1].params.sigma == 0.5
    session.plan_controls.numeric["top_k"].value = -3
    assert session.wait_idle(60) and session.history[-1].params.top_k == 1
    session.plan_controls.goal_source.value = "nowhere"
    session.navigator.token_box.value = "ffffffffffffffff"
    assert session.wait_idle(60) and len(session.history) == before + 2  # refusals re-plan nothing
    with probe(_url(session)) as client:
        client.drain(0.3)
        notes = [m for m in client.state.markdown() if m.startswith("**note:**")]
    assert notes and "not in this split" in notes[-1]
    assert session.worker.stats.failed == 0


def test_save_button_sends_a_readable_snapshot(session: InteractiveSession, tmp_path: Path) -> None:
    session.actions.save_button.value = True
    assert session.wait_idle(60)
    assert session.last_saved is not None
    filename, data = session.last_saved
    assert filename == f"goalflow_{session.loaded_token}_replan1.rrd"
    rec = Recording(data, tmp_path)
    assert {paths.PLAN_SAMPLES, paths.PLAN_OUTPUT, paths.REPLAN_SUMMARY, paths.EGO_BOX} <= rec.entity_paths
    assert rec.timeline_values(paths.TIMELINE_REPLAN) == {0, 1}
    assert len(rec.reader.blueprints()) == 1  # the interactive layout (Scene + Re-plans tabs) travels with it
    assert session.messages.last_message.startswith(f"saved {filename}")


def test_a_real_client_sees_every_control(session: InteractiveSession) -> None:
    with probe(_url(session)) as client:
        client.drain(0.3)
        components = client.state.components()
        sliders = client.state.components("GuiSliderMessage")
    expected = {
        "noise sigma", "steps T", "samples M", "seed", "schedule alpha", "goal top-k", "w distance", "w DAC",
        "scorer lambda", "shadow trajectory", "shadow threshold", "goal source", "goal override", "keep raw click",
        "re-run", "reset to checkpoint defaults", "save .rrd", "previous scene", "next scene", "token",
    }
    assert expected <= set(components)
    assert (sliders["noise sigma"]["props"]["min"], sliders["noise sigma"]["props"]["max"]) == (0.0, 0.5)
    assert (sliders["steps T"]["props"]["min"], sliders["steps T"]["props"]["max"]) == (1, 50)
    assert (sliders["samples M"]["props"]["min"], sliders["samples M"]["props"]["max"]) == (1, 512)
    assert components["goal source"]["props"]["options"] == ["predicted", "ground_truth", "override", "none"]


def test_worker_never_plans_concurrently_under_a_browser_burst(tmp_path: Path) -> None:
    planner = TinyPlanner(plan_delay_s=0.02)
    source = DictSource(tmp_path / "scenes")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, source, planner, MemoryRecordings(tmp_path)).start()
    try:
        assert app.wait_idle(30)
        with probe(f"http://127.0.0.1:{server.get_port()}") as client:
            for seed in range(1, 41):
                client.set_value("seed", seed)
            deadline = time.monotonic() + 20
            while app.plan_controls.numeric["seed"].value != 40 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.2)
            assert app.wait_idle(30)
        assert planner.max_concurrent_calls == 1
        assert planner.planned[-1].seed == 40 and len(planner.planned) < 20
        assert planner.encoded_tokens == [source.tokens()[0]]
    finally:
        app.close()
        server.stop()


def test_initial_params_start_the_page_and_reset_returns_to_the_checkpoint(tmp_path: Path) -> None:
    defaults = PlanParams(samples=16, steps=4)
    initial = PlanParams(samples=16, steps=4, sigma=0.35, seed=9, shadow=False)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, DictSource(tmp_path / "scenes"), TinyPlanner(), MemoryRecordings(tmp_path),
                             defaults=defaults, initial_params=initial).start()
    try:
        assert app.wait_idle(30)
        first = app.history[0].params
        assert (first.sigma, first.seed, first.shadow) == (0.35, 9, False)
        app.actions.reset_button.value = True
        assert app.wait_idle(30) and len(app.history) == 2
        reset = app.history[-1].params
        assert (reset.sigma, reset.seed, reset.shadow, reset.samples) == (0.1, 0, True, 16)
    finally:
        app.close()
        server.stop()


def test_every_replan_logs_the_final_score_cloud_of_its_own_weights(tmp_path: Path) -> None:
    """Back at the default weights (reset), the `replan` timeline shows the defaults' cloud, not the last one."""
    planner, recordings = TinyPlanner(), MemoryRecordings(tmp_path)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, DictSource(tmp_path / "scenes"), planner, recordings,
                             defaults=PlanParams(samples=8, steps=2)).start()
    try:
        assert app.wait_idle(30)
        app.plan_controls.numeric["distance_weight"].value = 5.0
        assert app.wait_idle(30)
        app.actions.reset_button.value = True
        assert app.wait_idle(30) and [r.reason for r in app.history] == ["start", "distance_weight", "reset"]
        rec = recordings.read(app.loaded_token)
        by_replan: dict[int, list[float]] = {}
        for batch in rec.batches[paths.score_map("final")]:
            for replan, score in zip(batch.column(paths.TIMELINE_REPLAN).to_pylist(),
                                     batch.column("score").to_pylist(), strict=True):
                by_replan[replan] = score
        assert sorted(by_replan) == [0, 1, 2, 3]
        for record in app.history:
            expected = planner.final_score(app.loaded_encoding, record.params)
            np.testing.assert_allclose(by_replan[record.index], expected, rtol=1e-6)
        assert app.history[2].params.distance_weight == app.history[0].params.distance_weight != 5.0
        assert by_replan[3] == by_replan[1] and by_replan[3] != by_replan[2]
    finally:
        app.close()
        server.stop()


class _SourceWithABrokenScene(DictSource):
    def load_scene(self, token: str):  # noqa: ANN201
        if token == self.tokens()[1]:
            raise CorruptLogError(f"log of scene {token} is truncated; re-download it")
        return super().load_scene(token)


def test_a_scene_that_fails_to_load_is_reported_and_the_page_stays(tmp_path: Path) -> None:
    source = _SourceWithABrokenScene(tmp_path / "scenes")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, source, TinyPlanner(), MemoryRecordings(tmp_path)).start()
    try:
        assert app.wait_idle(30)
        first, broken = source.tokens()
        app.navigator.next_button.value = True
        assert app.wait_idle(30)
        assert "re-plan failed: log of scene" in app.messages.last_message
        assert app.navigator.token == first and app.navigator.token_box.value == first
        assert app.worker.stats.failed == 1 and not app.worker.busy
        app.plan_controls.numeric["seed"].value = 5  # the session keeps working on the loaded scene
        assert app.wait_idle(30)
        assert app.history[-1].token == first and app.history[-1].params.seed == 5
    finally:
        app.close()
        server.stop()


def test_serve_interactive_prints_both_urls_and_stops_cleanly(dataset: NavsimDataset, planner: GoalFlowPlanner,
                                                              recordings: MemoryRecordings) -> None:
    lines: list[str] = []
    stop = threading.Event()
    config = ServeConfig(viser_port=0, serve_rerun=False)
    thread = threading.Thread(target=serve_interactive, args=(dataset, planner), kwargs=dict(
        config=config, defaults=TEST_DEFAULTS, recording_for=recordings, echo=lines.append, stop=stop), daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not any(line.startswith("Viser controls:") for line in lines) and time.monotonic() < deadline:
        time.sleep(0.05)
    url = next(line.split(": ", 1)[1] for line in lines if line.startswith("Viser controls:"))
    with probe(url) as client:
        assert client.receive_until(lambda s: "noise sigma" in s.components(), 10)
    stop.set()
    thread.join(15)
    assert not thread.is_alive()
    port = int(url.rsplit(":", 1)[1])
    with socket.socket() as sock:
        assert sock.connect_ex(("127.0.0.1", port)) != 0  # the Viser port is closed again


def test_serve_rejects_an_unknown_token_before_opening_ports(small_split: tuple[Path, str, Path]) -> None:
    data_root, split, maps_root = small_split
    with pytest.raises(SceneNotFound, match="token 0123456789abcdef is not a scene of this split"):
        serve_split(DataSpec(data_root, maps_root, split), ModelSpec(),
                    ServeConfig(viser_port=0, grpc_port=0, web_port=0), token="0123456789abcdef", metrics=False,
                    echo=lambda *a, **k: None)


def test_serve_command_is_registered_with_its_port_options() -> None:
    result = CliRunner().invoke(app, ["serve", "--help"], terminal_width=200)
    assert result.exit_code == 0
    for option in ("--token", "--port", "--grpc-port", "--web-port", "--checkpoint", "--no-metrics"):
        assert option in result.output


def test_pick_port_takes_the_next_free_port() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        chosen = pick_port(taken)
        assert chosen != taken and taken < chosen <= taken + 100
    assert pick_port(0) > 0


def test_output_scores_update_on_every_replan(session: InteractiveSession, recordings: MemoryRecordings) -> None:
    for seed in (21, 22, 23):
        session.plan_controls.numeric["seed"].value = seed
        assert session.wait_idle(60) and session.history[-1].params.seed == seed
        shown = session.history[-1].output_row
        assert shown is not None and f"output: nc {shown['nc']:.3f}, dac {shown['dac']:.3f}" in \
            session.status.metrics.content
    token = session.loaded_token
    rec = recordings.read(token)
    by_replan: dict[int, float] = {}
    for batch in rec.batches[paths.trajectory_metric("output", "pdms")]:
        for replan, value in zip(batch.column(paths.TIMELINE_REPLAN).to_pylist(),
                                 batch.column("Scalars:scalars").to_pylist(), strict=True):
            assert replan not in by_replan
            by_replan[replan] = value[0]
    assert sorted(by_replan) == [r.index for r in session.history]  # one value per re-plan, at its index
    for record in session.history:
        assert by_replan[record.index] == pytest.approx(record.output_row["pdms"])
    assert rec.column(paths.trajectory_metric("human", "dac"), "Scalars:scalars")
    assert rec.last(paths.METRICS_WHY_FAILED, "TextDocument:text")[0].startswith("Why (output = ")


def test_snapshot_streams_use_the_batch_scene_time_convention(session: InteractiveSession, dataset: NavsimDataset,
                                                              planner: GoalFlowPlanner, recordings: MemoryRecordings,
                                                              tmp_path: Path) -> None:
    """Interactive and batch `scene` log the current frame's sensors and the model's outputs at the same `frame` /
    `timestamp` (`streams.scene_time`: the scene's first frame, so they show on open); interactive adds
    replan 0 (snapshot) or the re-plan index (plans)."""
    from goalflow_viz.model_source import LoadedPlanner
    from goalflow_viz.planned_scene import LoadedScene, plan_scene
    from goalflow_viz.recording.batch import batch_replan
    from goalflow_viz.recording.log_replan import log_replan

    token = session.loaded_token
    interactive = recordings.read(token)
    batch_rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="batch-time", send_properties=False)
    stream = batch_rec.binary_stream()
    batch_session = LoadedScene(dataset.load_scene(token), LoadedPlanner.in_process(planner), "test")
    log_replan(batch_rec, batch_replan(plan_scene(batch_session, TEST_DEFAULTS, with_metrics=False)))
    batch = Recording(stream.read(flush=True) or b"", tmp_path)

    def times(rec: Recording, entity: str) -> set[tuple[int, object]]:
        return {(f, t) for b in rec.batches[entity] if paths.TIMELINE_FRAME in b.schema.names
                for f, t in zip(b.column(paths.TIMELINE_FRAME).to_pylist(),
                                b.column(paths.TIMELINE_TIMESTAMP).to_pylist(), strict=True)}

    first = times(batch, paths.LIDAR)
    assert len(first) == 1 and next(iter(first))[0] == 0 != batch_session.scene.current_index
    for entity in (paths.camera("CAM_F0"), paths.LIDAR, paths.LIDAR_HISTOGRAM, paths.BEV_SEMANTIC, paths.BEV_FEATURE,
                   paths.score_map("final"), paths.PLAN_SAMPLES, paths.PLAN_OUTPUT, paths.GOAL_SELECTED):
        assert times(batch, entity) == first, entity
        assert times(interactive, entity) == first, entity


# -- the page as a user meets it: goal source, scene change, pin (A/B), Log view, legend -------------------------


def test_typing_a_goal_in_the_browser_switches_the_source_and_plans_once(session: InteractiveSession) -> None:
    assert session.plan_controls.goal_source.value == "predicted"
    before = len(session.history)
    with probe(_url(session)) as client:
        client.set_value("goal override", (18.0, 1.0))
        _wait_for_replans(session, before + 1)
        assert client.receive_until(lambda s: s.value_of("goal source") == "override", 10)
    new = session.history[before:]
    assert len(new) == 1 and new[0].reason == "goal_override"
    assert new[0].params.goal_source is GoalSource.OVERRIDE and new[0].params.goal_override_xy == (18.0, 1.0)
    assert new[0].result.reused_flows == ("shadow_flow",)  # the goal changed: the conditioned flow ran
    assert new[0].result.goal_xy == pytest.approx([18.0, 1.0])


def test_a_scene_change_resets_the_goal_override_keeps_the_parameters_and_says_so(
        session: InteractiveSession) -> None:
    controls = session.plan_controls
    controls.numeric["sigma"].value = 0.3
    controls.goal_xy.value = (44.8, 15.3)  # an ego-frame goal of this scene
    assert session.wait_idle(60) and session.history[-1].params.goal_source is GoalSource.OVERRIDE
    before = len(session.history)
    session.navigator.next_button.value = True
    assert session.wait_idle(60)
    assert len(session.history) == before + 1 and session.history[-1].reason == "scene"
    params = session.history[-1].params
    assert session.history[-1].token == session.navigator.tokens[1]
    assert params.goal_source is TEST_DEFAULTS.goal_source and params.goal_override_xy == (0.0, 0.0)
    assert params.sigma == 0.3 and params.samples == TEST_DEFAULTS.samples  # the plan parameters are kept
    with probe(_url(session)) as client:
        client.drain(0.3)
        notes = [m for m in client.state.markdown() if m.startswith("**note:**")]
    assert notes and "goal override reset" in notes[-1] and "plan parameters kept" in notes[-1]


def test_the_pinned_plan_stays_beside_later_replans_until_unpin(session: InteractiveSession,
                                                                recordings: MemoryRecordings,
                                                                tmp_path: Path) -> None:
    from goalflow_viz import palette
    from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses

    token = session.loaded_token
    pinned = session.history[-1]
    with probe(_url(session)) as client:
        client.click_button("Pin as reference")  # runs on Viser's pool, then as a task on the worker
        deadline = time.monotonic() + 30
        while session.pinned is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert session.wait_idle(60) and session.pinned.result is pinned.result
        for sigma in (0.25, 0.35):
            client.set_value("noise sigma", sigma)
            deadline = time.monotonic() + 30
            while session.history[-1].params.sigma != sigma and time.monotonic() < deadline:
                time.sleep(0.02)
            assert session.wait_idle(60)
        current = session.history[-1]
        assert current.index == pinned.index + 2 and session.pinned.result is pinned.result  # re-plans keep it
        assert client.receive_until(lambda s: any(f"current #{current.index}" in m for m in s.markdown()), 10)
        table = next(m for m in client.state.markdown() if "Δ PDMS" in m)
        assert f"{current.output_row['pdms'] - pinned.output_row['pdms']:+.3f}" in table
        assert "sigma 0.1 → 0.35" in table and f"pinned #{pinned.index}" in table
        assert paths.preview_node("reference") in client.state.scene_nodes()
    session.pin.unpin_button.value = True
    assert session.wait_idle(60) and session.pinned is None
    assert "Δ PDMS" not in session.pin.table.content and session.pin.unpin_button.disabled
    session.plan_controls.numeric["sigma"].value = 0.2  # unpinned: a re-plan draws no reference
    assert session.wait_idle(60) and "Δ PDMS" not in session.pin.table.content
    rec = recordings.read(token)  # one read: a binary stream read twice does not concatenate into one file
    rrd = tmp_path / "pinned.rrd"
    rrd.write_bytes(recordings.data[token])
    records = read_recorded_poses(rrd)
    for index in (pinned.index, pinned.index + 1):  # the pinned re-plan and the next one show the pin
        shown = latest_poses(records, paths.PLAN_REFERENCE_OUTPUT, replan=index)
        assert shown is not None, (index, [(r.time.get("replan"), r.cleared) for r in records
                                           if r.entity == paths.PLAN_REFERENCE_OUTPUT])
        np.testing.assert_allclose(shown.poses[0], pinned.result.output, atol=1e-6)
    assert not np.allclose(latest_poses(records, paths.PLAN_OUTPUT, replan=pinned.index + 1).poses[0],
                           pinned.result.output)
    assert rec.last(paths.PLAN_REFERENCE_OUTPUT, "LineStrips3D:colors") == [
        int.from_bytes(bytes((*palette.REFERENCE.colour, 255)), "big")]
    # Unpin cleared it at the newest re-plan (the one the view follows), and later re-plans draw none
    assert _latest_row_is_a_clear(rec, paths.PLAN_REFERENCE_OUTPUT, current.index)
    assert _latest_row_is_a_clear(rec, paths.PLAN_REFERENCE_OUTPUT, current.index + 1)
    assert not _latest_row_is_a_clear(rec, paths.PLAN_REFERENCE_OUTPUT, current.index - 1)


def _latest_row_is_a_clear(rec: Recording, entity: str, replan: int) -> bool:
    """Whether Rerun's latest-at at `replan` on `entity` is a Clear (ties broken by RowId, as the viewer does)."""
    rows = []
    for batch in rec.batches[entity]:
        cleared = "Clear:is_recursive" in batch.schema.names
        for row_id, index in zip(batch.column("rerun.controls.RowId").to_pylist(),
                                 batch.column(paths.TIMELINE_REPLAN).to_pylist(), strict=True):
            if index is not None and index <= replan:
                rows.append((index, bytes(row_id), cleared))
    assert rows, f"nothing logged at {entity} up to replan {replan}"
    return max(rows)[2]


def test_a_scene_change_clears_the_pin_and_the_page_says_so(session: InteractiveSession) -> None:
    session.pin.pin_button.value = True
    assert session.wait_idle(60) and session.pinned is not None
    assert "Δ PDMS" in session.pin.table.content
    session.navigator.next_button.value = True
    assert session.wait_idle(60)
    assert session.pinned is None and "cleared by the scene change" in session.pin.table.content
    assert "pinned reference is cleared" in session.messages.last_message


def test_the_log_view_lists_camera_warnings_and_each_replan_decision(tmp_path: Path) -> None:
    source = DictSource(tmp_path / "scenes")
    token = source.tokens()[0]
    (tmp_path / "scenes" / token / "CAM_B0.jpg").write_bytes(b"")  # a camera the model does not need
    recordings = MemoryRecordings(tmp_path)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, source, TinyPlanner(), recordings, defaults=TEST_DEFAULTS).start()
    try:
        assert app.wait_idle(30)
        app.plan_controls.numeric["seed"].value = 4
        assert app.wait_idle(30)
        rec = recordings.read(token)
        lines = {}
        for batch in rec.batches[paths.LOG]:
            for replan, text in zip(batch.column(paths.TIMELINE_REPLAN).to_pylist(),
                                    batch.column("TextLog:text").to_pylist(), strict=True):
                lines.setdefault(replan, []).append(text[0] if isinstance(text, list) else text)
        assert any("camera CAM_B0 left out" in line for line in lines[0])  # with the scene, at replan 0
        for record in app.history:
            which = "shadow" if record.result.used_shadow else "chosen"
            assert lines[record.index] == [f"re-plan #{record.index}: output = {which}: "
                                           f"{record.result.output_reason}"]
    finally:
        app.close()
        server.stop()


def test_the_preview_has_a_legend_of_its_colours(session: InteractiveSession) -> None:
    from goalflow_viz.interactive import preview

    with probe(_url(session)) as client:
        client.drain(0.3)
        html = [m["props"]["content"] for m in client.state.messages if m.get("type") == "GuiHtmlMessage"]
    legend = next(h for h in html if "samples (all M)" in h)
    for role, _how in preview.LEGEND_ENTRIES:
        r, g, b = role.colour
        assert role.legend in legend and f"rgb({r},{g},{b})" in legend, role.name
    assert "goal vocabulary: final score" in legend
    assert any(preview.SLIDER_KEY_GUARD_FLAG in h for h in html)  # see test_slider_keys_browser.py
