"""The page's "What if" folder (issue 26) end to end: a real Viser server, the real demo planner (random init) on a
one-log demo-world split (whose edited frames the world re-renders), the real worker, and Rerun recordings read
back with RrdReader. Browser-side events (a click on an agent's outline, the drag handle, buttons) go through
Viser's websocket protocol (`tests.viz.viser_probe`); settings are also written as a widget write would be."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import DrivingCommand
from goalflow_core.edits.types import (
    MoveAgent,
    RemoveAgent,
    SceneEdits,
    SetCommand,
    SetEgoSpeed,
    SetLight,
    parse_edit,
)
from goalflow_core.model.types import GoalSource, PlanParams
from goalflow_core.world.generate import generate_dataset
from goalflow_viz.interactive.session import InteractiveSession
from goalflow_viz.interactive.whatif import AGENT_HANDLE, agent_rows, logged_light_states, wrap_degrees
from goalflow_viz.recording import paths
from goalflow_viz.replan import Replan
from tests.viz import test_interactive
from tests.viz.scene_fixture import Recording
from tests.viz.test_interactive import MemoryRecordings
from tests.viz.viser_probe import probe
from tests.world.conftest import small_config

DEFAULTS = PlanParams(samples=8, steps=2)
WAIT_S = 180.0
planner = test_interactive.planner  # the demo planner fixture (random init, seed 0)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> NavsimDataset:
    """One demo-world log (one scene): the world recovers it, so an edit re-renders its cameras and LiDAR."""
    root = tmp_path_factory.mktemp("whatif_world")
    generate_dataset(root, small_config())
    return NavsimDataset(root, "demo", maps_root=root / "maps", use_index_cache=False)


@pytest.fixture(scope="module")
def page(world: NavsimDataset, planner, tmp_path_factory: pytest.TempPathFactory
         ) -> Iterator[tuple[InteractiveSession, MemoryRecordings, Replan]]:
    """The page on the world's scene, and its first plan (the logged scene's, the what-if's original)."""
    recordings = MemoryRecordings(tmp_path_factory.mktemp("whatif_rrd"))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, world, planner, recordings, defaults=DEFAULTS, split=world).start()
    assert app.wait_idle(WAIT_S) and app.last_replan is not None
    yield app, recordings, app.last_replan
    app.close()
    server.stop()


@pytest.fixture
def app(page: tuple[InteractiveSession, MemoryRecordings, Replan]) -> InteractiveSession:
    """The shared page back on the logged scene with no reference (each test starts there)."""
    session = page[0]
    session.whatif.reset()
    session.pin.unpin_button.value = True
    session.whatif.pick(None)
    assert session.wait_idle(WAIT_S) and not session.last_replan.planned.loaded.edits
    session.messages.clear()
    return session


def _url(app: InteractiveSession) -> str:
    return f"http://127.0.0.1:{app.server.get_port()}"


def _wait_for_replans(app: InteractiveSession, count: int) -> Replan:
    deadline = time.monotonic() + WAIT_S
    while len(app.history) < count and time.monotonic() < deadline:
        time.sleep(0.02)
    assert app.wait_idle(WAIT_S)
    assert len(app.history) == count, f"expected {count} re-plans, got {len(app.history)}"
    return app.last_replan


def _front_agent(app: InteractiveSession) -> tuple[str, np.ndarray]:
    """The agent nearest ahead of the ego in the logged current frame: (track, box)."""
    rows = [r for r in agent_rows(app.whatif._scene) if r.box[0] > 0]
    row = min(rows, key=lambda r: float(np.hypot(r.box[0], r.box[1])))
    return row.track, row.box


def _replan_on(app: InteractiveSession, edits: SceneEdits, params: PlanParams) -> np.ndarray:
    """The output the planner gives the logged scene with `edits`, planned outside the page."""
    base = app._shown.loaded
    return app.planner.plan(base.with_edits(edits).encoding, params).output


