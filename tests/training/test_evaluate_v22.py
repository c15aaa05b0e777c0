"""`eval --metrics-version v2.2`: NAVSIM v2.2's columns (NC DAC DDC TLC EP TTC LK HC EC EPDMS), the version in the
output, EC against the previous frame's plans where the log has a frame 0.5 s earlier (NaN elsewhere, EPDMS / 14,
means skipping NaN), on a small real-format split (two scenes of one log: the first without a predecessor)."""

from __future__ import annotations

import math

import pytest
import torch

from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.training.baselines import constant_velocity_trajectory
from goalflow_core.training.evaluate import V22_METRIC_COLUMNS, EvalSettings, evaluate_planner
from goalflow_viz.cli.options import ScoringOptions
from tests.training.fixtures import tiny_config, tiny_vocabulary
from tests.triage.fixtures import build_triage_split
from tests.viz.scene_fixture import run_cli

V22 = MetricsConfig(version="v2.2")
HEADER = "| Method | NC | DAC | DDC | TLC | EP | TTC | LK | HC | EC | EPDMS |"


@pytest.fixture(scope="module")
def two_frames(tmp_path_factory):
    data = build_triage_split(tmp_path_factory.mktemp("eval_v22_split"))
    dataset = data.open()
    tokens = dataset.tokens()[:2]
    assert dataset.previous_token(tokens[0]) is None and dataset.previous_token(tokens[1]) is not None
    cfg = tiny_config()
    torch.manual_seed(0)
    planner = GoalFlowPlanner(cfg, GoalFlowTrajModel(cfg), tiny_vocabulary(), GoalFlowNaviModel(cfg, tiny_vocabulary()))
    return dataset, tokens, planner


def _settings(**changes) -> EvalSettings:
    return EvalSettings(samples=4, steps_grid=(1,), sigma_grid=(0.1,), metrics=V22, **changes)


def test_v22_tables_have_the_v22_columns_and_ec_where_a_previous_frame_exists(two_frames):
    dataset, tokens, planner = two_frames
    report = evaluate_planner(planner, dataset, tokens, None, _settings())
    assert report.previous_tokens == ["", dataset.previous_token(tokens[1])]
    for rows in report.tables.values():
        for row in rows:
            assert tuple(row.values) == V22_METRIC_COLUMNS and all(len(v) == 2 for v in row.values.values())
            ec = row.values["EC"]
            assert math.isnan(ec[0]) and not math.isnan(ec[1])  # no predecessor for the first scene
            assert row.mean("EC") == pytest.approx(100.0 * ec[1])  # the mean skips NaN
            assert all(0.0 <= row.mean(c) <= 100.0 for c in V22_METRIC_COLUMNS)
    text = report.to_markdown()
    assert HEADER in text and "metrics v2.2 (NAVSIM v2.2 EPDMS" in text and "**Table 1: main** (v2.2)" in text
    assert "EC against the previous frame's plans (same planner and parameters): defined in 1 of 2 scenes" in text
    assert "| C |" not in text and "| PDMS |" not in text

    # The first scene's constant-velocity row is what score_plan gives it alone under v2.2: EPDMS over 14.
    scene = dataset.load_scene(tokens[0])
    alone = score_plan(build_scoring_context(scene, V22),
                       {"cv": constant_velocity_trajectory(scene.current_frame.ego.velocity_ego)}).row("cv")
    cv = report.row("Table 1: main", "Constant velocity").values
    assert cv["EPDMS"][0] == pytest.approx(alone["epdms"]) and cv["LK"][0] == alone["lk"]
    weighted = 5 * alone["ep"] + 5 * alone["ttc"] + 2 * alone["lk"] + 2 * alone["hc"]
    multiplier = alone["nc"] * alone["dac"] * alone["ddc"] * alone["tlc"]
    assert alone["epdms"] == pytest.approx(multiplier * weighted / 14)


def test_v22_without_extended_comfort_leaves_ec_undefined(two_frames):
    dataset, tokens, planner = two_frames
    report = evaluate_planner(planner, dataset, tokens[1:], None, _settings(extended_comfort=False))
    row = report.row("Table 1: main", "GoalFlow")
    assert math.isnan(row.values["EC"][0]) and math.isnan(row.mean("EC")) and report.previous_tokens == [""]
    text = report.to_markdown()
    assert "EC off: defined in 0 of 1 scenes" in text
    assert text.split("| GoalFlow |")[1].splitlines()[0].split("|")[-3].strip() == "n/a"  # the EC cell


def test_eval_accepts_v22_on_the_command_line(monkeypatch, capsys, tmp_path):
    assert ScoringOptions("v2.2").config().version == "v2.2"
    code, _, err = run_cli(monkeypatch, capsys, "eval", "--data-root", str(tmp_path / "no-such-root"),
                           "--metrics-version", "v2.2")
    assert code != 0 and "--metrics-version" not in err and "no-such-root" in err  # past the version check
