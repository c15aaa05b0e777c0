"""`goalflow-viz scene TOKEN --compare ...` / `--compare-checkpoint B`: two plans of one scene in one recording, read
back with Rerun's own reader: plan A where a plan always goes, plan B at the reference paths (magenta), both plans'
metrics under /metrics/a|b, and a summary that names both."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.types import GoalSource
from goalflow_viz import model_source, palette
from goalflow_viz.cli.options import parse_compare_params
from goalflow_viz.recording import paths
from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses
from tests.viz.scene_fixture import Recording, run_cli


def _scene_args(small_split, *more: str) -> list[str]:
    data_root, split, maps_root = small_split
    return ["scene", "--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split,
            "--samples", "8", "--steps", "2", "--no-denoise-steps", *more]


def test_compare_parameter_set_records_both_plans_side_by_side(monkeypatch, capsys, small_split, tmp_path):
    out = tmp_path / "ab.rrd"
    code, _, err = run_cli(monkeypatch, capsys, *_scene_args(small_split, "--sigma", "0.1", "--compare",
                                                             "sigma=0.4,seed=5", "--save", str(out)))
    assert code == 0, err
    rec = Recording(out)
    # plan A is the usual plan; plan B sits at the reference paths, magenta
    assert {paths.PLAN_OUTPUT, paths.PLAN_SAMPLES, paths.PLAN_REFERENCE_OUTPUT} <= rec.entity_paths
    assert rec.last(paths.PLAN_REFERENCE_OUTPUT, "LineStrips3D:colors") == [
        int.from_bytes(bytes((*palette.REFERENCE.colour, 255)), "big")]
    records = read_recorded_poses(out)
    plan_a = latest_poses(records, paths.PLAN_OUTPUT).poses
    plan_b = latest_poses(records, paths.PLAN_REFERENCE_OUTPUT).poses
    assert plan_a.shape == plan_b.shape == (1, 8, 3)
    assert not np.allclose(plan_a, plan_b)  # other noise scale and seed: another plan
    # both plans' metrics under /metrics/a and /metrics/b; A's are the usual ones
    for side in paths.COMPARE_SIDES:
        for metric in ("pdms", "nc", "dac", "ep"):
            assert paths.compare_metric(side, "output", metric) in rec.entity_paths, (side, metric)
    a_pdms = rec.last(paths.compare_metric("a", "output", "pdms"), "Scalars:scalars")[0]
    b_pdms = rec.last(paths.compare_metric("b", "output", "pdms"), "Scalars:scalars")[0]
    assert a_pdms == pytest.approx(rec.last(paths.trajectory_metric("output", "pdms"), "Scalars:scalars")[0])
    summary = rec.last(paths.SUMMARY, "TextDocument:text")[0]
    assert "## Comparison (A/B)" in summary
    assert "sigma=0.1" in summary and "sigma=0.4" in summary and "seed=5" in summary  # names both plans
    assert "Δ PDMS (B: " in summary and f"{b_pdms - a_pdms:+.3f}" in summary
    assert "sigma 0.1 → 0.4" in summary and "seed 0 → 5" in summary
    assert paths.TIMELINE_REPLAN not in {n for b in rec.batches[paths.PLAN_REFERENCE_OUTPUT] for n in b.schema.names}


def test_compare_checkpoint_plans_the_same_scene_with_another_model(monkeypatch, capsys, small_split, tmp_path):
    from goalflow_core.model.checkpoint import save_checkpoint

    other = model_source.random_demo_planner(seed=7)
    ckpt = save_checkpoint(tmp_path / "b.pt", other.config, other.traj_model, other.vocabulary, other.navi_model)
    out = tmp_path / "ab_ckpt.rrd"
    code, _, err = run_cli(monkeypatch, capsys, *_scene_args(small_split, "--compare-checkpoint", str(ckpt),
                                                             "--save", str(out)))
    assert code == 0, err
    rec = Recording(out)
    summary = rec.last(paths.SUMMARY, "TextDocument:text")[0]
    assert f"**B: {ckpt} " in summary  # plan B is named by its checkpoint
    records = read_recorded_poses(out)
    plan_a = latest_poses(records, paths.PLAN_OUTPUT).poses
    plan_b = latest_poses(records, paths.PLAN_REFERENCE_OUTPUT).poses
    assert not np.allclose(plan_a, plan_b)  # other weights, same scene and parameters: another plan
    assert rec.properties()["checkpoint"] != str(ckpt)  # the recording is plan A's


@pytest.mark.parametrize(("flag", "message"), [
    ("sigma=3", "--compare sigma must be in"), ("steps=two", "steps must be an integer"),
    ("warp=9", "'warp' is not a plan parameter"), ("sigma", "expected FIELD=VALUE"),
    ("goal=5", "goal must be X;Y"), ("shadow=maybe", "shadow must be on or off"),
])
def test_a_bad_compare_set_is_one_line_exit_9(monkeypatch, capsys, small_split, flag, message):
    code, _, err = run_cli(monkeypatch, capsys, *_scene_args(small_split, "--compare", flag))
    assert code == InvalidParameter.exit_code == 9
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_compare_sets_parse_into_checked_plan_changes():
    assert parse_compare_params("sigma=0.2, steps=1,shadow=off,goal=20;-1.5") == {
        "sigma": 0.2, "steps": 1, "shadow": False, "goal_source": GoalSource.OVERRIDE,
        "goal_override_xy": (20.0, -1.5)}
    assert parse_compare_params("goal_source=none,top_k=4") == {"goal_source": GoalSource.NONE, "top_k": 4}
    with pytest.raises(InvalidParameter, match="given twice"):
        parse_compare_params("seed=1,seed=2")


def test_param_differences_ignore_an_override_point_the_goal_source_does_not_use() -> None:
    from goalflow_core.model.types import GoalSource, PlanParams
    from goalflow_viz.replan import param_differences

    predicted = PlanParams(goal_source=GoalSource.PREDICTED)
    held_point = PlanParams(goal_source=GoalSource.PREDICTED, goal_override_xy=(0.0, 0.0), sigma=0.3)
    assert param_differences(predicted, held_point) == ["sigma 0.1 → 0.3"]
    steered = PlanParams(goal_source=GoalSource.OVERRIDE, goal_override_xy=(5.0, 1.0))
    changes = param_differences(predicted, steered)
    assert "goal_override_xy None → (5.0, 1.0)" in changes and any(c.startswith("goal_source") for c in changes)
