"""`record --metrics-version v2.2`: recordings carry NAVSIM v2.2's EPDMS rows, the same numbers `score_plan` gives
under MetricsConfig(version="v2.2") (eval's v2.2 tables: tests/training/test_evaluate_v22.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from goalflow_core.metrics import MetricsConfig
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.planned_scene import HUMAN_POSES, SAMPLE_METRIC_NAMES_V2_2, TRAJECTORY_METRIC_NAMES_V2_2
from goalflow_viz.recording import paths
from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses
from tests.viz.scene_fixture import Recording, run_cli


def record_v22(monkeypatch, capsys, small_split, out):
    data_root, split, maps_root = small_split
    dataset = open_dataset(DataSpec(data_root, maps_root, split)).dataset
    token = dataset.tokens()[0]
    code, stdout, stderr = run_cli(monkeypatch, capsys, "record", token, "--data-root", str(data_root),
                                   "--maps-root", str(maps_root), "--split", split, "--out", str(out),
                                   "--samples", "8", "--steps", "1", "--seed", "3", "--no-denoise-steps",
                                   "--metrics-version", "v2.2")
    assert code == 0, stdout + stderr
    return dataset.load_scene(token), out / f"{token}.rrd"


def test_recorded_v22_rows_are_score_plans(monkeypatch, capsys, small_split, tmp_path):
    scene, path = record_v22(monkeypatch, capsys, small_split, tmp_path)
    rec = Recording(path)
    assert rec.properties()["metrics_version"] == "v2.2"
    assert rec.properties()["human_filter"] == "recompute"
    records = read_recorded_poses(path)
    frame = {paths.TIMELINE_FRAME: scene.current_index}
    named = {name: latest_poses(records, entity, **frame).poses[0]
             for name, entity in (("output", paths.PLAN_OUTPUT), ("chosen", paths.PLAN_CHOSEN))}
    named["human"] = scene.future_trajectory(HUMAN_POSES).astype(np.float32)
    context = build_scoring_context(scene, MetricsConfig(version="v2.2"))
    scores = score_plan(context, named)
    for name, i in scores.named.items():
        for metric in TRAJECTORY_METRIC_NAMES_V2_2:
            expected = float(getattr(scores.scores, metric)[i])
            entity = paths.trajectory_metric(name, metric)
            if metric == "ec" and math.isnan(expected):  # no previous plan: EC is not logged
                assert entity not in rec.entity_paths
                continue
            assert rec.last(entity, "Scalars:scalars")[0] == pytest.approx(expected, abs=1e-12), (name, metric)
    assert paths.trajectory_metric("output", "comfort") not in rec.entity_paths
    assert paths.trajectory_metric("output", "pdms") not in rec.entity_paths
    columns = {n for g in paths.OUTCOMES for b in rec.batches.get(paths.plan_outcome(g), []) for n in b.schema.names}
    for metric in SAMPLE_METRIC_NAMES_V2_2:
        if metric != "ec":
            assert any(c.endswith(metric) for c in columns), metric
    summary = "".join(str(v) for v in rec.column(paths.SUMMARY, "TextDocument:text"))
    assert "EPDMS v2.2" in summary and "| TLC |" in summary


def test_scene_save_v22(monkeypatch, capsys, small_split, tmp_path):
    data_root, split, maps_root = small_split
    common = ["--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split,
              "--metrics-version", "v2.2"]
    save = tmp_path / "scene.rrd"
    code, stdout, stderr = run_cli(monkeypatch, capsys, "scene", *common, "--save", str(save), "--samples", "4",
                                   "--steps", "1", "--no-denoise-steps")
    assert code == 0, stdout + stderr
    rec = Recording(save)
    assert rec.properties()["metrics_version"] == "v2.2"
    assert paths.trajectory_metric("output", "epdms") in rec.entity_paths
