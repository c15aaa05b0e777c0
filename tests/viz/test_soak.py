"""Soak: 1000 rapid slider moves through a real websocket client, sent as the page sends them (one
`GuiUpdateMessage` per drag event), into the interactive session as `goalflow-viz serve` runs it: the demo
checkpoint, Viser in this process, and Rerun's own server process (`rerun --serve-web`) receiving every re-plan over
gRPC. Afterwards the session still answers (a further move produces a plan), this process has grown by at most
100 MB, and the Rerun server runs with an explicit buffer limit (`--server-memory-limit`, oldest data dropped
first) and has stayed inside it."""

from __future__ import annotations

import gc
import time
from pathlib import Path

import psutil
import pytest
from viser import _messages

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.model.types import PlanParams
from goalflow_viz.interactive.servers import ServeConfig, grpc_recording_factory, start_servers
from goalflow_viz.interactive.session import InteractiveSession
from goalflow_viz.interactive.threads import single_threaded_torch
from goalflow_viz.model_source import ModelSpec, load_planner
from goalflow_viz.rerun_server import SERVER_MEMORY_LIMIT
from tests.viz.viser_probe import probe

MOVES = 1000
MOVE_INTERVAL_S = 0.005  # ~200 events a second: faster than a browser's drag (one per frame), so plans overlap moves
RSS_GROWTH_LIMIT = 100 * 2**20
SOAK_PARAMS = PlanParams(samples=16, steps=2)  # small M and T: the soak is about the pipeline, not the model


def _mib(limit: str) -> float:
    number, unit = limit[:-3], limit[-3:]
    assert unit in ("MiB", "GiB"), limit
    return float(number) * (1024 if unit == "GiB" else 1)


def _wait(condition, timeout: float) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return False


def test_a_thousand_slider_moves_leave_the_session_answering_and_memory_bounded(
        small_split: tuple[Path, str, Path]) -> None:
    data_root, split, maps_root = small_split
    with single_threaded_torch():
        model = load_planner(ModelSpec())
    running = start_servers(ServeConfig(viser_port=0, grpc_port=0, web_port=0))
    assert running.rerun is not None and running.grpc_uri is not None
    rerun_process = psutil.Process(running.rerun.process.pid)
    command = rerun_process.cmdline()
    assert command[command.index("--server-memory-limit") + 1] == SERVER_MEMORY_LIMIT  # the buffer's bound
    app = InteractiveSession(running.viser_server, NavsimDataset(data_root, split, maps_root), model,
                             grpc_recording_factory(running.grpc_uri), defaults=SOAK_PARAMS).start()
    me = psutil.Process()
    try:
        assert app.wait_idle(120)
        url = f"http://127.0.0.1:{running.viser_server.get_port()}"
        with probe(url) as client:
            sigma = client.state.components()["noise sigma"]["uuid"]
            for value in (0.2, 0.3):  # warm-up: first-call allocations are not growth
                client.send(_messages.GuiUpdateMessage(sigma, {"value": value}))
                assert _wait(lambda v=value: app.history[-1].params.sigma == v, 60)
            assert app.wait_idle(60)
            gc.collect()
            rss_before, rerun_before = me.memory_info().rss, rerun_process.memory_info().rss
            stats_before = app.worker.stats
            started = time.monotonic()
            for move in range(MOVES):
                value = round(0.01 + (move % 49) * 0.01, 2)  # a drag sweeping back and forth over the slider
                client.send(_messages.GuiUpdateMessage(sigma, {"value": value}))
                time.sleep(MOVE_INTERVAL_S)
                if move % 100 == 99:  # read what the page gets, as a browser would, without keeping it
                    client.drain(0.01)
                    client.state.messages[:] = [m for m in client.state.messages  # keep the widgets only
                                                if m.get("type", "").startswith("Gui")
                                                and m.get("type") != "GuiUpdateMessage"]
            sent_s = time.monotonic() - started
            last_value = round(0.01 + ((MOVES - 1) % 49) * 0.01, 2)
            assert _wait(lambda: app.plan_controls.numeric["sigma"].value == last_value, 60)
            time.sleep(0.3)  # the last pool-thread callbacks submit
            assert app.wait_idle(120)
            stats = app.worker.stats
            handled = stats.handled - stats_before.handled
            assert app.history[-1].params.sigma == pytest.approx(last_value)
            assert stats.submitted - stats_before.submitted >= MOVES * 0.9  # the moves reached the worker ...
            # a re-plan (plan, scores, both pages) takes several move intervals even at this small M and T, so the
            # slot must have replaced most moves before the worker took them
            coalesced = stats.coalesced - stats_before.coalesced
            assert handled < MOVES / 2 and coalesced > MOVES / 3, \
                f"{handled} plans, {coalesced} coalesced for {MOVES} moves: the latest-wins slot did not coalesce"
            assert stats.failed == 0 and stats.handled + stats.coalesced == stats.submitted
            # ... and the session still answers: one more move makes one more plan, and the page shows it
            before = len(app.history)
            client.send(_messages.GuiUpdateMessage(sigma, {"value": 0.45}))
            assert _wait(lambda: app.history[-1].params.sigma == 0.45, 60)
            index = app.history[-1].index
            assert len(app.history) == before + 1
            assert client.receive_until(lambda s: any(f"re-plan #{index}:" in m for m in s.markdown()), 20)
        assert app.wait_idle(60)
        rec = app.recording(app.loaded_token)
        assert rec is not None
        rec.flush(timeout_sec=30.0)
        gc.collect()
        growth = me.memory_info().rss - rss_before
        rerun_growth = rerun_process.memory_info().rss - rerun_before
        print(f"\nsoak: {MOVES} moves sent in {sent_s:.2f} s -> {handled} plans; RSS +{growth / 2**20:.1f} MiB here, "
              f"+{rerun_growth / 2**20:.1f} MiB in the Rerun server (limit {SERVER_MEMORY_LIMIT})")
        assert growth <= RSS_GROWTH_LIMIT, f"RSS grew by {growth / 2**20:.1f} MiB over {MOVES} moves"
        assert rerun_growth <= _mib(SERVER_MEMORY_LIMIT) * 2**20
        assert rerun_process.is_running()
    finally:
        app.close()
        for token in app.navigator.tokens:
            if (made := app.recording(token)) is not None:
                made.disconnect()  # before the server goes, or the SDK reports a severed stream
        running.stop()
