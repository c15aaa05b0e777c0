"""`eval --workers N`: scenes evaluated one per item on the local pool, the per-scene reports joined by the driver
into the report one process makes (every table row's per-scene values, the goal errors)."""

from __future__ import annotations

import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.training.eval_job import EvalJob, join_reports
from goalflow_core.training.evaluate import EvalSettings, evaluate_planner
from goalflow_viz.model_source import demo_checkpoint_path
from tests.data_fixtures import build_small_split
from tests.viz.scene_fixture import run_cli

SETTINGS = EvalSettings(samples=4, steps_grid=(1, 2), sigma_grid=(0.1,))


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    return build_small_split(tmp_path_factory.mktemp("eval_split"), num_logs=2, frames_per_log=28)


def test_joined_scene_reports_equal_one_evaluation_of_every_scene(split):
    checkpoint = demo_checkpoint_path()
    assert checkpoint is not None
    job = EvalJob(checkpoint, split.data_root, split.split, split.maps_root, settings=SETTINGS)
    function = job()
    tokens = NavsimDataset(split.data_root, split.split, split.maps_root).tokens()[:2]
    whole = evaluate_planner(function.planner, function.dataset, tokens, None, SETTINGS)
    joined = join_reports([function(token) for token in tokens])
    assert joined.tokens == whole.tokens == tokens and joined.goal_errors_m == whole.goal_errors_m
    assert list(joined.tables) == list(whole.tables)
    for title, rows in whole.tables.items():
        assert [r.name for r in joined.tables[title]] == [r.name for r in rows]
        for a, b in zip(rows, joined.tables[title], strict=True):
            assert a.values == b.values, (title, a.name)
            assert len(a.times_ms) == len(b.times_ms)


def test_eval_with_two_workers_prints_the_tables_of_every_scene(split, monkeypatch, capsys):
    # that joining equals one evaluation is the test above; this one runs the command on the pool
    code, stdout, err = run_cli(monkeypatch, capsys, "eval", "--data-root", str(split.data_root), "--split",
                                split.split, "--maps-root", str(split.maps_root), "--max-scenes", "2", "--samples",
                                "4", "--workers", "2")
    assert code == 0, err
    assert "Traceback" not in err and "skipped" not in stdout
    assert "Table 1: main" in stdout and "Table 4" in stdout
    assert any(line.startswith("| GoalFlow |") for line in stdout.splitlines())
