"""The page's "metrics version" dropdown (issue 25): a switch re-scores the shown plan without re-planning, under
the chosen NAVSIM version (v2.2's EC from the frame 0.5 s earlier, planned with the same parameters), and the page
and the recording say which version made every score."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.previous_frame import previous_frame_of
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.model.types import PlanParams
from goalflow_viz.planned_scene import plan_trajectories
from goalflow_viz.recording import paths
from tests.viz import test_interactive
from tests.viz.test_interactive import MemoryRecordings
from tests.viz.viser_probe import probe

DEFAULTS = PlanParams(samples=8, steps=2)
planner = test_interactive.planner  # the demo planner fixture (random init, seed 0)


@pytest.fixture
def page(small_split, planner, tmp_path) -> Iterator[tuple[object, NavsimDataset, MemoryRecordings]]:
    from goalflow_viz.interactive.session import InteractiveSession

    data_root, split, maps_root = small_split
    dataset = NavsimDataset(data_root, split, maps_root, SceneFilter(frame_interval=1))
    token = next(t for t in dataset.tokens() if dataset.previous_token(t) is not None)
    recordings = MemoryRecordings(tmp_path)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, dataset, planner, recordings, initial_token=token, defaults=DEFAULTS,
                             split=dataset).start()
    assert app.wait_idle(60)
    yield app, dataset, recordings
    app.close()
    server.stop()


def _switch(app, client, version: str, count: int) -> None:
    client.set_value("metrics version", version)
    deadline = time.monotonic() + 60
    while len(app.history) < count and time.monotonic() < deadline:
        time.sleep(0.02)
    assert app.wait_idle(60) and len(app.history) == count


def test_switching_the_version_rescores_the_shown_plan_without_replanning(page) -> None:
    app, dataset, recordings = page
    first = app.history[-1]
    v11_pdms = first.output_row["pdms"]
    encodes = app.encode_count
    with probe(f"http://127.0.0.1:{app.server.get_port()}") as client:
        _switch(app, client, "v2.2", 2)
        last = app.last_replan
        assert last.result is first.result and last.index == first.index  # the same plan, not a re-plan
        assert app.encode_count == encodes and last.reason == "metrics version"
        assert last.scores.scores.version == "v2.2"
        # exactly what the core gives that plan under v2.2, EC against the previous frame's plan of these params
        scene = dataset.load_scene(app.loaded_token)
        context = build_scoring_context(scene, MetricsConfig(version="v2.2"))

        def plan_before(before):
            return plan_trajectories(app.planner.plan(app.planner.encode(before), last.params), before)

        previous = previous_frame_of(dataset, scene, plan_before)
        expected = score_plan(context, plan_trajectories(last.result, scene), previous_frame=previous)
        assert not np.isnan(expected.row("output")["ec"])
        assert last.output_row["epdms"] == expected.row("output")["epdms"]
        assert last.output_row["ec"] == expected.row("output")["ec"]
        assert client.receive_until(lambda s: any("NAVSIM v2.2 EPDMS" in m and "re-scored without re-planning"
                                                  in m for m in s.markdown()), 10)
        assert any(m.startswith("metrics (NAVSIM v2.2 EPDMS") for m in client.state.markdown())
        rec = recordings.read(app.loaded_token)
        assert rec.last(paths.trajectory_metric("output", "epdms"), "Scalars:scalars")[0] == pytest.approx(
            expected.row("output")["epdms"], abs=1e-12)
        _switch(app, client, "v1.1", 3)  # and back: the v1.1 numbers of the same plan again
        assert app.last_replan.output_row["pdms"] == v11_pdms and app.last_replan.result is first.result
        assert client.receive_until(lambda s: any(m.startswith("metrics (NAVSIM v1.1 PDMS")
                                                  for m in s.markdown()), 10)
