"""The scenarios whose logged drive breaks a NAVSIM v2.2 rule (generate.RULE_SCENARIOS) really break it.

A small world: the five rule logs of the default demo split (its layouts, log names and seeds), 14 frames each (one
4 + 10 scene, the first of the default split's two: every rule scenario is timed for it), blank sensors (the drive
and the annotations never read the pixels, see tests/metrics/test_demo_human.py). The logged human trajectory is
scored with our v2.2 scorer with the human filter off (the filter would rescue the human's own zeros).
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
from goalflow_core.world.generate import RULE_SCENARIO_CYCLE, RULE_SCENARIOS, SCENARIO_CYCLE, plan_dataset
from goalflow_core.world.rig import LidarConfig, image_size_for_width

V22_FILTER_OFF = MetricsConfig(version="v2.2", human_filter="off")
KEYS = ("nc", "dac", "ddc", "tlc", "lk", "hc")
# The default split's first ten logs, as they were before the rule scenarios were appended.
ORIGINAL_CYCLE = (
    ("cross", "junction", "left"), ("straight", "blocked_lane", None), ("curve_left", "curve", None),
    ("tee", "junction", "right"), ("merge", "merge", None), ("cross", "junction", "straight"),
    ("straight", "slow_leader", None), ("curve_right", "nudge", None), ("cross", "junction", "right"),
    ("tee", "junction", "left"),
)


def _blank_sensors(scenery, snapshot, width, lidar, rng) -> tuple[dict[str, np.ndarray], np.ndarray]:
    w, h = image_size_for_width(width)
    black = np.zeros((h, w, 3), dtype=np.uint8)
    return {name: black for name in CAMERA_NAMES}, np.zeros((1, 6), dtype=np.float32)


def test_rule_scenarios_are_appended_and_leave_the_cycled_logs_alone() -> None:
    assert SCENARIO_CYCLE == ORIGINAL_CYCLE  # a config without rule logs writes what it wrote before them
    assert {scenario for _, scenario, _ in RULE_SCENARIO_CYCLE} == set(RULE_SCENARIOS)
    config = default_demo_config()
    assert (config.n_logs, config.rule_logs) == (len(SCENARIO_CYCLE), len(RULE_SCENARIO_CYCLE))
    layouts10, logs10 = plan_dataset(dataclasses.replace(config, rule_logs=0))
    layouts, logs = plan_dataset(config)
    assert layouts == layouts10  # the rule logs reuse the first layouts: the map is unchanged
    assert logs[:10] == logs10 and [log.scenario for log in logs[10:]] == [s for _, s, _ in RULE_SCENARIO_CYCLE]
    # a training set of 40 cycled logs is the 40 it was, with the rule logs only after them
    _, many = plan_dataset(dataclasses.replace(config, n_logs=40, rule_logs=0))
    assert [log.scenario for log in many] == [s for _, s, _ in ORIGINAL_CYCLE] * 4


@pytest.fixture(scope="module")
def rule_split(tmp_path_factory: pytest.TempPathFactory) -> tuple[NavsimDataset, dict[str, str]]:
    config = dataclasses.replace(default_demo_config(), frames_per_log=14, image_width=64,
                                 lidar=LidarConfig(beams=2, azimuth_steps=16), workers=1)
    layouts, logs = plan_dataset(config)
    rule_logs = [log for log in logs if log.scenario in RULE_SCENARIOS]
    root = tmp_path_factory.mktemp("rule_split")
    used = {log.layout.name for log in rule_logs}
    generate.write_map(root / "maps", [s.build() for s in layouts if s.name in used], config.location)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(generate, "render_frame", _blank_sensors)
        for log in rule_logs:
            generate.generate_log(root, log, config)
    scenario_of = {log.log_name: log.scenario for log in rule_logs}
    return NavsimDataset(root, config.split, maps_root=root / "maps", use_index_cache=False), scenario_of


def test_each_rule_scenario_breaks_its_rule_under_v22(rule_split) -> None:
    dataset, scenario_of = rule_split
    rows: dict[str, list[dict[str, float]]] = {}
    for token in dataset.tokens():
        scene = dataset.load_scene(token)
        context = build_scoring_context(scene, V22_FILTER_OFF)
        row = score_plan(context, {"human": scene.future_trajectory(8).astype(np.float32)}).row("human")
        rows.setdefault(scenario_of[scene.metadata.log_name], []).append({k: float(row[k]) for k in KEYS})
    assert set(rows) == set(RULE_SCENARIOS)
    for scenario, scored in rows.items():
        rule = RULE_SCENARIOS[scenario]
        broken = [r for r in scored if r[rule] < 1.0] if rule == "ddc" else [r for r in scored if r[rule] == 0.0]
        assert broken, f"{scenario}: the human keeps {rule.upper()} ({scored})"
        for r in scored:  # the rule is broken, not the car: no collision, on the road
            assert r["nc"] == 1.0 and r["dac"] == 1.0, f"{scenario}: {r}"
    assert all(r["ddc"] == 0.0 for r in rows["wrong_way"])  # more than 6 m off the route in one second