def test_a_clicked_agent_removed_replans_the_edited_scene_against_the_pinned_original(
        app: InteractiveSession) -> None:
    original = app.last_replan  # the logged scene's plan
    track, box = _front_agent(app)
    before = len(app.history)
    origin = np.array([0.0, 0.0, 40.0])
    direction = np.array([box[0], box[1], -40.0])
    with probe(_url(app)) as client:
        client.click_scene(origin, direction / np.linalg.norm(direction))  # on the agent's outline
        deadline = time.monotonic() + 30
        while app.whatif.selected != track and time.monotonic() < deadline:
            time.sleep(0.02)
        assert app.whatif.selected == track and app.wait_idle(WAIT_S)
        assert len(app.history) == before  # picking plans nothing, and the click did not move the goal
        assert app.plan_controls.goal_source.value == GoalSource.PREDICTED.value
        assert client.receive_until(lambda s: any(track in m and m.startswith("selected:") for m in s.markdown()))
        client.click_button("Remove agent")
        last = _wait_for_replans(app, before + 1)
        edits = SceneEdits((RemoveAgent(track),))
        assert last.reason == "what-if: remove" and last.planned.loaded.edits == edits
        assert track not in last.scene.current_frame.annotations.track_tokens
        assert last.planned.loaded.edited.cameras_edited  # the demo world re-rendered the frame
        # the first edit pinned the logged scene's plan: the comparison is original against what-if
        assert app.pinned.label == f"original #{original.index}" and app.pinned.result is original.result
        table = f"Δ PDMS (current #{last.index} − original #{original.index})"
        assert client.receive_until(lambda s: any(table in m and f"remove agent {track}" in m
                                                  for m in s.markdown()), 10), client.state.markdown()
        assert client.receive_until(lambda s: any("remove agent" in m and "re-rendered by the demo world" in m
                                                  for m in s.markdown()), 10)
        assert paths.preview_node("whatif_ghosts") in client.state.scene_nodes()  # the removed agent's ghost
    # the page planned the edited scene: the same output as the planner gives it outside the page
    np.testing.assert_array_equal(last.result.output, _replan_on(app, edits, last.params))
    assert not np.array_equal(last.result.samples, original.result.samples)
    assert app.whatif.selected is None and app.whatif.agent.value == "none"


def test_dragging_the_picked_agent_moves_it_with_one_edit(app: InteractiveSession) -> None:
    track, box = _front_agent(app)
    app.whatif.agent.value = track  # the agent list picks it as a click does
    assert app.whatif.selected == track and app.whatif.handle.visible
    assert tuple(app.whatif.handle.position[:2]) == pytest.approx(tuple(box[:2]))
    before = len(app.history)
    dyaw = round(wrap_degrees(math.degrees(0.0 - box[6])), 2)  # the probe's drag holds the handle at yaw 0
    with probe(_url(app)) as client:
        client.drag_transform(AGENT_HANDLE, (box[0] + 3.0, box[1] - 1.0, box[2]))
        first = _wait_for_replans(app, before + 1)
        assert first.planned.loaded.edits == SceneEdits((MoveAgent(track, 3.0, -1.0, dyaw),))
        client.drag_transform(AGENT_HANDLE, (box[0] + 5.0, box[1] - 1.0, box[2]))  # a drag replaces its move
        last = _wait_for_replans(app, before + 2)
    assert last.reason == "what-if: move" and last.planned.loaded.edits == SceneEdits((MoveAgent(track, 5.0, -1.0,
                                                                                                 dyaw),))
    ann = last.scene.current_frame.annotations
    moved = np.asarray(ann.boxes_ego)[list(ann.track_tokens).index(track)]
    assert moved[:2] == pytest.approx([box[0] + 5.0, box[1] - 1.0], abs=1e-6)
    assert moved[6] == pytest.approx(0.0, abs=1e-6)
    assert f"move agent {track} by (5 m, -1 m" in app.pin.table.content


