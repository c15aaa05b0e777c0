"""`record --metrics-version v2.2` carries extended comfort where the scene has a frame 0.5 s before it: the
previous frame is planned too and each trajectory meets its own previous plan (metrics.previous_frame)."""

from __future__ import annotations

import numpy as np

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.metrics import MetricsConfig
from goalflow_core.metrics.previous_frame import previous_frame_of
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_viz.planned_scene import HUMAN_POSES
from goalflow_viz.recording import paths
from tests.viz.scene_fixture import Recording, run_cli


def _human(scene) -> np.ndarray:
    return scene.future_trajectory(HUMAN_POSES).astype(np.float32)


def test_a_scene_with_a_previous_frame_records_ec(monkeypatch, capsys, small_split, tmp_path):
    data_root, split, maps_root = small_split
    every_frame = NavsimDataset(data_root, split, maps_root=maps_root, scene_filter=SceneFilter(frame_interval=1))
    token = next(t for t in every_frame.tokens() if every_frame.previous_token(t) is not None)
    chosen = tmp_path / "one_scene.yaml"
    chosen.write_text(f"frame_interval: 1\ntokens: [{token}]\n")
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(monkeypatch, capsys, "record", "--filter", str(chosen), "--data-root",
                                   str(data_root), "--maps-root", str(maps_root), "--split", split, "--out",
                                   str(out), "--samples", "8", "--steps", "1", "--seed", "3", "--no-denoise-steps",
                                   "--metrics-version", "v2.2")
    assert code == 0, stdout + stderr
    rec = Recording(out / f"{token}.rrd")
    for name in ("output", "human"):
        assert rec.last(paths.trajectory_metric(name, "ec"), "Scalars:scalars")[0] in (0.0, 1.0)
    # The human's previous plan is the previous frame's logged future, whatever the planner: the same EC as here.
    scene = every_frame.load_scene(token)
    previous = previous_frame_of(every_frame, scene, lambda s: {"output": _human(s), "human": _human(s)})
    context = build_scoring_context(scene, MetricsConfig(version="v2.2"))
    expected = score_plan(context, {"human": _human(scene)}, previous_frame=previous).row("human")
    assert rec.last(paths.trajectory_metric("human", "ec"), "Scalars:scalars")[0] == expected["ec"]
    assert rec.last(paths.trajectory_metric("human", "epdms"), "Scalars:scalars")[0] == expected["epdms"]
