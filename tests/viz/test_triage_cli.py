"""`goalflow-viz triage` on a small real-format split (4 scenes of 2 logs, one with an undecodable camera): the
report, the histogram and the worst recordings (read back, the failure named), a resumed rerun, an interrupted run
that leaves no half-written file, and `serve --triage` opening on the worst scene with its cause and filters (and,
for an A/B triage, plan B pinned beside A on each scene)."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.triage import FailureCause, load_triage, worst_recording_path
from goalflow_core.triage.store import PARTS_FOLDER
from goalflow_viz.interactive.session import InteractiveSession
from goalflow_viz.interactive.triage_walk import TriageRun, TriageWalk, filtered_tokens, plan_b_of
from goalflow_viz.model_source import ModelSpec, load_planner
from goalflow_viz.recording import paths
from tests.triage.fixtures import build_triage_split
from tests.viz.scene_fixture import Recording, run_cli

FAST = ("--samples", "8", "--steps", "1")
HANG_GUARD_S = 240  # a hang fails the test instead of stalling the suite; not a timing assertion


def _flags(data) -> list[str]:
    return ["--data-root", str(data.data_root), "--maps-root", str(data.maps_root), "--split", data.split]


@pytest.fixture(scope="module")
def split_with_a_bad_scene(tmp_path_factory):
    data = build_triage_split(tmp_path_factory.mktemp("triage_cli_split"))
    dataset = data.open()
    tokens = dataset.tokens()
    bad = tokens[1]
    dataset.load_scene(bad).current_frame.cameras["CAM_F0"].image_path.write_bytes(b"\xff\xd8 not a JPEG")
    return data, tokens, bad


@pytest.fixture(scope="module")
def triaged(split_with_a_bad_scene, tmp_path_factory):
    """One `goalflow-viz triage` subprocess run: (split, tokens, bad token, out folder, completed process)."""
    data, tokens, bad = split_with_a_bad_scene
    out = tmp_path_factory.mktemp("triage_cli") / "out"
    done = subprocess.run([sys.executable, "-m", "goalflow_viz", "triage", *_flags(data), *FAST, "--worst", "1",
                           "--out", str(out)], capture_output=True, text=True, timeout=HANG_GUARD_S)
    return data, tokens, bad, out, done


def test_triage_writes_the_report_histogram_and_worst_recordings_and_skips_the_bad_scene(triaged):
    data, tokens, bad, out, done = triaged
    assert done.returncode == 1, done.stderr  # the triage finished, one scene failed
    assert "Traceback" not in done.stderr
    assert f"skipped {bad}: CorruptLogError" in done.stderr
    results = load_triage(out)
    assert sorted(r.token for r in results.records) == sorted(t for t in tokens if t != bad)
    assert [f.token for f in results.failed] == [bad]
    pdms = [r.plan.pdms for r in results.records]
    assert pdms == sorted(pdms)  # worst first

    histogram = cv2.imread(str(out / "pdms_histogram.png"))
    assert histogram is not None and histogram.shape == (400, 720, 3)
    report = (out / "triage.md").read_text()
    assert "![PDMS histogram](pdms_histogram.png)" in report and f"`{bad}`" in report  # listed as failed

    failing = [r for r in results.records if r.cause is not FailureCause.NONE]
    assert failing, "the demo checkpoint at 8 samples and 1 step fails somewhere on this split"
    worst_of = {}
    for record in failing:  # --worst 1: the first (worst) scene of each cause
        worst_of.setdefault(record.cause, record)
    recorded = sorted(p.relative_to(out).as_posix() for p in (out / "worst").glob("*/*.rrd"))
    assert recorded == sorted(worst_recording_path(out, c, r.token).relative_to(out).as_posix()
                              for c, r in worst_of.items())
    for cause, record in worst_of.items():
        link = worst_recording_path(out, cause, record.token).relative_to(out).as_posix()
        assert f"[rrd]({link})" in report
        rec = Recording(out / link)
        assert rec.properties()["token"] == record.token
        triage_props = {name: rec.batches["/__properties/triage"][0].column(name).to_pylist()[0]
                        for name in ("cause", "why_failed")}
        assert triage_props["cause"] in (cause.value, [cause.value])
        summary = rec.last(paths.SUMMARY, "TextDocument:text")
        summary = summary[0] if isinstance(summary, list) else summary
        assert summary.startswith(f"## Triage: {cause.label}") and record.plan.why_failed in summary
    assert not list(out.rglob("*.tmp")) and not list((out / PARTS_FOLDER).iterdir())


def test_a_rerun_over_the_same_out_resumes(triaged, tmp_path, monkeypatch, capsys):
    data, tokens, bad, first_out, _ = triaged
    out = tmp_path / "out"
    shutil.copytree(first_out, out)
    before = load_triage(out)
    code, stdout, stderr = run_cli(monkeypatch, capsys, "triage", *_flags(data), *FAST, "--worst", "1", "--out",
                                   str(out))
    assert code == 1  # the bad scene is tried again, and fails again
    assert f"resumed: {len(tokens) - 1} scenes already scored in {out} were skipped" in stderr
    assert f"(0 scored now, {len(tokens) - 1} reused, 1 failed)" in stdout
    assert "kept from an earlier run" in stdout
    after = load_triage(out)
    assert after.fingerprint == before.fingerprint
    assert all(a.same_result(b) for a, b in zip(before.records, after.records, strict=True))


def test_an_interrupted_triage_leaves_no_half_file_and_the_rest_is_resumed(split_with_a_bad_scene, tmp_path,
                                                                          monkeypatch, capsys):
    data, tokens, bad, = split_with_a_bad_scene
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "goalflow_viz", "triage", *_flags(data), *FAST,
                             "--no-record-worst", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + HANG_GUARD_S
        line = ""
        while "triaging" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()  # the progress bar's label comes after the first scene
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=HANG_GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert not list(out.rglob("*.tmp"))
    assert not (out / "triage.json").exists()  # written only when a run finishes
    rows = [json.loads(line) for part in (out / PARTS_FOLDER).glob("*.jsonl") for line in part.read_text().splitlines()]
    assert 1 <= len(rows) < len(tokens)  # whole rows of the scenes finished before Ctrl-C

    code, stdout, _ = run_cli(monkeypatch, capsys, "triage", *_flags(data), *FAST, "--no-record-worst", "--out",
                              str(out))
    assert code == 1
    scored_before = sum(row["kind"] == "scene" for row in rows)
    assert f"{scored_before} reused" in stdout
    assert len(load_triage(out).records) == len(tokens) - 1


def test_serve_triage_opens_on_the_worst_scene_with_its_cause_and_filters(triaged, tmp_path):
    data, _, _, out, _ = triaged
    results = load_triage(out)
    run = TriageRun.of(results)
    assert (run.data_root, run.split, run.checkpoint) == (str(data.data_root), data.split, "demo")
    dataset = NavsimDataset(data.data_root, data.split, data.maps_root)
    walk = TriageWalk(results)
    model = load_planner(ModelSpec(run.checkpoint))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    made: dict[str, object] = {}

    def recording_for(token: str):
        import rerun as rr

        made[token] = rr.RecordingStream(paths.APPLICATION_ID, recording_id=f"triage-{token}", send_properties=False)
        made[token].binary_stream()  # keep it in memory
        return made[token]

    session = InteractiveSession(server, walk.source(dataset), model, recording_for,
                                 initial_token=walk.first_token(dataset),
                                 initial_params=model.planner.with_defaults(**run.plan_changes))
    try:
        panel = walk.add_to_page(session)
        session.start()
        assert session.wait_idle(120)
        worst = results.records[0]
        assert session.loaded_token == worst.token
        assert session.navigator.tokens == [r.token for r in results.records]  # only the triaged scenes, ranked
        assert f"cause **{worst.cause.label}**" in panel.line.content and "rank **1 of" in panel.line.content

        last = results.records[-1]
        panel.cause.value = last.cause.value  # a filter moves to the worst scene it keeps
        kept = filtered_tokens(results, last.cause.value, "all", set(dataset.tokens()))
        assert session.navigator.tokens == kept and session.navigator.token == kept[0]
        assert session.wait_idle(120) and session.loaded_token == kept[0]
        record = next(r for r in results.records if r.token == kept[0])
        assert f"cause **{record.cause.label}**" in panel.line.content
    finally:
        session.close()
        server.stop()


def test_serve_triage_of_an_ab_triage_pins_plan_b_beside_a_on_every_scene(split_with_a_bad_scene, tmp_path,
                                                                          monkeypatch, capsys):
    data, tokens, bad = split_with_a_bad_scene
    out = tmp_path / "ab"
    code, _, _ = run_cli(monkeypatch, capsys, "triage", *_flags(data), *FAST, "--limit", "3", "--compare-set",
                         "sigma=0.3", "--no-record-worst", "--out", str(out))
    assert code == 1  # the bad scene is among the first 3
    results = load_triage(out)
    assert results.has_compare and len(results.records) == 2
    run = TriageRun.of(results)
    plan_b = plan_b_of(run, ModelSpec(run.checkpoint))
    assert plan_b is not None and plan_b.model is None  # a parameter set: B plans with the page's planner
    assert plan_b.label == f"B ({results.run['label_b']})" and "sigma=0.3" in plan_b.label
    dataset = NavsimDataset(data.data_root, data.split, data.maps_root)
    walk = TriageWalk(results, plan_b)
    model = load_planner(ModelSpec(run.checkpoint))
    params_a = model.planner.with_defaults(**run.plan_changes)
    params_b = model.planner.with_defaults(**run.plan_changes, sigma=0.3)
    assert params_a.sigma != 0.3
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    streams: dict[str, object] = {}

    def recording_for(token: str):
        import rerun as rr

        rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=f"ab-{token}", send_properties=False)
        streams[token] = rec.binary_stream()
        return rec

    session = InteractiveSession(server, walk.source(dataset), model, recording_for,
                                 initial_token=walk.first_token(dataset), initial_params=params_a,
                                 reference_for_scene=walk.reference_for_scene)
    try:
        walk.add_to_page(session)
        session.start()
        assert session.wait_idle(120)
        first, second = (r.token for r in results.records)
        assert session.loaded_token == first and session.pinned.label == plan_b.label
        expected = model.planner.plan(session.loaded_encoding, params_b)  # B as the triage planned it
        np.testing.assert_allclose(session.pinned.result.output, expected.output, atol=1e-6)
        assert session.pinned.output_row["pdms"] == pytest.approx(results.records[0].compare.pdms, abs=1e-6)
        table = session.pin.table.content
        current = session.history[-1]
        assert current.params.sigma == params_a.sigma  # the page plans A; B is the reference
        assert f"| metric | {plan_b.label} | current #{current.index} |" in table
        assert f"Δ PDMS (current #{current.index} − {plan_b.label}): " \
               f"{current.output_row['pdms'] - session.pinned.output_row['pdms']:+.3f}" in table
        assert "sigma 0.3 →" in table
        _assert_reference_logged(streams[first].read(flush=True), tmp_path / "first", expected.output, plan_b.label,
                                 current.index)

        session.pin.unpin_button.value = True  # Unpin still works
        assert session.wait_idle(60) and session.pinned is None and "Δ PDMS" not in session.pin.table.content
        session.navigator.next_button.value = True  # the next scene brings its own B
        assert session.wait_idle(120) and session.loaded_token == second
        assert session.pinned is not None and session.pinned.token == second
        assert session.pinned.label == plan_b.label and plan_b.label in session.pin.table.content
        expected = model.planner.plan(session.loaded_encoding, params_b)
        np.testing.assert_allclose(session.pinned.result.output, expected.output, atol=1e-6)
        _assert_reference_logged(streams[second].read(flush=True), tmp_path / "second", expected.output,
                                 plan_b.label, session.history[-1].index)
    finally:
        session.close()
        server.stop()


def test_plan_b_of_a_compare_checkpoint_loads_it_once_and_plans_b_on_its_own_encoding(split_with_a_bad_scene,
                                                                                       tmp_path):
    from goalflow_core.errors import MissingFileError
    from goalflow_core.model.types import GoalSource
    from goalflow_viz.model_source import demo_checkpoint_path
    from goalflow_viz.planned_scene import LoadedScene

    data, tokens, _ = split_with_a_bad_scene
    other = tmp_path / "other.pt"
    shutil.copyfile(demo_checkpoint_path(), other)
    run = TriageRun(None, None, None, "demo", {}, str(other),
                    {"samples": 8, "steps": 1, "goal_source": "ground_truth"}, "other.pt (goal_source=ground_truth)")
    plan_b = plan_b_of(run, ModelSpec("demo"))
    model_a = load_planner(ModelSpec("demo"))
    assert plan_b is not None and plan_b.model is not None and plan_b.model.checkpoint == str(other)
    assert plan_b.model.planner is not model_a.planner
    scene = NavsimDataset(data.data_root, data.split, data.maps_root).load_scene(tokens[0])
    result, label = plan_b.plan(LoadedScene(scene, model_a))
    assert label == "B (other.pt (goal_source=ground_truth))"
    assert result.params.goal_source is GoalSource.GROUND_TRUTH and result.params.samples == 8
    b_planner = plan_b.model.planner
    expected = b_planner.plan(b_planner.encode(scene), b_planner.with_defaults(
        samples=8, steps=1, goal_source=GoalSource.GROUND_TRUTH))
    np.testing.assert_allclose(result.output, expected.output, atol=1e-6)
    with pytest.raises(MissingFileError, match="does not exist"):
        plan_b_of(TriageRun(None, None, None, "demo", {}, str(tmp_path / "gone.pt"), {}, None), ModelSpec("demo"))


def _assert_reference_logged(data: bytes, folder, output, label: str, replan: int) -> None:
    """The recording shows `output` at the reference entity, labelled `label`, at re-plan `replan`."""
    from goalflow_viz import palette
    from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses

    folder.mkdir()
    rrd = folder / "scene.rrd"
    rrd.write_bytes(data)
    shown = latest_poses(read_recorded_poses(rrd), paths.PLAN_REFERENCE_OUTPUT, replan=replan)
    assert shown is not None
    np.testing.assert_allclose(shown.poses[0], output, atol=1e-6)
    rec = Recording(rrd)
    assert rec.last(paths.PLAN_REFERENCE_OUTPUT, "LineStrips3D:labels")[0].startswith(f"{label}: output = ")
    assert rec.last(paths.PLAN_REFERENCE_OUTPUT, "LineStrips3D:colors") == [
        int.from_bytes(bytes((*palette.REFERENCE.colour, 255)), "big")]


def test_serve_triage_of_a_folder_without_a_triage_is_one_line(monkeypatch, capsys, tmp_path):
    code, _, err = run_cli(monkeypatch, capsys, "serve", "--triage", str(tmp_path))
    assert code != 0
    assert err.strip() == f"error: {tmp_path / 'triage.json'} does not exist; run `goalflow-viz triage --out " \
                          f"{tmp_path}` first"


def test_triage_compare_set_scores_plan_b_and_ranks_by_regression(split_with_a_bad_scene, tmp_path, monkeypatch,
                                                                  capsys):
    data, tokens, bad = split_with_a_bad_scene
    out = tmp_path / "ab"
    code, stdout, _ = run_cli(monkeypatch, capsys, "triage", *_flags(data), *FAST, "--limit", "1",
                              "--compare-set", "goal_source=ground_truth", "--no-record-worst", "--out", str(out))
    assert code == 0, stdout  # the first scene is a good one
    results = load_triage(out)
    assert results.has_compare and results.records[0].compare.goal_source == "ground_truth"
    assert results.records[0].plan.goal_source == "predicted"
    assert "## A/B: where B (demo (goal_source=ground_truth)) is worse than A (demo (samples=8, steps=1))" in \
        (out / "triage.md").read_text()
    code, _, err = run_cli(monkeypatch, capsys, "triage", *_flags(data), "--compare-set", "steps=1000", "--out",
                           str(out))
    assert code == 9 and err.strip().splitlines()[-1].startswith("error: --compare-set steps must be in [1, 100]")