def test_each_setting_makes_its_edit_and_undoing_them_by_hand_is_the_logged_plan(app: InteractiveSession,
                                                                                page) -> None:
    original = page[2]
    scene = app.whatif._scene
    logged_speed = scene.current_frame.ego.speed
    connector, red = next(iter(logged_light_states(scene).items()))
    command = DrivingCommand.LEFT if scene.current_frame.ego.command != DrivingCommand.LEFT else DrivingCommand.RIGHT
    wanted = SceneEdits()
    steps = ((app.whatif.command, command.name.lower(), SetCommand(command), "command"),
             (app.whatif.speed, 8.0, SetEgoSpeed(8.0), "ego speed"),
             (app.whatif._lights[connector], not red, SetLight(connector, not red), f"light {connector}"))
    for handle, value, edit, reason in steps:
        before = len(app.history)
        handle.value = value
        last = _wait_for_replans(app, before + 1)
        wanted = wanted.plus(edit)
        assert last.reason == f"what-if: {reason}" and last.planned.loaded.edits == wanted
        assert edit.describe() in app.pin.table.content and "Δ PDMS" in app.pin.table.content
    frame = last.scene.current_frame
    assert frame.ego.command == command and frame.ego.speed == pytest.approx(8.0)
    assert dict(frame.traffic_lights)[connector] == (not red)
    np.testing.assert_array_equal(last.result.output, _replan_on(app, wanted, last.params))
    app.whatif.speed.value = 12.0  # a new value replaces the setting's edit
    last = _wait_for_replans(app, len(app.history) + 1)
    assert last.planned.loaded.edits == SceneEdits((SetCommand(command), SetEgoSpeed(12.0),
                                                    SetLight(connector, not red)))
    for handle, value in ((app.whatif._lights[connector], red), (app.whatif.speed, logged_speed),
                          (app.whatif.command, scene.current_frame.ego.command.name.lower())):
        handle.value = value  # each back at the logged value drops its edit
        _wait_for_replans(app, len(app.history) + 1)
    last = app.last_replan
    assert not last.planned.loaded.edits and last.planned.loaded is app._shown.loaded
    np.testing.assert_array_equal(last.result.output, original.result.output)


def test_the_edit_box_takes_the_edits_no_widget_makes(app: InteractiveSession) -> None:
    """shift, add and ego_start: typed as their `--edit` text, each re-plans the scene with that edit added."""
    if app.whatif.edits:  # start from the logged scene
        before = len(app.history)
        app.whatif.reset()
        _wait_for_replans(app, before + 1)
    track, _ = _front_agent(app)
    typed = (f"shift={track}:1", "add=9,-3.5,0,2", "ego_start=0.5,0.2,3")
    wanted = SceneEdits()
    for text in typed:
        before = len(app.history)
        app.whatif.edit_text.value = text
        last = _wait_for_replans(app, before + 1)
        wanted = wanted.plus(parse_edit(text))
        assert last.planned.loaded.edits == wanted
        assert parse_edit(text).describe() in app.pin.table.content
        assert app.whatif.edit_text.value == ""  # taken
    np.testing.assert_array_equal(last.result.output, _replan_on(app, wanted, last.params))
    frame = last.scene.current_frame
    assert parse_edit(typed[1]).track in frame.annotations.track_tokens
    before = len(app.history)
    app.whatif.reset()
    assert not _wait_for_replans(app, before + 1).planned.loaded.edits


def test_reset_edits_plans_the_logged_scene_again_bit_for_bit(app: InteractiveSession, page) -> None:
    original = page[2]
    track, _ = _front_agent(app)
    before = len(app.history)
    assert app.whatif.apply(RemoveAgent(track))
    _wait_for_replans(app, before + 1)  # (two quick requests would be one: the latest wins)
    app.whatif.command.value = "right" if app.whatif.command.value != "right" else "left"
    edited = _wait_for_replans(app, before + 2)
    assert len(edited.planned.loaded.edits) == 2
    with probe(_url(app)) as client:
        client.click_button("Reset edits")
        last = _wait_for_replans(app, before + 3)
        assert client.receive_until(lambda s: "scene: **as logged** (no edits)" in s.markdown(), 10)
    assert last.reason == "what-if: reset" and last.planned.loaded is app._shown.loaded
    for name in ("output", "samples", "chosen", "selection_scores"):
        np.testing.assert_array_equal(getattr(last.result, name), getattr(original.result, name))
    assert last.output_row == original.output_row
    assert app.pinned.label.startswith("original #") and "+0.000" in app.pin.table.content
    np.testing.assert_array_equal(app.pinned.result.output, original.result.output)
    assert track in last.scene.current_frame.annotations.track_tokens
    assert app.whatif.command.value == last.scene.current_frame.ego.command.name.lower()
    assert app.whatif.reset_button.disabled


