"""`goalflow-viz scene`: a real split and a real (demo-config) planner, recorded to a file and read back; the
one-line errors for bad tokens, bad paths and busy ports; and the served web viewer."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from goalflow_core.data.types import CAMERA_NAMES
from goalflow_viz import cli, model_source
from goalflow_viz.cli.cmd_scene import ViewerMode, choose_mode, has_display, parse_goal
from goalflow_viz.recording import paths
from tests.viz.scene_fixture import Recording, run_cli

SAMPLES, STEPS = 16, 2



@pytest.fixture(scope="module")
def saved(small_split, tmp_path_factory):
    data_root, split, maps_root = small_split
    out = tmp_path_factory.mktemp("scene") / "scene.rrd"
    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setattr(sys, "argv", [
        "goalflow-viz", "scene", "--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split,
        "--samples", str(SAMPLES), "--steps", str(STEPS), "--sigma", "0.2", "--seed", "3", "--save", str(out),
    ])
    try:
        cli.main()
    except SystemExit as exc:
        assert not exc.code
    finally:
        monkeypatch.undo()
    return Recording(out), out


def test_save_writes_a_finished_file_atomically(saved):
    _, out = saved
    assert out.is_file() and out.stat().st_size > 0
    assert not list(out.parent.glob(".*.tmp"))  # the temp file was renamed away


def test_every_stream_is_recorded_with_the_right_shapes(saved, small_split):
    rec, _ = saved
    for name in CAMERA_NAMES:
        assert rec.last(paths.camera(name), "EncodedImage:blob")
        assert rec.last(paths.camera(name), "Pinhole:resolution")[0] == [160.0, 90.0]
    strips = rec.last(paths.PLAN_SAMPLES, "LineStrips3D:strips")
    assert np.array(strips).shape == (SAMPLES, 8, 3)
    for entity in (paths.PLAN_CHOSEN, paths.PLAN_SHADOW, paths.PLAN_OUTPUT):
        assert np.array(rec.last(entity, "LineStrips3D:strips")).shape == (1, 8, 3)
    vocabulary_size = model_source.random_demo_planner().config.goal.vocabulary_size
    for kind in paths.SCORE_MAPS:
        assert len(rec.last(paths.score_map(kind), "Points3D:positions")) == vocabulary_size
    assert rec.timeline_values(paths.TIMELINE_FRAME) == set(range(14))  # 4 history + 10 future frames
    assert rec.timeline_values(paths.TIMELINE_DENOISE_STEP) == set(range(STEPS + 1))
    assert len(rec.column(paths.AGENT_BOXES, "Boxes3D:centers")) == 14
    assert len(rec.last(paths.LIDAR, "Points3D:positions")) == 300
    for entity in (paths.MAP_DRIVABLE, paths.MAP_LANES, paths.MAP_CENTERLINES, paths.MAP_ROUTE, paths.BEV_FEATURE,
                   paths.BEV_PCA, paths.BEV_SEMANTIC, paths.LIDAR_HISTOGRAM, paths.GOAL_SELECTED,
                   paths.GOAL_GROUND_TRUTH, paths.SUMMARY, paths.PLAN_DECISION):
        assert entity in rec.entity_paths, entity


def test_samples_are_grouped_by_outcome_with_their_metrics(saved):
    rec, _ = saved
    groups = [paths.plan_outcome(o) for o in paths.OUTCOMES if rec.column(paths.plan_outcome(o), "LineStrips3D:strips")]
    assert groups  # the map exists, so every sample was scored; empty groups are cleared
    counts = [len(rec.last(g, "LineStrips3D:strips")) for g in groups]
    assert sum(counts) == SAMPLES
    indices = sorted(i for g in groups for i in rec.last(g, "sample_index"))
    assert indices == list(range(SAMPLES))
    for group in groups:
        pdms = rec.last(group, "pdms")
        assert len(pdms) == len(rec.last(group, "LineStrips3D:strips")) and all(0.0 <= p <= 1.0 for p in pdms)
        if group.endswith("/collision"):
            assert all(v < 1.0 for v in rec.last(group, "nc"))


def test_recording_is_self_describing(saved):
    rec, _ = saved
    props = rec.properties()
    assert props["sigma"] == pytest.approx(0.2) and props["steps"] == STEPS and props["samples"] == SAMPLES
    assert props["seed"] == 3 and props["goal_source"] == "predicted" and props["config"] == "demo"
    assert props["token"] in rec.recording_name()
    summary = rec.last(paths.SUMMARY, "TextDocument:text")[0]
    assert props["token"] in summary and "sigma 0.2, steps 2, samples 16, seed 3" in summary
    assert "| encode |" in summary and "| plan |" in summary and "PDMS" in summary
    if model_source.demo_checkpoint_path() is None:  # without the demo checkpoint, say loudly that it is random
        assert props["random_weights"] is True and "RANDOM WEIGHTS" in summary
        assert any("RANDOM WEIGHTS" in t[0] for t in rec.column(paths.LOG, "TextLog:text"))


def test_bad_token_is_one_line(monkeypatch, capsys, small_split, tmp_path):
    data_root, split, maps_root = small_split
    code, _, err = run_cli(monkeypatch, capsys, "scene", "0123456789abcdef", "--data-root", str(data_root),
                           "--split", split, "--save", str(tmp_path / "x.rrd"))
    assert code == 3
    assert err.strip().splitlines() == [err.strip()] and err.startswith("error: token 0123456789abcdef not found")
    assert not (tmp_path / "x.rrd").exists()


def test_bad_data_root_is_one_line(monkeypatch, capsys, tmp_path):
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(tmp_path / "missing"),
                           "--save", str(tmp_path / "x.rrd"))
    assert code == 2 and len(err.strip().splitlines()) == 1 and str(tmp_path / "missing") in err


def test_busy_port_is_one_line(monkeypatch, capsys, small_split):
    data_root, split, _ = small_split
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(data_root), "--serve",
                               "--grpc-port", str(port))
    assert code == 8
    assert err.strip() == f"error: port {port} (Rerun gRPC) is already in use; pass --grpc-port N or stop the " \
                          "process on it"


def test_connect_without_a_viewer_is_one_line(monkeypatch, capsys, small_split):
    data_root, split, _ = small_split
    port = _free_port()  # nothing listens there
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(data_root), "--split", split,
                           "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
    assert code == 9
    assert err.strip().startswith(f"error: no Rerun viewer listening at rerun+http://127.0.0.1:{port}/proxy")


def test_spawn_without_a_display_is_one_line_not_a_hang(monkeypatch, capsys, small_split):
    data_root, split, _ = small_split
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(data_root), "--split", split, "--spawn")
    assert code == 9 and err.startswith("error: --spawn needs a display") and len(err.strip().splitlines()) == 1


def test_viewer_mode_follows_rerun_conventions(tmp_path):
    assert choose_mode(tmp_path / "a.rrd", False, None, False, display=True) is ViewerMode.SAVE
    assert choose_mode(None, False, None, False, display=False) is ViewerMode.SERVE  # headless: never spawn
    assert choose_mode(tmp_path / "a.rrd", True, None, False, display=False) is ViewerMode.SERVE
    assert choose_mode(None, False, "rerun+http://h:1/proxy", False, display=False) is ViewerMode.CONNECT
    assert not has_display({}, "linux") and has_display({"DISPLAY": ":0"}, "linux") and has_display({}, "darwin")
    assert parse_goal("25,-3.5") == (25.0, -3.5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_prints_a_working_url_and_stops_on_ctrl_c(small_split, tmp_path):
    data_root, split, _ = small_split
    web, grpc = _free_port(), _free_port()
    out = tmp_path / "served.rrd"
    proc = subprocess.Popen(
        [sys.executable, "-m", "goalflow_viz", "scene", "--data-root", str(data_root), "--split", split,
         "--samples", "8", "--steps", "1", "--no-metrics", "--serve", "--web-port", str(web), "--grpc-port",
         str(grpc), "--save", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        url = None
        deadline = time.time() + 120
        for line in proc.stdout:
            if line.startswith("Rerun web viewer: "):
                url = line.split(": ", 1)[1].strip()
                break
            assert time.time() < deadline
        assert url is not None and url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp")
        page = urllib.request.urlopen(url, timeout=20).read()
        assert b"Rerun" in page
        for line in proc.stdout:  # the URL comes first, then the scene streams and the file is written
            if " logged in " in line:
                break
            assert time.time() < deadline
        assert out.is_file() and Recording(out).last(paths.PLAN_SAMPLES, "LineStrips3D:strips")
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err


def test_checkpoint_file_and_goal_override(monkeypatch, capsys, small_split, tmp_path):
    from goalflow_core.model.checkpoint import save_checkpoint

    planner = model_source.random_demo_planner(seed=1)
    ckpt = save_checkpoint(tmp_path / "mine.pt", planner.config, planner.traj_model, planner.vocabulary,
                           planner.navi_model)
    data_root, split, maps_root = small_split
    out = tmp_path / "override.rrd"
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(data_root), "--maps-root",
                           str(maps_root), "--split", split, "--checkpoint", str(ckpt), "--goal", "20,1.5",
                           "--samples", "4", "--steps", "1", "--no-metrics", "--no-denoise-steps", "--save", str(out))
    assert code == 0, err
    assert "RANDOM WEIGHTS" not in err  # trained or not, a checkpoint file is what the user asked for
    rec = Recording(out)
    props = rec.properties()
    assert props["checkpoint"] == str(ckpt) and props["random_weights"] is False
    assert props["goal_source"] == "override" and (props["goal_override_x"], props["goal_override_y"]) == (20, 1.5)
    np.testing.assert_allclose(np.array(rec.last(paths.GOAL_SELECTED, "Points3D:positions"))[0, :2], [20, 1.5])
    assert rec.last(paths.GOAL_SELECTED, "Points3D:labels") == ["goal (override)"]
    assert paths.PLAN_DENOISE not in rec.entity_paths


def test_missing_checkpoint_is_one_line(monkeypatch, capsys, small_split, tmp_path):
    data_root, split, _ = small_split
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(data_root), "--split", split,
                           "--checkpoint", str(tmp_path / "nope.pt"), "--save", str(tmp_path / "x.rrd"))
    assert code == 5 and err.strip() == f"error: checkpoint {tmp_path / 'nope.pt'} does not exist; pass " \
                                        "--checkpoint demo or a checkpoint file"


def test_interactive_serves_both_pages_with_the_flags_and_stops_on_ctrl_c(small_split):
    """`scene TOKEN --interactive`: both URLs printed, the Viser page starts at the plan flags, SIGINT stops it."""
    from goalflow_core.data.openscene import NavsimDataset
    from tests.viz.viser_probe import probe

    data_root, split, maps_root = small_split
    token = NavsimDataset(data_root, split, maps_root=maps_root).tokens()[1]
    started = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "goalflow_viz", "scene", token, "--interactive", "--data-root", str(data_root),
         "--maps-root", str(maps_root), "--split", split, "--samples", "8", "--steps", "1", "--sigma", "0.3",
         "--no-metrics", "--viser-port", "0", "--grpc-port", "0", "--web-port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        urls: dict[str, str] = {}
        for line in proc.stdout:
            for prefix in ("Viser controls:", "Rerun viewer:"):
                if line.startswith(prefix):
                    urls[prefix] = line.split(":", 1)[1].strip()
            if len(urls) == 2 or time.monotonic() - started > 60:
                break
        assert set(urls) == {"Viser controls:", "Rerun viewer:"}, urls
        assert b"Rerun" in urllib.request.urlopen(urls["Rerun viewer:"], timeout=10).read()
        with probe(urls["Viser controls:"]) as client:
            assert client.receive_until(lambda s: "noise sigma" in s.components(), 10)
            client.drain(0.2)
            assert client.state.value_of("noise sigma") == pytest.approx(0.3)
            assert client.state.value_of("samples M") == 8 and client.state.value_of("steps T") == 1
            assert client.state.value_of("token") == token
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    port = int(urls["Viser controls:"].rsplit(":", 1)[1])
    with socket.socket() as sock:
        assert sock.connect_ex(("127.0.0.1", port)) != 0  # the Viser port is closed again


def test_interactive_refuses_contradicting_viewer_flags(monkeypatch, capsys, small_split, tmp_path):
    data_root, split, _ = small_split
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--interactive", "--data-root", str(data_root), "--split",
                           split, "--save", str(tmp_path / "x.rrd"))
    assert code != 0 and "--interactive serves its own viewer; drop --save" in err
    assert not (tmp_path / "x.rrd").exists()


def test_metrics_are_on_by_default_with_a_map(saved):
    rec, _ = saved  # recorded without --metrics/--no-metrics, on a split with a GPKG map
    for trajectory in ("output", "chosen", "shadow", "human"):
        pdms = rec.last(paths.trajectory_metric(trajectory, "pdms"), "Scalars:scalars")
        assert len(pdms) == 1 and 0.0 <= pdms[0] <= 1.0
    assert rec.last(paths.METRICS_WHY_FAILED, "TextDocument:text")[0].startswith("Why (output = ")
