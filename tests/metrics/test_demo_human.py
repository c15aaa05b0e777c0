"""The human (logged) trajectory of every default demo scene scores NC = DAC = 1 under
NAVSIM v1.1's scoring (LQR tracker + kinematic bicycle states, the one scoring path `build_scoring_context` /
`score_plan`), as NAVSIM's own `pdm_score` scores the human agent.

The LQR states are what makes this a test of the world: the tracker starts from the logged state with zero steering,
lags a drive through a turn and then overshoots it (up to ~1.3 m at a junction corner). The interpolated states
follow the logged poses exactly and passed even when 3 of these scenes left the road under NAVSIM.

The split is the default demo set (`default_demo_config()`: same seed, logs and frames, so the same layouts,
scenarios, routes, traffic and ego drives), written in the real format and read back through NavsimDataset with the
default SceneFilter, but without the sensor cost: 64 px cameras, a 2 x 16 LiDAR, and `render_frame` replaced by
black images and one LiDAR point. Rendering is ~70 % of generation time whatever the resolution (per-prism work,
about 60 s for this split on a loaded 2-core machine), and it cannot change what is scored here: `generate_log` runs
`setup_scenario` (rng from the log's seed) and `simulate` before any rendering, and rendering draws its noise from
its own generator ([seed, 17]); nothing the drive or the annotations depend on reads `image_width`, `lidar` or the
rendered pixels. Checked once against the full-resolution default generation (640 px, 32 x 720 LiDAR, real
rendering, ~/.local/share/goalflow-viz/demo-v3) with real rendering at 64 px: identical tokens, identical global ego
poses of every frame (max difference 0.0) and identical current-frame agent boxes in all 20 scenes, all 20 with
NC = DAC = 1 (interpolated states). Checked again for demo-v4 (shoulders, wider junctions) against real rendering
at 64 px: identical tokens, ego poses (max difference 0.0) and boxes of every frame of all 10 logs.

A failure names the token, the log's layout/scenario and `why_failed` (the first failing sub-metric and its step).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import CAMERA_NAMES
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.world import generate
from goalflow_core.world.demo import default_demo_config
from goalflow_core.world.generate import (
    RULE_SCENARIO_CYCLE,
    SCENARIO_CYCLE,
    GenerationConfig,
    generate_dataset,
    plan_dataset,
)
from goalflow_core.world.rig import LidarConfig, image_size_for_width

HUMAN_POSES = 8  # 4 s at 2 Hz, what the metrics score
# Named explicitly so the test does not depend on the package default: NAVSIM's tracker + bicycle model.
NAVSIM_SCORING = MetricsConfig(state_mode="lqr_bicycle")


def tiny_sensors(config: GenerationConfig) -> GenerationConfig:
    return dataclasses.replace(config, image_width=64, lidar=LidarConfig(beams=2, azimuth_steps=16))


def _blank_sensors(scenery, snapshot, width, lidar, rng) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """`render_frame`'s outputs with the right shapes and no drawing (see the module docstring)."""
    w, h = image_size_for_width(width)
    black = np.zeros((h, w, 3), dtype=np.uint8)
    return {name: black for name in CAMERA_NAMES}, np.zeros((1, 6), dtype=np.float32)


@pytest.fixture(scope="module")
def demo_split(tmp_path_factory: pytest.TempPathFactory) -> tuple[NavsimDataset, GenerationConfig]:
    config = tiny_sensors(default_demo_config())
    root = tmp_path_factory.mktemp("demo_tiny")
    with pytest.MonkeyPatch.context() as patch:  # forked generation workers inherit the patched module
        patch.setattr(generate, "render_frame", _blank_sensors)
        generate_dataset(root, config)
    return NavsimDataset(root, config.split, maps_root=root / "maps"), config  # the default SceneFilter


def test_every_demo_scenario_is_covered(demo_split):
    dataset, config = demo_split
    _, logs = plan_dataset(default_demo_config())
    scene_logs = {dataset.load_scene(token).metadata.log_name for token in dataset.tokens()}
    assert scene_logs == {log.log_name for log in logs}  # every log (layout x scenario x turn) yields scenes
    every = {(scenario, turn) for _, scenario, turn in (*SCENARIO_CYCLE, *RULE_SCENARIO_CYCLE)}
    assert {(log.scenario, log.turn) for log in logs} == every
    # non-overlapping 4 + 10 windows
    assert len(dataset.tokens()) == (config.n_logs + config.rule_logs) * (config.frames_per_log // 14)


def test_human_trajectory_of_every_demo_scene_has_no_collision_and_stays_on_the_road(demo_split):
    dataset, _ = demo_split
    scenario_of = {log.log_name: f"{log.layout.name}/{log.scenario}{'-' + log.turn if log.turn else ''}"
                   for log in plan_dataset(default_demo_config())[1]}
    failures, scored = [], 0
    for token in dataset.tokens():
        scene = dataset.load_scene(token)
        context = build_scoring_context(scene, NAVSIM_SCORING)
        human = scene.future_trajectory(HUMAN_POSES).astype(np.float32)  # as NAVSIM's Trajectory holds it
        plan = score_plan(context, {"human": human})
        assert plan.scores.state_mode == "lqr_bicycle"
        row = plan.row("human")
        scored += 1
        if row["nc"] != 1.0 or row["dac"] != 1.0:
            failures.append(f"{token} ({scenario_of[scene.metadata.log_name]}): {plan.why_failed('human')}")
    assert scored == len(dataset.tokens()) > 0
    assert failures == [], "\n".join(failures)