def test_the_saved_state_keeps_the_edits_and_the_edited_plan(app: InteractiveSession, tmp_path: Path) -> None:
    track, _ = _front_agent(app)
    before = len(app.history)
    assert app.whatif.apply(RemoveAgent(track))
    _wait_for_replans(app, before + 1)
    app.whatif.speed.value = 6.5
    last = _wait_for_replans(app, before + 2)
    app.actions.save_button.value = True
    assert app.wait_idle(WAIT_S) and app.last_saved is not None
    rec = Recording(app.last_saved[1], tmp_path)
    found = [b for b in rec.batches.get("/__properties/whatif", []) if "edits" in b.schema.names]
    assert found, f"no what-if property in the snapshot: {sorted(e for e in rec.entity_paths if 'prop' in e)}"
    texts = found[-1].column("edits").to_pylist()[0]
    assert texts == ["remove=" + track, "ego_speed=6.5"]
    assert SceneEdits.parse(texts) == last.planned.loaded.edits
    strip = np.asarray(rec.last(paths.PLAN_OUTPUT, "LineStrips3D:strips")[0])
    np.testing.assert_allclose(strip[:, :2], last.result.output[:, :2], atol=1e-5)  # the edited plan's output


def test_bad_values_give_one_line_and_plan_nothing_new(app: InteractiveSession) -> None:
    whatif = app.whatif
    before = len(app.history)
    whatif.speed.value = 100.0
    last = _wait_for_replans(app, before + 1)
    assert app.messages.last_message == "ego speed: 100 m/s is outside [0, 30]; clamped to 30"
    assert last.planned.loaded.edits == SceneEdits((SetEgoSpeed(30.0),)) and whatif.speed.value == 30.0
    refusals = (
        (whatif.command, "backwards", "driving command: 'backwards' is not one of left, straight, right; refused"),
        (whatif.edit_text, "remove=ffffffffffffffff", "what if: --edit remove=ffffffffffffffff: scene "),
        (whatif.edit_text, "move=oops", "what if: --edit move=oops: expected TRACK:VALUES"),
        (whatif.edit_text, "fly=away", "what if: --edit 'fly=away': unknown edit 'fly'"),
        (whatif.agent, "nobody", "what if: no agent 'nobody' in the current frame"),
    )
    for handle, value, line in refusals:
        handle.value = value
        assert app.wait_idle(WAIT_S)
        message = app.messages.last_message
        assert message.startswith(line) and "\n" not in message, message
    assert len(app.history) == before + 1 and whatif.edits == SceneEdits((SetEgoSpeed(30.0),))
    assert whatif.command.value == app.last_replan.scene.current_frame.ego.command.name.lower()
    assert whatif.agent.value == "none" and app.worker.stats.failed == 0


def _rows_by_replan(rec: Recording, entity: str, column: str) -> dict[int, object]:
    """replan index -> the last value of `column` logged on `entity` at it."""
    out: dict[int, object] = {}
    for batch in rec.batches[entity]:
        if column not in batch.schema.names or paths.TIMELINE_REPLAN not in batch.schema.names:
            continue
        for index, value in zip(batch.column(paths.TIMELINE_REPLAN).to_pylist(), batch.column(column).to_pylist(),
                                strict=True):
            if index is not None and value is not None:
                out[index] = value
    return out


def _whatif_edits(rec: Recording) -> list[list[str]]:
    """The `--edit` texts of every `whatif` recording property row, in the order they were sent."""
    out = []
    for batch in rec.batches.get("/__properties/whatif", []):
        for row in batch.to_pylist():
            edits = next((v for k, v in row.items() if k.endswith("edits")), None)
            if edits is not None:
                out.append(list(edits))
    return out


