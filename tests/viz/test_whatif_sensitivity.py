"""The sensitivity pass on a demo-world split in the real format (1 log, the demo checkpoint): an agent the plan's
failure depends on ranks first and its numbers are those of a direct `with_edits` plan, an agent the model cannot
see gives ADE 0, `scene --sensitivity` writes the table into the recording's summary and colours the agents (read
back with Rerun's reader), and `triage --sensitivity` lists the worst scenes' top edits in triage.md."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from goalflow_core.data.types import DrivingCommand
from goalflow_core.edits.sensitivity import (
    KIND_AGENT,
    NO_CHANGE_ADE_M,
    ade,
    agents_in_range,
    command_candidates,
    light_candidates,
)
from goalflow_core.edits.types import AddVehicle, RemoveAgent, SceneEdits, SetCommand
from goalflow_core.world.generate import GenerationConfig, generate_dataset
from goalflow_core.world.rig import LidarConfig
from goalflow_viz.data_source import DataSpec, OpenedDataset, open_dataset
from goalflow_viz.model_source import LoadedPlanner, ModelSpec, load_planner
from goalflow_viz.planned_scene import LoadedScene, open_loaded_scene, plan_scene
from goalflow_viz.recording import paths
from goalflow_viz.recording.sensitivity import NOT_TRIED_COLOUR, VERDICT_COLOUR
from goalflow_viz.whatif_sensitivity import route_connectors, run_sensitivity, summary_of
from tests.viz.scene_fixture import Recording, run_cli

FAST = ("--samples", "8", "--steps", "2")
CAR_AHEAD = AddVehicle(10.0, 0.0, 0.0)  # parked on the ego's lane, 10 m ahead: the plan drives into it


@dataclass(frozen=True)
class World:
    root: Path
    opened: OpenedDataset
    model: LoadedPlanner

    def loaded(self) -> LoadedScene:
        return open_loaded_scene(self.opened, self.opened.dataset.tokens()[0], self.model)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    root = tmp_path_factory.mktemp("sensitivity_world")
    generate_dataset(root, GenerationConfig(split="demo", n_logs=1, frames_per_log=16, image_width=320, seed=0,
                                            workers=1, lidar=LidarConfig(beams=32, azimuth_steps=360)))
    return World(root, open_dataset(DataSpec(data_root=root, split="demo")), load_planner(ModelSpec()))


def test_the_agent_the_failure_depends_on_ranks_first_and_an_unseen_one_changes_nothing(world: World) -> None:
    logged = world.loaded()
    with_car = logged.with_edits(SceneEdits((CAR_AHEAD,)))
    params = logged.default_params(samples=8, steps=2)
    car = CAR_AHEAD.track
    unseen = max(agents_in_range(logged.scene, range_m=1e3), key=lambda c: -c.box_ego[0])  # far behind the ego
    assert unseen.box_ego[0] < -32.0  # outside the LiDAR / BEV square and behind the front cameras
    candidates = [c for c in agents_in_range(with_car.scene, range_m=1e3) if c.target in (car, unseen.target)]
    candidates.append(next(c for c in agents_in_range(with_car.scene) if c.target != car))
    candidates += command_candidates(with_car.scene)[:1]  # straight -> left
    route = route_connectors(with_car)
    light = light_candidates(with_car.scene, route)[0]  # the junction's on-route light
    candidates.append(light)
    report = run_sensitivity(with_car, params, candidates=candidates)

    first = report.outcomes[0]
    assert first.candidate.target == car and first.candidate.kind == KIND_AGENT
    assert report.baseline.first_failure is not None and first.tier == 0  # the scene's failure passes without it
    assert first.verdict.startswith(f"{report.baseline.failing[0][0].upper()} fails at")
    # the same numbers as a direct what-if of the what-if
    direct = plan_scene(logged.with_edits(SceneEdits((CAR_AHEAD, RemoveAgent(car)))), params)
    base = plan_scene(with_car, params)
    assert first.ade_m == pytest.approx(ade(direct.result.output, base.result.output), abs=1e-9)
    assert first.delta_score == pytest.approx(direct.scores.scores.pdms[direct.scores.named["output"]]
                                              - base.scores.scores.pdms[base.scores.named["output"]])
    assert summary_of(direct).failing == ()
    # an agent behind the cameras the model reads, beyond its BEV, that the metrics never meet: the same plan (the
    # LiDAR's noise stream shifts with the cloud's point count, so a few millimetres, which the table shows as 0)
    quiet = report.agent_outcomes()[unseen.target]
    assert quiet.ade_m < NO_CHANGE_ADE_M and quiet.goal_shift_m < NO_CHANGE_ADE_M and quiet.delta_score == 0.0
    assert quiet.tier == 4 and not quiet.changes_plan
    assert f"| remove | `{unseen.target}` | {unseen.detail} | 0 |" in report.markdown()
    assert report.edits_before == (CAR_AHEAD.text,) and report.seconds > 0 and report.per_edit_seconds > 0
    assert all(o.error is None for o in report.outcomes)
    assert all(o.tier != 0 for o in report.outcomes[1:])  # nothing else makes the collision go away
    assert SetCommand(DrivingCommand.LEFT) in [o.candidate.edit for o in report.outcomes]
    # a light is no input of the model: the logged plan, scored in the edited scene, as planning it again gives
    flipped = next(o for o in report.outcomes if o.candidate is light)
    direct = plan_scene(logged.with_edits(SceneEdits((CAR_AHEAD, light.edit))), params)
    np.testing.assert_array_equal(flipped.plan.output, direct.result.output)
    assert flipped.ade_m == 0.0 and flipped.plan.score == direct.scores.scores.pdms[direct.scores.named["output"]]
    assert flipped.plan.failing == summary_of(direct).failing


def test_scene_sensitivity_writes_the_table_into_the_summary_and_colours_the_agents(world: World, monkeypatch,
                                                                                    capsys, tmp_path) -> None:
    out = tmp_path / "sensitivity.rrd"
    token = world.opened.dataset.tokens()[0]
    code, stdout, err = run_cli(monkeypatch, capsys, "scene", token, "--data-root", str(world.root), "--split",
                                "demo", *FAST, "--no-denoise-steps", "--sensitivity", "--sensitivity-range", "14",
                                "--save", str(out))
    assert code == 0, err
    assert "| 1 | " in stdout and "## What the plan depends on" in stdout  # the top rows on stdout
    rec = Recording(out)
    summary = rec.last(paths.SUMMARY, "TextDocument:text")[0]
    assert summary.index("## What the plan depends on") < summary.index("## Scene `")
    assert "| rank | edit | names | what | ADE m |" in summary and "| command | `left` |" in summary
    assert "removing the agent" in summary  # the colour legend
    scene = world.opened.dataset.load_scene(token)
    tracks = list(scene.current_frame.annotations.track_tokens)
    labels = rec.last(paths.AGENT_SENSITIVITY, "Boxes3D:labels")
    colours = rec.last(paths.AGENT_SENSITIVITY, "Boxes3D:colors")
    assert len(labels) == len(colours) == len(tracks)  # one colour per current agent
    tried = {c.target for c in agents_in_range(scene, range_m=14.0)}
    not_tried = int.from_bytes(bytes((*NOT_TRIED_COLOUR, 255)), "big")
    for track, label, colour in zip(tracks, labels, colours, strict=True):
        assert label.startswith(track)
        assert (colour == not_tried) is (track not in tried), label
    assert tried and all(f"`{t}`" in summary for t in tried)
    assert int.from_bytes(bytes((*VERDICT_COLOUR, 255)), "big") not in colours  # no removal changes a verdict


def test_triage_sensitivity_lists_the_worst_scenes_top_edits(world: World, monkeypatch, capsys, tmp_path) -> None:
    out = tmp_path / "triage"
    code, stdout, err = run_cli(monkeypatch, capsys, "triage", "--data-root", str(world.root), "--split", "demo",
                                "--samples", "8", "--steps", "1", "--sigma", "1.0", "--no-record-worst",
                                "--sensitivity", "--out", str(out))
    assert code == 0, err
    assert "what-if sensitivity of 1 worst scenes" in stdout
    report = (out / "triage.md").read_text()
    token = world.opened.dataset.tokens()[0]
    assert "## What the worst scenes' plans depend on" in report
    section = report[report.index("## What the worst scenes' plans depend on"):]
    assert f"### `{token}` (" in section and "| rank | edit | names |" in section
    rows = [line for line in section.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [row.split(" | ")[0] for row in rows] == ["| 1", "| 2", "| 3"]  # the top three edits
    assert all(" fails at " in row for row in rows)  # each names the failing sub-metric before -> after


def test_sensitivity_with_interactive_is_one_line_exit_9(monkeypatch, capsys) -> None:
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--sensitivity", "--interactive")
    assert code == 9 and "--sensitivity records its table" in err and len(err.strip().splitlines()) == 1
