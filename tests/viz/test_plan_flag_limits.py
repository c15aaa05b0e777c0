"""Plan flags as a user meets them: an out-of-range or non-finite `--sigma/--steps/--samples/--seed/--goal` is one
line on stderr and exit 9 from the real entry point, before anything loads (a missing data root and checkpoint would
otherwise fail first, with exit 2 or 5), and no file is written. The widgets of the Viser page never offer a value the
planner refuses, and a page started from flags shows the flags' values."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import viser

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.plan_limits import LIMITS, MAX_STEPS, SPEC_OF, Widget, check_value
from goalflow_core.model.types import GoalSource, PlanParams
from goalflow_viz.cli.options import plan_changes_from_flags
from goalflow_viz.interactive.controls import (
    GOAL_OVERRIDE_LIMIT_M,
    NUMERIC_SPECS,
    MessageBoard,
    PlanControls,
    RequestGate,
    _numeric_spec,
    clamp_numeric,
    widened_to,
)
from tests.viz.scene_fixture import run_cli

STEPS_WHY = LIMITS["steps"].why
CASES = [
    (["--steps", "10000"], f"error: --steps must be in [1, 100], got 10000 ({STEPS_WHY})"),
    (["--samples", "100000"], "error: --samples must be in [1, 4096], got 100000 (every sample is denoised"),
    (["--sigma", "1e9"], "error: --sigma must be in [0, 1], got 1e+09 (sigma scales the start noise"),
    (["--sigma", "nan"], "error: --sigma must be a finite number, got nan"),
    (["--seed", "-1"], "error: --seed must be in [0, 18446744073709551615], got -1"),
    (["--goal", "inf,0"], "error: --goal must be two finite numbers in metres, got (inf, 0)"),
    (["--goal", "nan,nan"], "error: --goal must be two finite numbers in metres, got (nan, nan)"),
    (["--goal", "500,0"], "error: --goal must have |x|, |y| <= 100 m, got (500, 0)"),
]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "goalflow_viz", *args], capture_output=True, text=True,
                          timeout=120, cwd=Path(__file__).resolve().parents[2])


@pytest.mark.parametrize(("flags", "expected"), CASES, ids=[" ".join(f) for f, _ in CASES])
def test_scene_refuses_a_bad_plan_flag_in_one_line_before_loading(tmp_path: Path, flags, expected) -> None:
    out = tmp_path / "x.rrd"
    result = _run("scene", "--data-root", str(tmp_path / "absent"), "--checkpoint", str(tmp_path / "absent.pt"),
                  *flags, "--save", str(out))
    assert result.returncode == 9, result.stderr
    assert result.stderr.startswith(expected) and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "Traceback" not in result.stderr and not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("flags", [["--steps", "10000"], ["--samples", "100000"], ["--sigma", "inf"]])
def test_record_refuses_a_bad_plan_flag_in_one_line_before_loading(tmp_path: Path, flags) -> None:
    result = _run("record", "--all", "--data-root", str(tmp_path / "absent"), "--out", str(tmp_path / "rec"), *flags)
    assert result.returncode == 9, result.stderr
    assert result.stderr.startswith(f"error: {flags[0]} must be") and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "rec").exists()


def test_the_largest_allowed_steps_still_records(monkeypatch, capsys, small_split, tmp_path: Path) -> None:
    data_root, split, maps_root = small_split
    out = tmp_path / "edge.rrd"
    code, stdout, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(data_root), "--split", split,
                                "--maps-root", str(maps_root), "--steps", str(MAX_STEPS), "--samples", "2",
                                "--no-metrics", "--save", str(out))
    assert code == 0, err
    assert out.is_file() and "wrote" in stdout


def test_flags_through_the_python_api_get_the_same_check() -> None:
    flags = {"sigma": None, "steps": None, "samples": None, "seed": None, "goal_xy": None, "goal_source": None,
             "keep_denoise_steps": None}
    assert plan_changes_from_flags(**{**flags, "steps": 100, "goal_xy": (25, -3.5)}) == {
        "steps": 100, "goal_source": GoalSource.OVERRIDE, "goal_override_xy": (25.0, -3.5)}
    for change, says in (({"steps": 10000}, "--steps must be in"), ({"sigma": float("nan")}, "--sigma must be"),
                         ({"goal_xy": (float("inf"), 0.0)}, "--goal must be two finite")):
        with pytest.raises(InvalidParameter, match=says):
            plan_changes_from_flags(**{**flags, **change})


def test_every_widget_range_lies_inside_the_plan_limits() -> None:
    for spec in NUMERIC_SPECS:
        limit = LIMITS[spec.field]
        assert spec.integer == limit.integer
        for edge in (spec.low, spec.high):
            check_value(spec.field, int(edge) if spec.integer else float(edge))  # raises if the page could ask it
    assert GOAL_OVERRIDE_LIMIT_M == 100.0
    with pytest.raises(ValueError, match="inside"):
        _numeric_spec(dataclasses.replace(SPEC_OF["steps"], widget=Widget("steps T", view=(1, MAX_STEPS + 1))))
    steps = {s.field: s for s in NUMERIC_SPECS}["steps"]
    assert clamp_numeric(steps, 1e9) == (50, "steps T: 1000000000.0 is outside [1, 50]; clamped to 50")


def test_a_page_started_from_flags_shows_them(server: viser.ViserServer) -> None:
    spec = {s.field: s for s in NUMERIC_SPECS}
    assert widened_to(spec["steps"], 80.0).high == 80 and type(widened_to(spec["steps"], 80.0).high) is int
    assert widened_to(spec["steps"], 10000) is spec["steps"]  # beyond the limit: not offered
    assert widened_to(spec["sigma"], float("nan")) is spec["sigma"]
    requests: list[PlanParams] = []
    controls = PlanControls(server, RequestGate(lambda _r: requests.append(controls.params())), MessageBoard(server),
                            PlanParams(steps=80, samples=1000))
    assert (controls.numeric["steps"].max, controls.numeric["steps"].value) == (80, 80)
    assert (controls.numeric["samples"].max, controls.numeric["samples"].value) == (1000, 1000)
    assert controls.params().steps == 80 and requests == []
    controls.numeric["steps"].value = 500  # a programmatic write past the range is clamped before it plans
    assert [r.steps for r in requests] == [80]
    controls.numeric["steps"].value = 30
    assert [r.steps for r in requests] == [80, 30] and type(controls.params().steps) is int


def test_eval_refuses_a_bad_samples_flag_in_one_line_before_loading(tmp_path: Path) -> None:
    result = subprocess.run([sys.executable, "-m", "goalflow_viz", "eval", "--samples", "100000", "--data-root",
                             str(tmp_path / "absent")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 9, result.stderr
    assert result.stderr.strip().splitlines() == [result.stderr.strip()] and "--samples must be in [1, 4096]" in \
        result.stderr and "Traceback" not in result.stderr