def test_the_recording_shows_each_replans_own_scene(app: InteractiveSession, page) -> None:
    recordings = page[1]
    track, _ = _front_agent(app)
    before = len(app.history)
    assert app.whatif.apply(RemoveAgent(track))
    edited = _wait_for_replans(app, before + 1)
    app.whatif.reset()
    reset = _wait_for_replans(app, before + 2)
    rec = recordings.read(app.loaded_token)
    # the live recording's `whatif` property states each version in turn: the edit, then the logged scene
    assert _whatif_edits(rec)[-2:] == [[f"remove={track}"], []]
    clouds = _rows_by_replan(rec, paths.LIDAR, "Points3D:positions")
    # the edited re-plan brings its own (re-rendered) sensors at its index; the reset one the logged ones again
    assert {0, edited.index, reset.index} <= set(clouds)
    np.testing.assert_array_equal(np.asarray(clouds[edited.index], np.float32),
                                  edited.planned.loaded.sensors.lidar[:, :3])
    assert clouds[edited.index] != clouds[0] and clouds[reset.index] == clouds[0]
    changed = []
    for name, jpeg in edited.planned.loaded.sensors.jpegs.items():
        images = _rows_by_replan(rec, paths.camera(name), "EncodedImage:blob")
        assert bytes(images[edited.index][0]) == jpeg and images[reset.index] == images[0], name
        changed += [name] if images[edited.index] != images[0] else []
    assert changed, "no camera shows the edited frame"  # the removed pedestrian is in some camera's view
    # the agent boxes on the `replan` timeline: each version's current frame, last of its rows
    boxes = _rows_by_replan(rec, paths.AGENT_BOXES, "Boxes3D:centers")
    logged = len(reset.scene.current_frame.annotations.track_tokens)
    assert len(boxes[0]) == len(boxes[reset.index]) == logged and len(boxes[edited.index]) == logged - 1
    ghosts = _rows_by_replan(rec, paths.WHATIF_REMOVED, "Boxes3D:labels")
    assert ghosts[edited.index] == [f"removed {track}"]
    lines = _rows_by_replan(rec, paths.LOG, "TextLog:text")
    log_at: dict[int, list[str]] = {}
    for batch in rec.batches[paths.LOG]:
        for index, text in zip(batch.column(paths.TIMELINE_REPLAN).to_pylist(),
                               batch.column("TextLog:text").to_pylist(), strict=True):
            log_at.setdefault(index, []).append(text[0] if isinstance(text, list) else text)
    assert lines and any(f"remove agent {track}" in line for line in log_at[edited.index])
    assert not any("what-if edit" in line for line in log_at.get(reset.index, []))


def test_what_does_the_plan_depend_on_ranks_edits_of_the_shown_plan(app: InteractiveSession,
                                                                    tmp_path: Path) -> None:
    shown = app.last_replan
    before = len(app.history)
    with probe(_url(app)) as client:
        client.click_button("What does the plan depend on?")  # a task on the worker: it plans every candidate
        deadline = time.monotonic() + WAIT_S
        while app.last_replan.sensitivity is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert app.wait_idle(WAIT_S)
        report = app.last_replan.sensitivity
        assert report is not None and report.outcomes and len(app.history) == before  # no re-plan of its own
        assert app.last_replan.result is shown.result and app.last_replan.reason == "sensitivity"
        np.testing.assert_array_equal(report.baseline.output, shown.result.output)  # of the plan shown
        heading = "## What the plan depends on"
        assert client.receive_until(lambda s: any(m.startswith(heading) for m in s.markdown()), 10)
        table = next(m for m in client.state.markdown() if m.startswith(heading))
    assert table == report.markdown()
    assert report.outcomes[0].candidate.target in table  # the ranked rows name what each edit changes
    app.actions.save_button.value = True  # (the live recording is read once per module: see test_interactive)
    assert app.wait_idle(WAIT_S)
    summary = Recording(app.last_saved[1], tmp_path).last(paths.SUMMARY, "TextDocument:text")[0]
    assert heading in summary  # the saved state's summary carries the table too


def test_on_a_logged_split_the_page_says_cameras_not_edited_and_a_scene_change_drops_the_edits(
        small_split: tuple[Path, str, Path], planner, tmp_path: Path) -> None:
    """A real-format split the demo world did not write: LiDAR edited, the cameras the logged ones (the page says
    so); the edits belong to their scene, so the next scene starts without them."""
    data_root, split, maps_root = small_split
    dataset = NavsimDataset(data_root, split, maps_root)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, dataset, planner, MemoryRecordings(tmp_path), defaults=DEFAULTS,
                             split=dataset).start()
    try:
        assert app.wait_idle(WAIT_S)
        track, _ = _front_agent(app)
        assert app.whatif.apply(RemoveAgent(track))
        last = _wait_for_replans(app, 2)
        assert not last.planned.loaded.edited.cameras_edited
        assert "**cameras not edited**" in app.whatif.summary.content
        assert f"sensors: {last.planned.loaded.edited.sensor_note}" in app.whatif.summary.content
        app.navigator.next_button.value = True
        last = _wait_for_replans(app, 3)
        assert last.token == dataset.tokens()[1] and not last.planned.loaded.edits
        assert app.whatif.edits == SceneEdits() and app.whatif.summary.content == "scene: **as logged** (no edits)"
        assert "1 what-if edit dropped (they belong to the previous scene)" in app.messages.last_message
        assert app.pinned is None  # the original pinned by the edit went with its scene
    finally:
        app.close()
        server.stop()
