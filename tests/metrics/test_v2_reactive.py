"""NAVSIM v2.2's reactive traffic (navsim_IDM): the IDM rule, the policy's quirks, and scoring against it.

The scenario map (tests/metrics/scenario.py): lanes 101 (the ego's, y = 0) and 102 (y = -3.5) run east from x = -60
to x = 40 into the intersection; everything beyond y = 8.75 or below y = -5.25 is off the map.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from goalflow_core.data.types import Scene
from goalflow_core.errors import InvalidParameter
from goalflow_core.geometry import EGO_REAR_LENGTH
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.scoring import score_plan, scoring_context_from_patches
from goalflow_core.metrics.states import compute_states
from goalflow_core.metrics.v2.inputs import reactive_observation
from goalflow_core.metrics.v2.reactive import IDMParams, LanePath, idm_step
from tests.metrics.scenario import Agent, make_scene, straight

REACTIVE = MetricsConfig(version="v2.2", human_filter="off", traffic="reactive")
LOG_REPLAY = MetricsConfig(version="v2.2", human_filter="off")


def _observations(scene: Scene, patch, trajectories: np.ndarray):
    """(reactive per-sample observation, the log-replay observation) of (M, 8, 3) trajectories."""
    context = scoring_context_from_patches(scene, patch, config=REACTIVE).scene_context
    states = compute_states(trajectories, context.ego_velocity, context.ego_acceleration, "lqr_bicycle")
    return reactive_observation(context.reactive, states.poses, states.speed), context.reactive.base


def _plain(row: dict) -> dict:
    """A score row with NaN (EC without a previous plan) made comparable."""
    return {k: ("nan" if isinstance(v, float) and np.isnan(v) else v) for k, v in row.items()}


def test_config_checks_the_traffic_mode():
    assert MetricsConfig().traffic == "log_replay"
    assert MetricsConfig(version="v2.2", traffic="reactive").traffic == "reactive"
    with pytest.raises(InvalidParameter):
        MetricsConfig(version="v2.2", traffic="idm")
    with pytest.raises(InvalidParameter):  # v1.x replays the log only
        MetricsConfig(traffic="reactive")


def test_idm_follower_brakes_behind_a_slowing_leader_and_keeps_the_minimum_gap():
    params = IDMParams()
    leader_p, leader_v = 30.0, 10.0
    follower_p, follower_v = 0.0, 10.0
    speeds, gaps = [], []
    for _ in range(400):  # the leader brakes at 1.5 m/s^2 to a stop
        gap = leader_p - follower_p
        follower_p, follower_v = idm_step(np.array(follower_p), np.array(follower_v), np.array(gap),
                                          np.array(leader_v), np.array(0.0), 10.0, params)
        leader_p += params.dt * leader_v
        leader_v = max(leader_v - 1.5 * params.dt, 0.0)
        speeds.append(float(follower_v))
        gaps.append(leader_p - float(follower_p))
    assert speeds[0] < 10.0  # it brakes at once (desired gap 1 + 1.5 v > 30 m)
    assert speeds[-1] < 1e-3  # and stops behind the stopped leader
    assert min(gaps) >= params.min_gap_m - 1e-6
    assert max(np.diff(speeds)) <= params.accel_max * params.dt + 1e-12
    assert min(np.diff(speeds)) >= -params.decel_max * params.dt - 1e-12


def test_free_road_agent_accelerates_toward_its_target_and_stops_at_its_lane_end():
    params = IDMParams()
    p, v = idm_step(np.array([0.0]), np.array([0.0]), np.array([1e6]), np.array([0.0]), np.array([0.0]), 10.0,
                    params)
    assert p[0] == 0.0 and v[0] == pytest.approx(params.accel_max * params.dt)
    path = LanePath.of_baseline(np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]))
    assert path.end == 20.0  # nuPlan's InterpolatedPath drops a baseline's last point


def test_follower_stops_behind_the_stopped_ego_where_the_log_drives_into_it(scenario_patch):
    scene = make_scene([Agent("follower", -25.0, 0.0, vx=6.0)], ego_speed=6.0)
    reactive, logged = _observations(scene, scenario_patch, np.zeros((1, 8, 3)))
    front = reactive.boxes[0, :, 0, 0] + reactive.boxes[0, :, 0, 3] / 2
    assert reactive.valid[0, :, 0].all()
    assert (front < -EGO_REAR_LENGTH).all()  # never reaches the ego's rear bumper
    assert np.all(np.diff(reactive.boxes[0, :, 0, 0]) >= -1e-9)  # moves along its lane only
    steps = np.diff(reactive.boxes[0, :, 0, 0])
    assert steps[-1] < 0.5 * steps[0]  # braking for the ego (the log keeps 0.6 m a step)
    logged_front = logged.boxes[:, 0, 0] + logged.boxes[:, 0, 3] / 2
    assert logged_front[-1] > -EGO_REAR_LENGTH  # the log replay overlaps the stopped ego


def test_each_candidate_gets_its_own_rollout(scenario_patch):
    scene = make_scene([Agent("follower", -25.0, 0.0, vx=6.0)], ego_speed=6.0)
    reactive, _ = _observations(scene, scenario_patch, np.stack([np.zeros((8, 3)), straight(8.0)]))
    stopped, driving = reactive.boxes[0, :, 0, 0], reactive.boxes[1, :, 0, 0]
    assert stopped[0] == driving[0]
    assert driving[-1] > stopped[-1] + 1.0  # behind a driving ego it keeps going
    context = scoring_context_from_patches(scene, scenario_patch, config=REACTIVE)
    together = score_plan(context, {"stop": np.zeros((8, 3)), "go": straight(8.0)})
    for name, poses in (("stop", np.zeros((8, 3))), ("go", straight(8.0))):
        alone = score_plan(context, {name: poses})
        assert _plain(together.row(name)) == _plain(alone.row(name))


def test_parked_vehicles_stay_and_moving_vehicles_off_the_map_vanish(scenario_patch):
    scene = make_scene([Agent("parked", 5.0, -20.0), Agent("offmap", 10.0, -20.0, vx=5.0),
                        Agent("pedestrian", 10.0, -25.0, vx=1.0, length=0.5, width=0.5, name="pedestrian")],
                       ego_speed=5.0)
    reactive, logged = _observations(scene, scenario_patch, straight(5.0)[None])
    parked, offmap, pedestrian = (reactive.track_tokens.index(t) for t in ("parked", "offmap", "pedestrian"))
    assert reactive.valid[0, :, parked].all()
    assert np.array_equal(reactive.boxes[0, :, parked], np.repeat(reactive.boxes[0, :1, parked], 41, axis=0))
    assert reactive.valid[0, 0, offmap] and not reactive.valid[0, 1:, offmap].any()
    np.testing.assert_array_equal(reactive.boxes[0, :, pedestrian], logged.boxes[:, pedestrian])  # log replay


def test_red_lights_are_ignored(scenario_patch):
    scene = make_scene([Agent("car", 10.0, 0.0, vx=8.0)], ego_speed=8.0)
    red = Scene(scene.metadata, [dataclasses.replace(f, traffic_lights=[("500", True)]) for f in scene.frames])
    plain, _ = _observations(scene, scenario_patch, straight(8.0)[None])
    with_red, _ = _observations(red, scenario_patch, straight(8.0)[None])
    np.testing.assert_array_equal(plain.boxes, with_red.boxes)


def test_reactive_and_log_replay_differ_where_the_agent_brakes_for_its_lane_end(scenario_patch):
    # The agent ahead drives away at the ego's speed in the log; under IDM (no traffic lights, so no route beyond
    # its lane) it brakes for the end of lane 101 at x = 40 and the ego runs into it.
    scene = make_scene([Agent("ahead", 15.0, 0.0, vx=10.0)], ego_speed=10.0)
    logged = score_plan(scoring_context_from_patches(scene, scenario_patch, config=LOG_REPLAY),
                        {"go": straight(10.0)}).row("go")
    reactive = score_plan(scoring_context_from_patches(scene, scenario_patch, config=REACTIVE),
                          {"go": straight(10.0)})
    assert logged["nc"] == 1.0
    assert reactive.row("go")["nc"] == 0.0
    assert reactive.scores.nc_track[0] == "ahead"


def test_log_replay_is_unchanged_by_the_option(scenario_patch):
    scene = make_scene([Agent("ahead", 15.0, 0.0, vx=2.0), Agent("behind", -20.0, 0.0, vx=9.0)], ego_speed=8.0)
    explicit = dataclasses.replace(LOG_REPLAY, traffic="log_replay")
    a = score_plan(scoring_context_from_patches(scene, scenario_patch, config=LOG_REPLAY), {"go": straight(8.0)})
    b = score_plan(scoring_context_from_patches(scene, scenario_patch, config=explicit), {"go": straight(8.0)})
    assert _plain(a.row("go")) == _plain(b.row("go"))
    assert scoring_context_from_patches(scene, scenario_patch, config=LOG_REPLAY).scene_context.reactive is None
