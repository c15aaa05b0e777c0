"""Evaluation tables on two tiny scenes; baselines; the train + eval commands end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.training.baselines import EgoStatusMLP, constant_velocity_trajectory
from goalflow_core.training.evaluate import (
    METRIC_COLUMNS,
    EvalSettings,
    evaluate_planner,
    mean_abs_second_difference,
)
from tests.training.fixtures import tiny_config, tiny_vocabulary


def test_constant_velocity_drives_straight_at_the_current_speed() -> None:
    poses = constant_velocity_trajectory(np.array([3.0, 4.0]))
    assert poses.shape == (8, 3)
    np.testing.assert_allclose(poses[:, 0], 5.0 * 0.5 * np.arange(1, 9))
    assert not poses[:, 1:].any()


def test_second_difference_is_zero_at_constant_velocity_and_measures_a_zig_zag() -> None:
    t = 0.5 * np.arange(1, 9)
    straight = np.stack([8.0 * t, 0.5 * t, np.zeros(8)], -1)
    assert mean_abs_second_difference(straight) == pytest.approx(0.0, abs=1e-12)
    zig = straight.copy()
    zig[:, 1] += 0.3 * (-1.0) ** np.arange(8)  # lateral +-0.3 m alternating (the origin stays at 0)
    # interior second differences of +-0.3 alternation are 4 x 0.3; the first one (from the origin) is 3 x 0.3
    assert mean_abs_second_difference(zig) == pytest.approx((0.9 + 6 * 1.2) / 7)
    batch = np.stack([straight, zig])  # (2, 8, 3): the mean over both trajectories
    assert mean_abs_second_difference(batch) == pytest.approx((0.9 + 6 * 1.2) / 14)


def test_ego_mlp_shapes() -> None:
    out = EgoStatusMLP().predict(np.zeros(8, np.float32))
    assert out.shape == (8, 3) and out.dtype == np.float32


@pytest.fixture(scope="module")
def random_planner() -> GoalFlowPlanner:
    cfg = tiny_config()
    torch.manual_seed(0)
    return GoalFlowPlanner(cfg, GoalFlowTrajModel(cfg), tiny_vocabulary(), GoalFlowNaviModel(cfg, tiny_vocabulary()))


def test_eval_tables_have_the_paper_shape(small_split, random_planner) -> None:
    data_root, split, maps_root = small_split
    dataset = NavsimDataset(data_root, split, maps_root)
    tokens = dataset.tokens()[:2]
    assert len(tokens) == 2
    report = evaluate_planner(random_planner, dataset, tokens, EgoStatusMLP(), EvalSettings(samples=4))
    names = {t: [r.name for r in rows] for t, rows in report.tables.items()}
    assert names["Table 1: main"] == ["Constant velocity", "Ego-status MLP", "GoalFlow", "GoalFlow (GT goal) †",
                                      "Human"]
    assert names["Table 2: components"][0].startswith("M0") and names["Table 2: components"][3].startswith("M3")
    assert names["Table 3: denoising steps"] == ["T = 1", "T = 5", "T = 10", "T = 20"]
    assert names["Table 4: start-noise scale"] == ["σ = 0.05", "σ = 0.1", "σ = 0.2", "σ = 0.3"]
    for rows in report.tables.values():
        for row in rows:
            assert all(len(row.values[c]) == 2 for c in METRIC_COLUMNS)
            assert all(0.0 <= row.mean(c) <= 100.0 for c in METRIC_COLUMNS)
    assert all(len(r.times_ms) == 2 for r in report.tables["Table 3: denoising steps"])
    # M3 is the released pipeline, i.e. the GoalFlow row
    assert report.row("Table 2: components", "M3 + trajectory scorer & shadow").values == \
        report.row("Table 1: main", "GoalFlow").values
    assert len(report.goal_errors_m) == 2 and report.goal_accuracy()[0] >= 0.0
    text = report.to_markdown()
    assert "| Method | NC | DAC | TTC | C | EP | PDMS |" in text and "Goal accuracy" in text
    assert len(report.sample_second_diff_m) == 2 and len(report.human_second_diff_m) == 2
    assert "Sample smoothness" in text and all(v >= 0.0 for v in report.sample_second_diff_m)
    # a fixed seed reproduces every figure
    again = evaluate_planner(random_planner, dataset, tokens[:1], EgoStatusMLP(),
                             EvalSettings(samples=4, steps_grid=(1,), sigma_grid=(0.1,)))
    first = report.row("Table 1: main", "GoalFlow").values["PDMS"][0]
    assert again.row("Table 1: main", "GoalFlow").values["PDMS"][0] == first


def test_train_and_eval_commands_end_to_end(small_split, tmp_path: Path) -> None:
    from goalflow_viz.cli import app

    data_root, split, maps_root = small_split
    out = tmp_path / "run"
    runner = CliRunner()
    args = ["train", "--data-root", str(data_root), "--split", split, "--maps-root", str(maps_root), "--out", str(out),
            "--epochs", "1", "--max-scenes", "2", "--vocabulary-size", "4"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    for name in ("goalflow.pt", "ego_mlp.pt", "vocabulary.npy", "training_log.png", "training_log.json",
                 "state_perception.pt", "state_flow.pt", "state_goal.pt", "state_ego_mlp.pt"):
        assert (out / name).is_file(), name
    assert np.load(out / "vocabulary.npy").shape == (4, 3)
    assert "perception: 1 steps" in result.output and "checkpoint:" in result.output

    table = tmp_path / "tables.md"
    result = runner.invoke(app, ["eval", "--data-root", str(data_root), "--split", split, "--maps-root",
                                 str(maps_root), "--checkpoint", str(out / "goalflow.pt"), "--max-scenes", "1",
                                 "--samples", "4", "--output", str(table)])
    assert result.exit_code == 0, result.output
    text = table.read_text()
    assert "Table 1: main" in text and "Ego-status MLP" in text and "Table 4" in text
