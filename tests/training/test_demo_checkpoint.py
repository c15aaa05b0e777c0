"""Guards the shipped demo checkpoint on procedural scenes generated with a seed training never saw (777).

The demo checkpoint was trained on seed 1000 (see the README model card). Two logs x 16 frames are generated here
(~10-20 s on 2 cores); scenes are cut 4 history + 8 future frames every 2 frames. Checks:
- the predicted goal (release goal selection, top-15 mean) lies within GOAL_RADIUS_M of the human 4-s endpoint for
  at least MIN_GOAL_FRACTION of the scenes;
- the planner's output trajectory keeps the Pacifica footprint on the drivable area at all 8 poses in at least
  MIN_ON_ROAD_FRACTION of the scenes;
- on a default demo scene (seed 0, one log, 640-px cameras), the single samples at the release's sigma 0.1 are
  smooth: their mean absolute second difference stays under MAX_SAMPLE_SECOND_DIFF_M. A flow that leaves the start
  noise's residual in its samples zig-zags by metres: the checkpoint before the long flow run read 3.1 m there and
  a 12000-step run 1.65 m; the shipped one reads ~0.9 m, the human ~0.3 m (see the README model card).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.metrics import goal_dac_labels
from goalflow_core.training.dataset import scene_map_patch

ASSET = Path(__file__).resolve().parents[2] / "goalflow_core" / "assets" / "demo_checkpoint.pt"
HELD_OUT_SEED = 777
GOAL_RADIUS_M = 8.0
MIN_GOAL_FRACTION = 0.6
MIN_ON_ROAD_FRACTION = 0.8
MAX_SAMPLE_SECOND_DIFF_M = 1.2

pytestmark = pytest.mark.skipif(not ASSET.is_file(), reason="no shipped demo checkpoint")


@pytest.fixture(scope="module")
def held_out(tmp_path_factory: pytest.TempPathFactory) -> NavsimDataset:
    from goalflow_core.world.generate import GenerationConfig, generate_dataset

    root = tmp_path_factory.mktemp("held_out")
    generate_dataset(root, GenerationConfig(split="heldout", n_logs=2, frames_per_log=16, image_width=480,
                                            seed=HELD_OUT_SEED, workers=1))
    return NavsimDataset(root, "heldout", scene_filter=SceneFilter(num_history_frames=4, num_future_frames=8,
                                                                   frame_interval=2))


def test_shipped_checkpoint_predicts_goals_and_stays_on_the_road(held_out: NavsimDataset) -> None:
    from goalflow_core.model.planner import GoalFlowPlanner

    planner = GoalFlowPlanner.from_checkpoint(ASSET)
    assert planner.config.name == "demo" and planner.navi_model is not None
    tokens = held_out.tokens()
    assert len(tokens) >= 4
    goal_errors, on_road = [], []
    for token in tokens:
        scene = held_out.load_scene(token)
        result = planner.plan(planner.encode(scene))
        gt_end = scene.future_trajectory(8)[7, :2]
        goal_errors.append(float(np.linalg.norm(result.goal_xy - gt_end)))
        labels = goal_dac_labels(result.output.astype(np.float64), scene_map_patch(scene, 80.0))
        on_road.append(bool(labels.all()))
    goal_ok = np.mean(np.asarray(goal_errors) <= GOAL_RADIUS_M)
    assert goal_ok >= MIN_GOAL_FRACTION, f"goal errors (m): {np.round(goal_errors, 1)}"
    assert np.mean(on_road) >= MIN_ON_ROAD_FRACTION, f"on-road per scene: {on_road}"


def test_shipped_checkpoint_follows_a_goal_override(held_out: NavsimDataset) -> None:
    """A goal override pulls the samples' 4-s endpoints toward it: an override one lane to the left of the human
    endpoint ends the samples more than a lane further left than the same override one lane to the right (same
    noise, same scene; the overrides are 2 lanes apart)."""
    from dataclasses import replace

    from goalflow_core.model.planner import GoalFlowPlanner
    from goalflow_core.model.types import GoalSource

    planner = GoalFlowPlanner.from_checkpoint(ASSET)
    lane_m = 3.5
    pulled = []
    for token in held_out.tokens()[:4]:
        scene = held_out.load_scene(token)
        encoding = planner.encode(scene)
        gt_x, gt_y = scene.future_trajectory(8)[7, :2]
        params = replace(planner.config.plan, goal_source=GoalSource.OVERRIDE, shadow=False, samples=32)
        ends_y = {}
        for side in (-1.0, 1.0):
            goal = (float(gt_x), float(gt_y + side * lane_m))
            result = planner.plan(encoding, replace(params, goal_override_xy=goal))
            assert np.allclose(result.goal_xy, goal)
            ends_y[side] = float(result.samples[:, 7, 1].mean())
        pulled.append(ends_y[1.0] - ends_y[-1.0])
    assert min(pulled) > lane_m, f"left-minus-right mean 4-s endpoint y per scene (m): {np.round(pulled, 2)}"


@pytest.fixture(scope="module")
def default_demo_scenes(tmp_path_factory: pytest.TempPathFactory) -> NavsimDataset:
    from goalflow_core.world.generate import GenerationConfig, generate_dataset

    root = tmp_path_factory.mktemp("default_demo")  # the first log of `demo-data` with its default seed and width
    generate_dataset(root, GenerationConfig(n_logs=1, frames_per_log=16, image_width=640, workers=1))
    return NavsimDataset(root, GenerationConfig().split, scene_filter=SceneFilter(
        num_history_frames=4, num_future_frames=8, frame_interval=4))


def test_shipped_checkpoint_single_samples_are_smooth(default_demo_scenes: NavsimDataset) -> None:
    from goalflow_core.model.planner import GoalFlowPlanner
    from goalflow_core.training.evaluate import mean_abs_second_difference

    planner = GoalFlowPlanner.from_checkpoint(ASSET)
    assert planner.config.plan.sigma == pytest.approx(0.1)
    tokens = default_demo_scenes.tokens()
    assert tokens
    roughness = []
    for token in tokens:
        result = planner.plan(planner.encode(default_demo_scenes.load_scene(token)))
        assert result.samples.shape == (planner.config.plan.samples, 8, 3)
        roughness.append(mean_abs_second_difference(result.samples))
    assert max(roughness) < MAX_SAMPLE_SECOND_DIFF_M, f"per-scene sample second difference (m): {roughness}"
