"""Progressive re-plans and scene-load progress in the interactive session: the demo checkpoint over the shared
small split, a real Viser server and in-memory Rerun recordings read back. Progressive plans are forced with the
session's `provisional_samples` (K fixed, so the test does not depend on how fast this host plans)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import PlanParams
from goalflow_viz.interactive.session import InteractiveSession, ReplanRequest
from goalflow_viz.model_source import ModelSpec, load_planner
from goalflow_viz.recording import paths
from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses
from tests.viz.test_interactive import MemoryRecordings

DEFAULTS = PlanParams(samples=16, steps=2)
PROVISIONAL = 4


@pytest.fixture(scope="module")
def planner() -> GoalFlowPlanner:
    return load_planner(ModelSpec()).planner


@pytest.fixture
def shown(small_split: tuple[Path, str, Path], planner: GoalFlowPlanner,
          tmp_path: Path) -> Iterator[tuple[InteractiveSession, MemoryRecordings, list, list]]:
    """A started session whose page updates are recorded: (session, recordings, plan stages shown as
    (index, sigma, provisional, stage label), loading lines)."""
    data_root, split, maps_root = small_split
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    recordings = MemoryRecordings(tmp_path)
    session = InteractiveSession(server, NavsimDataset(data_root, split, maps_root), planner, recordings,
                                 defaults=DEFAULTS, provisional_samples=PROVISIONAL)
    stages: list[tuple[int, float, bool, str]] = []
    loading: list[str] = []
    show_plan, show_loading = session.status.show_plan, session.status.show_loading

    def record_plan(index, result, latency, *threads):
        if not stages or stages[-1][:3] != (index, result.params.sigma, result.provisional):
            stages.append((index, result.params.sigma, result.provisional, result.stage_label))
        show_plan(index, result, latency, *threads)

    def record_loading(token, line):
        loading.append(line)
        show_loading(token, line)

    session.status.show_plan, session.status.show_loading = record_plan, record_loading
    session.start()
    assert session.wait_idle(120)
    yield session, recordings, stages, loading
    session.close()
    server.stop()


def test_a_slow_replan_shows_a_labelled_provisional_then_the_exact_final(shown, planner, tmp_path) -> None:
    session, recordings, stages, loading = shown
    # the page showed each encode stage while the first scene loaded
    encode_lines = [line for line in loading if line.startswith("encoding: ")]
    assert loading[0] == "reading the scene" and encode_lines[-1].startswith("encoding: done (5 stages)")
    assert any(line.startswith("encoding: navi perception (3/5)") for line in encode_lines)
    # provisional first, final second, both at re-plan #1
    assert stages == [(1, 0.1, True, f"provisional: {PROVISIONAL} of 16 samples"), (1, 0.1, False, "16 samples")]
    assert session.status.stage.content == "showing re-plan #1: final, 16 samples"
    assert len(session.history) == 1 and not session.history[0].result.provisional
    final = session.history[0].result
    plain = planner.plan(session.loaded_encoding, session.history[0].params)
    for field in ("samples", "chosen", "output", "selection_scores"):
        assert np.array_equal(getattr(final, field), getattr(plain, field)), field
    rec = recordings.read(session.loaded_token)
    assert rec.timeline_values(paths.TIMELINE_REPLAN) == {0, 1}  # the provisional has no index of its own
    decisions = rec.column(paths.PLAN_DECISION, "TextDocument:text")
    assert any(f"PROVISIONAL (provisional: {PROVISIONAL} of 16 samples)" in text[0] for text in decisions)
    assert "PROVISIONAL" not in decisions[-1][0]  # the latest row at #1, what scrubbing to #1 shows, is final
    summaries = rec.column(paths.SUMMARY, "TextDocument:text")  # the scene summary's metrics are the stage's too
    assert any(f"PROVISIONAL (provisional: {PROVISIONAL} of 16 samples)" in text[0] for text in summaries)
    assert "PROVISIONAL" not in summaries[-1][0]
    assert "stage: **16 samples**" in rec.last(paths.REPLAN_SUMMARY, "TextDocument:text")[0]
    rrd = tmp_path / "session.rrd"
    rrd.write_bytes(recordings.data[session.loaded_token])
    logged = latest_poses(read_recorded_poses(rrd), paths.PLAN_SAMPLES, replan=1)
    assert np.array_equal(logged.poses, plain.samples)  # the final logged samples are plan()'s


def test_a_newer_value_after_the_provisional_drops_the_full_plan(shown) -> None:
    session, _, stages, _ = shown
    token = session.loaded_token
    newer = ReplanRequest(token, dataclasses.replace(DEFAULTS, sigma=0.3), "newer", time.perf_counter())
    show_plan = session.status.show_plan

    def drag_on(index, result, latency, *threads):  # the slider moves on while sigma 0.2's provisional is on the page
        show_plan(index, result, latency, *threads)
        if result.provisional and result.params.sigma == 0.2 and "total" in latency:
            session.worker.submit(newer)

    session.status.show_plan = drag_on
    session.worker.submit(ReplanRequest(token, dataclasses.replace(DEFAULTS, sigma=0.2), "drag",
                                        time.perf_counter()))
    assert session.wait_idle(120)
    assert [s[:3] for s in stages[2:]] == [(2, 0.2, True), (3, 0.3, True), (3, 0.3, False)]
    assert [record.params.sigma for record in session.history] == [0.1, 0.3]  # no full plan of sigma 0.2
    assert session.status.stage.content == "showing re-plan #3: final, 16 samples"
