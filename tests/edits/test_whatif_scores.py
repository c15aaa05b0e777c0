"""The metrics see the same edit as the model: the observation (NC), the red lights (PDM-Closed, v2.2's TLC) and
the ego state, scored by NAVSIM's rules on the edited scene."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.data.types import Scene
from goalflow_core.edits.apply import apply_edits, light_connectors
from goalflow_core.edits.types import AddVehicle, RemoveAgent, SceneEdits, SetEgoSpeed, SetLight
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from tests.edits.conftest import EditWorld

V2_2 = MetricsConfig(version="v2.2")


@pytest.fixture(scope="module")
def scene(edit_world: EditWorld) -> Scene:
    return edit_world.scene()


def _row(scene: Scene, trajectory: np.ndarray, config: MetricsConfig) -> dict[str, float]:
    scores = score_plan(build_scoring_context(scene, config), {"plan": trajectory.astype(np.float32)})
    i = scores.named["plan"]
    names = ("nc", "tlc", "epdms") if config.version == "v2.2" else ("nc", "pdms")
    return {name: float(getattr(scores.scores, name)[i]) for name in names}


def test_a_car_added_on_the_human_path_is_a_collision_and_removing_it_clears_it(scene: Scene) -> None:
    human = scene.future_trajectory(8)
    assert _row(scene, human, MetricsConfig())["nc"] == 1.0
    x, y, yaw = human[3]
    car = AddVehicle(float(x), float(y), float(yaw), 0.0)
    with_car = apply_edits(scene, SceneEdits((car,)))
    assert _row(with_car.scene, human, MetricsConfig())["nc"] == 0.0
    without = apply_edits(scene, SceneEdits((car, RemoveAgent(car.track))))
    assert _row(without.scene, human, MetricsConfig()) == _row(scene, human, MetricsConfig())


def test_lights_set_green_let_pdm_closed_go_and_clear_v22_red_light_compliance(scene: Scene) -> None:
    assert all(red for _, red in scene.current_frame.traffic_lights)  # the fixture's ego waits at an all-red
    green = apply_edits(scene, SceneEdits(tuple(SetLight(c, False) for c in light_connectors(scene))))
    for config in (MetricsConfig(), V2_2):
        logged, edited = build_scoring_context(scene, config), build_scoring_context(green.scene, config)
        assert edited.reference_progress_m > logged.reference_progress_m + 1.0  # PDM-Closed's red light is gone
    reference = build_scoring_context(green.scene, V2_2).reference
    assert reference is not None
    through = reference.poses[5::5]  # PDM-Closed's 2 Hz plan on green: it drives into its route's connector
    assert _row(green.scene, through, V2_2)["tlc"] == 1.0
    red = apply_edits(scene, SceneEdits(tuple(SetLight(c, True) for c in light_connectors(scene))))
    assert _row(red.scene, through, V2_2)["tlc"] == 0.0  # red in every frame: it runs the light


def test_the_ego_speed_edit_is_the_scorer_start_state(scene: Scene) -> None:
    edited = apply_edits(scene, SceneEdits((SetEgoSpeed(9.0, 0.0),)))
    context = build_scoring_context(edited.scene, MetricsConfig()).scene_context
    assert float(np.hypot(*context.ego_velocity[:2])) == pytest.approx(9.0)
    assert float(context.ego_acceleration[0]) == 0.0
