"""Hand-built PDM cases on a real GPKG map (tests/metrics/scenario.py), each with its exact expected score.

Geometry used below (ego frame): Pacifica box from x - 1.127 to x + 4.049 around the rear axle, half width 1.1485;
GT vehicles are 4.5 m x 2.0 m; the road's right edge is y = -5.25, the oncoming roadblock spans y in [1.75, 8.75].
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from goalflow_core.data.map_types import MapPatch
from goalflow_core.errors import InvalidParameter
from goalflow_core.metrics import (
    OUTCOME_COLLISION,
    OUTCOME_OFF_ROAD,
    OUTCOME_OTHER,
    OUTCOME_SAFE,
    MetricsConfig,
    SceneContext,
    TrajectoryMetrics,
    scene_context_from_scene,
    score_trajectories,
)
from goalflow_core.metrics.pdm import rectangles_intersect
from goalflow_core.metrics.route import CENTERLINE_ROUTE_LANES
from tests.metrics.scenario import Agent, make_scene, straight

INTERPOLATED = MetricsConfig(state_mode="interpolated")  # the hand-computed geometry below is of unsimulated poses


def _score(trajectories: np.ndarray, ctx: SceneContext, **kwargs: float) -> TrajectoryMetrics:
    return score_trajectories(trajectories, ctx, INTERPOLATED, **kwargs)


def _context(patch: MapPatch, agents: list[Agent], ego_speed: float) -> SceneContext:
    return scene_context_from_scene(make_scene(agents, ego_speed), patch)


@pytest.mark.parametrize("state_mode", ["interpolated", "lqr_bicycle"])
def test_straight_on_the_road_scores_one_everywhere(scenario_patch: MapPatch, state_mode: str) -> None:
    ctx = _context(scenario_patch, [], 10.0)
    m = score_trajectories(straight(10.0)[None], ctx, MetricsConfig(state_mode=state_mode))
    assert m.state_mode == state_mode and m.version == "v1.1"
    for name in ("nc", "dac", "dac_last_point", "ddc", "ttc", "ep", "comfort", "pdms"):
        assert getattr(m, name).tolist() == [1.0], name
    np.testing.assert_allclose(m.ep_raw_m, [40.0], atol=1e-6)
    assert m.outcome.tolist() == [OUTCOME_SAFE]
    assert [m.nc_step.tolist(), m.dac_step.tolist(), m.ttc_step.tolist(), m.comfort_step.tolist()] == [[-1]] * 4
    assert not m.oncoming.any() and not m.non_drivable.any()
    assert m.centerline == CENTERLINE_ROUTE_LANES
    assert ctx.centerline.lane_ids == ("101", "500", "301")
    assert m.why_failed(0).startswith("no failing sub-metric")


def test_drift_off_the_road_fails_dac_at_the_step_the_corner_leaves(scenario_patch: MapPatch) -> None:
    # y = -1.5 t: the right corners (y - 1.1485) pass the edge -5.25 after t = 2.734 s -> step 28.
    m = _score(straight(10.0, lateral_speed=-1.5)[None], _context(scenario_patch, [], 10.0))
    assert m.dac.tolist() == [0.0] and m.dac_step.tolist() == [28]
    assert m.dac_last_point.tolist() == [0.0]
    assert m.nc.tolist() == [1.0] and m.pdms.tolist() == [0.0]
    assert m.outcome.tolist() == [OUTCOME_OFF_ROAD]
    assert m.non_drivable[0, 27] == np.False_ and m.non_drivable[0, 28] == np.True_
    assert m.why_failed(0).startswith("DAC=0 at step 28 (2.8 s)")
    row = m.row(0)
    assert row["dac"] == 0.0 and row["dac_step"] == 28 and row["outcome"] == OUTCOME_OFF_ROAD
    assert row["version"] == "v1.1" and row["state_mode"] == "interpolated" and row["nc_step"] == -1


def test_corner_cut_off_road_and_back_fails_dac_but_not_goalflows_last_point_dac(scenario_patch: MapPatch) -> None:
    # Between 1.5 s (y = -4) and 2.0 s (y = -4.5) the right corners pass -5.25 once y < -4.1015: t > 1.6015 -> 17.
    traj = straight(10.0)
    traj[:, 1] = [-1.0, -2.5, -4.0, -4.5, -4.0, -2.5, -1.0, 0.0]
    m = _score(traj[None], _context(scenario_patch, [], 10.0))
    assert m.dac.tolist() == [0.0] and m.dac_step.tolist() == [17]
    assert m.dac_last_point.tolist() == [1.0]
    assert m.pdms.tolist() == [0.0] and m.outcome.tolist() == [OUTCOME_OFF_ROAD]


def test_running_into_a_stopped_car_is_an_at_fault_collision(scenario_patch: MapPatch) -> None:
    # Car rear at 20 - 2.25 = 17.75; ego front 4.049 + 10 t reaches it after 1.37 s -> step 14. TTC sees it at
    # step 5 already: pushed 0.9 s ahead the front is at 4.049 + 5 + 9 = 18.05.
    m = _score(straight(10.0)[None], _context(scenario_patch, [Agent("parked", 20.0, 0.0)], 10.0))
    assert m.nc.tolist() == [0.0] and m.nc_step.tolist() == [14]
    assert m.nc_collision_type.tolist() == ["stopped_track"] and m.nc_track.tolist() == ["parked"]
    assert m.ttc.tolist() == [0.0] and m.ttc_step.tolist() == [5]
    assert m.pdms.tolist() == [0.0] and m.outcome.tolist() == [OUTCOME_COLLISION]
    why = m.why_failed(0)
    assert why.startswith("TTC=0 at step 5 (0.5 s)") and "NC=0 at step 14 (1.4 s)" in why


def test_static_object_collision_scores_half(scenario_patch: MapPatch) -> None:
    cone = Agent("cone", 20.0, 0.0, length=0.5, width=0.5, name="traffic_cone")
    m = _score(straight(10.0)[None], _context(scenario_patch, [cone], 10.0))
    # Cone rear at 19.75: the ego front (4.049 + 10 t) reaches it after 1.57 s -> step 16; value 0.5.
    assert m.nc.tolist() == [0.5] and m.nc_step.tolist() == [16]
    assert m.nc_collision_type.tolist() == ["stopped_track"]
    # TTC fails too; the only candidate's progress x 0.5 is the EP reference (EP 1): 0.5 * (0 + 5 + 2) / 12.
    assert m.ttc.tolist() == [0.0] and m.ep.tolist() == [1.0]
    assert m.pdms.tolist() == [pytest.approx(0.5 * 7 / 12)]


def test_catching_up_with_a_slower_car_is_an_active_front_collision(scenario_patch: MapPatch) -> None:
    # Car rear at 9.75 + 2 t, ego front 4.049 + 10 t: contact after 0.713 s -> step 8.
    m = _score(straight(10.0)[None], _context(scenario_patch, [Agent("slow", 12.0, 0.0, vx=2.0)], 10.0))
    assert m.nc.tolist() == [0.0] and m.nc_step.tolist() == [8]
    assert m.nc_collision_type.tolist() == ["active_front"]


def test_rear_ended_by_a_faster_car_is_not_at_fault(scenario_patch: MapPatch) -> None:
    # Car front -5.75 + 10 t meets the ego rear -1.127 + 5 t after 0.925 s (step 10) with the car centre behind
    # the rear axle (bearing 180 deg): ACTIVE_REAR, not at fault, NC 1.
    # NAVSIM's TTC compares the *future* car centre with the *current* rear axle: at step 1 the ego pushed 0.9 s
    # ahead (rear at 3.873) meets the car at 1.0 s (front 4.25, centre 2.0 ahead of the rear axle at 0.5) -> TTC 0.
    m = _score(straight(5.0)[None], _context(scenario_patch, [Agent("fast", -8.0, 0.0, vx=10.0)], 5.0))
    assert m.nc.tolist() == [1.0] and m.nc_step.tolist() == [-1]
    assert m.ttc.tolist() == [0.0] and m.ttc_step.tolist() == [1]
    assert m.ep.tolist() == [1.0] and m.comfort.tolist() == [1.0]
    assert m.pdms.tolist() == [pytest.approx(7 / 12)]
    assert m.outcome.tolist() == [OUTCOME_OTHER]


def test_standing_ego_has_no_progress_but_is_comfortable(scenario_patch: MapPatch) -> None:
    # A car runs into the standing ego from behind at step 8: STOPPED_EGO, not at fault.
    ctx = _context(scenario_patch, [Agent("rear", -7.0, 0.0, vx=5.0)], 0.0)
    standing = np.zeros((8, 3))
    m = _score(np.stack([standing, straight(8.0)]), ctx, reference_progress_m=32.0)
    assert m.ep[0] == 0.0 and m.ep_raw_m[0] == 0.0
    assert m.comfort[0] == 1.0 and m.nc[0] == 1.0 and m.ttc[0] == 1.0 and m.dac[0] == 1.0
    assert m.pdms[0] == pytest.approx(7 / 12)
    assert m.outcome[0] == OUTCOME_SAFE
    # Without a reference, PDM's normalisation gives EP 1 (the best progress, its own, is <= 5 m).
    alone = _score(standing[None], ctx)
    assert alone.ep.tolist() == [1.0]
    assert "PDM-Closed" in m.ep_reference and "no reference" in alone.ep_reference


def test_zig_zag_fails_comfort_on_yaw(scenario_patch: MapPatch) -> None:
    # Headings alternate +-0.4 every 0.5 s: on a straight stretch the 5-point yaw-rate fit is exactly the slope
    # 1.6 rad/s (> 0.95); the cubic 5-point yaw acceleration at step 4 is -0.48 / 0.07 rad/s^2 (> 1.93).
    traj = straight(10.0)
    traj[:, 1] = 0.5 * np.array([1, -1, 1, -1, 1, -1, 1, -1])
    traj[:, 2] = 0.4 * np.array([1, -1, 1, -1, 1, -1, 1, -1])
    m = _score(traj[None], _context(scenario_patch, [], 10.0))
    checks = dict(zip(("lon_acceleration", "lat_acceleration", "jerk", "lon_jerk", "yaw_acceleration", "yaw_rate"),
                      m.comfort_checks[0].tolist(), strict=True))
    assert checks["yaw_rate"] is False and checks["yaw_acceleration"] is False
    assert checks["lat_acceleration"] is True
    assert m.comfort.tolist() == [0.0] and m.comfort_step.tolist() == [4]
    assert m.nc.tolist() == [1.0] and m.dac.tolist() == [1.0] and m.ttc.tolist() == [1.0]
    assert m.pdms.tolist() == [pytest.approx(10 / 12)]
    assert m.why_failed(0).startswith("comfort=0 from step 4 (0.4 s)")


def test_near_miss_fails_ttc_only(scenario_patch: MapPatch) -> None:
    # Lead car at 15 m doing 8 m/s; ego 10 m/s. The gap closes at 2 m/s and would reach 0 after 4.35 s: no
    # collision within 4 s, but pushed 0.9 s ahead the ego meets it from step 35 (t + 0.9 >= 4.35).
    m = _score(straight(10.0)[None], _context(scenario_patch, [Agent("lead", 15.0, 0.0, vx=8.0)], 10.0))
    assert m.nc.tolist() == [1.0]
    assert m.ttc.tolist() == [0.0] and m.ttc_step.tolist() == [35] and m.ttc_track.tolist() == ["lead"]
    assert m.pdms.tolist() == [pytest.approx(7 / 12)]
    assert m.outcome.tolist() == [OUTCOME_OTHER]


def test_driving_against_traffic_scores_ddc_and_only_v1_0_multiplies_it(scenario_patch: MapPatch) -> None:
    # y = 1.5 t: the centre leaves the route lanes (y > 1.75) at step 12 and moves 1.011 m per step: a full
    # 1 s window (11 steps) holds 11.1 m >= 6 m -> DDC 0. The footprint stays on the drivable oncoming roadblock.
    ctx = _context(scenario_patch, [], 10.0)
    traj = straight(10.0, lateral_speed=1.5)[None]
    v11 = _score(traj, ctx)
    assert v11.ddc.tolist() == [0.0] and v11.dac.tolist() == [1.0]
    assert not v11.oncoming[0, 11] and v11.oncoming[0, 12]
    assert v11.pdms.tolist() == [1.0] and v11.version == "v1.1"
    v10 = score_trajectories(traj, ctx, MetricsConfig(version="v1.0", state_mode="interpolated"))
    assert v10.pdms.tolist() == [0.0] and v10.outcome.tolist() == [OUTCOME_OTHER]
    assert v10.why_failed(0).startswith("DDC=0")
    # GoalFlow's v1.0 window slices the candidate axis: alone, a candidate only sums single 0.1 s steps (1.01 m).
    bug = score_trajectories(traj, ctx, MetricsConfig(version="v1.0", ddc_variant="goalflow_v1.0_bug",
                                                      state_mode="interpolated"))
    assert bug.ddc.tolist() == [1.0]


def test_slow_oncoming_drift_scores_ddc_half(scenario_patch: MapPatch) -> None:
    # 4 m/s with y = t: 0.412 m per step, 11 steps = 4.5 m in a 1 s window -> 0.5.
    m = _score(straight(4.0, lateral_speed=1.0)[None], _context(scenario_patch, [], 4.0))
    assert m.ddc.tolist() == [0.5]


def test_progress_is_normalised_pairwise_by_the_reference(scenario_patch: MapPatch) -> None:
    ctx = _context(scenario_patch, [], 10.0)
    batch = np.stack([straight(10.0), straight(5.0), straight(10.0, lateral_speed=-1.5)])
    m = _score(batch, ctx, reference_progress_m=40.0)
    # Raw progress 40, 20, 40 m; the off-road one has multiplier 0 and gets EP 0.
    np.testing.assert_allclose(m.ep_raw_m, [40.0, 20.0, 40.0], atol=1e-6)
    np.testing.assert_allclose(m.ep, [1.0, 0.5, 0.0], atol=1e-6)
    # A reference ahead of every row scales them all; a trajectory beyond the reference is its own normaliser.
    np.testing.assert_allclose(_score(batch, ctx, reference_progress_m=80.0).ep, [0.5, 0.25, 0.0],
                               atol=1e-6)
    np.testing.assert_allclose(_score(batch, ctx, reference_progress_m=10.0).ep, [1.0, 1.0, 0.0])
    # Rows are independent: each scored alone gets the numbers it got in the batch (NAVSIM scores one at a time).
    for i in range(len(batch)):
        alone = _score(batch[i:i + 1], ctx, reference_progress_m=40.0)
        assert alone.row(0) == m.row(i)
    # Halving the logged 10 m/s at once breaks the longitudinal acceleration bound.
    assert m.comfort.tolist() == [1.0, 0.0, 1.0]
    assert m.outcome.tolist() == [OUTCOME_SAFE, OUTCOME_OTHER, OUTCOME_OFF_ROAD]


def test_navsim_v1_1_with_simulated_states_is_the_default() -> None:
    config = MetricsConfig()
    assert (config.version, config.state_mode, config.progress_distance_threshold) == ("v1.1", "lqr_bicycle", 5.0)


def test_bad_inputs_raise_clear_errors(scenario_patch: MapPatch) -> None:
    ctx = _context(scenario_patch, [], 10.0)
    with pytest.raises(InvalidParameter, match="trajectories must be"):
        _score(np.zeros((4, 8)), ctx)
    with pytest.raises(InvalidParameter, match="version"):
        MetricsConfig(version="v2")
    with pytest.raises(InvalidParameter, match="state_mode"):
        MetricsConfig(state_mode="replay")


def test_separating_axis_test_agrees_with_shapely() -> None:
    rng = np.random.default_rng(3)
    n = 2000
    ca, cb = rng.uniform(-4, 4, (n, 2)), rng.uniform(-4, 4, (n, 2))
    ha, hb = rng.uniform(0.2, 3, (n, 2)), rng.uniform(0.2, 3, (n, 2))
    ya, yb = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)

    def polys(c: np.ndarray, h: np.ndarray, y: np.ndarray) -> np.ndarray:
        local = np.stack([h * [1, 1], h * [-1, 1], h * [-1, -1], h * [1, -1]], axis=1)
        rot = np.stack([np.stack([np.cos(y), -np.sin(y)], -1), np.stack([np.sin(y), np.cos(y)], -1)], axis=1)
        return shapely.polygons(np.einsum("nij,nkj->nki", rot, local) + c[:, None])

    expected = shapely.intersects(polys(ca, ha, ya), polys(cb, hb, yb))
    got = rectangles_intersect(ca, ha, ya, cb, hb, yb)
    assert expected.any() and (~expected).any()
    np.testing.assert_array_equal(got, expected)


def test_map_without_lanes_scores_with_the_ego_axis_as_ep_reference() -> None:
    from shapely.geometry import box

    from goalflow_core.data.types import Annotations
    from goalflow_core.metrics import build_observation, build_scene_context
    from goalflow_core.metrics.route import CENTERLINE_EGO_AXIS

    patch = MapPatch(location="x", radius=50.0, carparks={"1": box(-10, -20, 60, 20)},
                     drivable_area=box(-10, -20, 60, 20))
    ctx = build_scene_context(patch, build_observation(np.zeros(1), [Annotations.empty()]), np.array([10.0, 0.0]),
                              np.zeros(2))
    m = _score(straight(10.0)[None], ctx)
    assert m.centerline == CENTERLINE_EGO_AXIS
    np.testing.assert_allclose(m.ep_raw_m, [40.0])
    # No lane polygons: every state counts as oncoming (as in NAVSIM), which only DDC reads.
    assert m.oncoming.all() and m.ddc.tolist() == [0.0] and m.pdms.tolist() == [1.0]


def test_broad_phase_finds_exactly_the_brute_force_pairs() -> None:
    from goalflow_core.metrics.pdm import EGO_BOUNDING_RADIUS, _close_pairs

    rng = np.random.default_rng(5)
    ego = rng.uniform(-30, 30, (20, 41, 2))
    agents = rng.uniform(-60, 60, (41, 30, 2))
    agents[rng.random((41, 30)) < 0.2] = np.nan  # absent tracks
    radii = rng.uniform(0.3, 3.0, 30)
    mask = rng.random((20, 41)) < 0.7
    mask[:, 5] = False  # a time with every state masked
    dist = np.linalg.norm(ego[:, :, None] - agents[None], axis=-1)
    with np.errstate(invalid="ignore"):
        expected = np.nonzero((dist <= EGO_BOUNDING_RADIUS + radii + 0.01) & mask[:, :, None])
    got = _close_pairs(ego, agents, radii, mask)
    assert len(expected[0]) > 50
    for g, e in zip(got, expected, strict=True):
        np.testing.assert_array_equal(g, e)


def test_a_row_scores_the_same_in_any_batch_under_the_default_scoring(scenario_patch: MapPatch) -> None:
    # Every stage is row-wise (no batched BLAS/LAPACK products, whose rounding can depend on the batch size), so a
    # trajectory's scores are bit-identical alone and among 300 others; the LQR default simulates each row.
    rng = np.random.default_rng(4)
    ctx = _context(scenario_patch, [Agent("lead", 25.0, 0.0, vx=6.0), Agent("oncoming", 60.0, 5.25, vx=-8.0)], 9.0)
    batch = np.stack([straight(rng.uniform(2.0, 14.0), lateral_speed=rng.uniform(-1.5, 1.5)) for _ in range(300)])
    batch[:, :, 2] += rng.normal(0.0, 0.05, (300, 8))
    scored = score_trajectories(batch, ctx, reference_progress_m=30.0)
    assert len(set(scored.outcome)) > 1  # the batch mixes outcomes
    for i in (0, 7, 150, 299):
        alone = score_trajectories(batch[i:i + 1], ctx, reference_progress_m=30.0)
        assert alone.row(0) == scored.row(i), i
        np.testing.assert_array_equal(alone.states.poses[0], scored.states.poses[i])
