"""PDM-Closed (metrics.pdm_closed, metrics.lane_graph) on small hand-built MapPatch objects with known lane graphs.

Frames: the ego rear axle is the origin, heading 0 (x forward, y left). Baselines are sampled every 0.5 m, as
nuPlan's are dense: PDM's driving corridor is built from the path's vertices only.
"""

from __future__ import annotations

import random
from collections import deque

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from goalflow_core.data.map_types import LaneElement, MapPatch
from goalflow_core.data.types import Annotations
from goalflow_core.errors import MapError
from goalflow_core.geometry import EGO_FRONT_LENGTH, EGO_LENGTH
from goalflow_core.metrics import lane_graph as lg
from goalflow_core.metrics import pdm_closed as pc

SPEED_LIMIT = 10.0


def _lane(lane_id: str, roadblock: str, points: list[tuple[float, float]], speed: float = SPEED_LIMIT,
          incoming: str = "", outgoing: str = "", width: float = 3.5) -> LaneElement:
    line = LineString(points).segmentize(0.5)
    return LaneElement(id=lane_id, roadblock_id=roadblock, polygon=line.buffer(width / 2, cap_style="flat"),
                       baseline=line, is_connector=bool(incoming or outgoing), incoming_lane_id=incoming,
                       outgoing_lane_id=outgoing, speed_limit_mps=speed)


def _patch(lanes: list[LaneElement], route: tuple[str, ...]) -> MapPatch:
    """Roadblock polygons = union of their lanes; each roadblock connector lies in an intersection of its shape
    (DAC counts roadblocks, intersections and car parks); edges derived from the lane connectors (nuPlan's)."""
    by_id = {lane.id: lane for lane in lanes}
    groups: dict[str, list[LaneElement]] = {}
    for lane in lanes:
        groups.setdefault(lane.roadblock_id, []).append(lane)
    connector_blocks = {lane.roadblock_id for lane in lanes if lane.is_connector}
    incoming: dict[str, list[str]] = {rid: [] for rid in groups}
    outgoing: dict[str, list[str]] = {rid: [] for rid in groups}
    for rid in connector_blocks:
        for lane in groups[rid]:
            src = by_id[lane.incoming_lane_id].roadblock_id if lane.incoming_lane_id in by_id else None
            dst = by_id[lane.outgoing_lane_id].roadblock_id if lane.outgoing_lane_id in by_id else None
            if src and src not in incoming[rid]:
                incoming[rid].append(src)
                outgoing[src].append(rid)
            if dst and dst not in outgoing[rid]:
                outgoing[rid].append(dst)
                incoming[dst].append(rid)
    polygons = {rid: shapely.union_all([lane.polygon for lane in group]) for rid, group in groups.items()}
    return MapPatch(
        location="test", radius=100.0,
        roadblocks={rid: p for rid, p in polygons.items() if rid not in connector_blocks},
        roadblock_connectors={rid: p for rid, p in polygons.items() if rid in connector_blocks},
        intersections={f"x{rid}": p for rid, p in polygons.items() if rid in connector_blocks},
        lanes=tuple(lanes), route_roadblock_ids=route,
        roadblock_edges={rid: (tuple(incoming[rid]), tuple(outgoing[rid])) for rid in groups},
    )


def _junction_patch(route: tuple[str, ...] = ("1", "900", "3")) -> MapPatch:
    """101 (roadblock 1, x -50..40) -> connectors 499 (long detour, 101 -> 302) and 500 (straight, 101 -> 301) in
    roadblock connector 900 -> roadblock 3 (301 at y 0, 302 at y -3.5, x 60..160); 401 (roadblock 4) is
    unconnected."""
    return _patch([
        _lane("101", "1", [(-50, 0), (40, 0)]),
        _lane("499", "900", [(40, 0), (50, -8), (60, -3.5)], incoming="101", outgoing="302"),
        _lane("500", "900", [(40, 0), (60, 0)], incoming="101", outgoing="301"),
        _lane("301", "3", [(60, 0), (160, 0)]),
        _lane("302", "3", [(60, -3.5), (160, -3.5)]),
        _lane("401", "4", [(200, 30), (300, 30)]),
    ], route)


def _chain_patch(route: tuple[str, ...]) -> MapPatch:
    """51 (roadblock 0, x -60..10, the ego's) -> connector 61 (block 800, x 10..20) -> 101 (roadblock 1, x 20..120)."""
    return _patch([
        _lane("51", "0", [(-60, 0), (10, 0)]),
        _lane("61", "800", [(10, 0), (20, 0)], incoming="51", outgoing="101"),
        _lane("101", "1", [(20, 0), (120, 0)]),
    ], route)


def _straight_patch() -> MapPatch:
    return _patch([_lane("101", "1", [(-50, 0), (300, 0)])], ("1",))


def _agents(*boxes: tuple[str, float, float, float]) -> Annotations:
    """Vehicles (token, x, y, vx) 4.5 x 2 m, heading 0."""
    return Annotations(np.array([[x, y, 0.8, 4.5, 2.0, 1.6, 0.0] for _, x, y, _ in boxes]).reshape(-1, 7),
                       np.array(["vehicle"] * len(boxes), dtype=object),
                       np.array([[vx, 0.0, 0.0] for *_, vx in boxes]).reshape(-1, 3),
                       [b[0] for b in boxes], [f"i{b[0]}" for b in boxes])


# --------------------------------------------------------------------------------------------- lane graph
def test_dijkstra_takes_the_shortest_lane_path_to_the_last_route_roadblock() -> None:
    graph = lg.lane_graph_of(_junction_patch())
    start = graph.lanes["101"]
    path, plan, found = lg.discrete_centerline(graph, ["1", "900", "3"], start)
    # 499 is queued first (fid order) but the straight connector is cheaper.
    assert found and [lane.id for lane in plan] == ["101", "500", "301"]
    assert path.length == pytest.approx(90 + 20 + 100)
    assert np.allclose(path.states[:, 1], 0.0) and np.allclose(path.states[:, 2], 0.0)


def test_dijkstra_returns_the_deepest_cheapest_path_when_the_target_is_unreachable() -> None:
    graph = lg.lane_graph_of(_junction_patch(("1", "900", "3", "4")))
    _, plan, found = lg.discrete_centerline(graph, ["1", "900", "3", "4"], graph.lanes["101"])
    # Depth 3 holds 301 and 302; 301 is cheaper. The cheaper, shallower 101 is not taken.
    assert not found and [lane.id for lane in plan] == ["101", "500", "301"]


def test_dijkstra_only_enters_route_lanes() -> None:
    graph = lg.lane_graph_of(_junction_patch())
    plan, found = lg.dijkstra_lanes(graph, graph.lanes["101"], ["101", "499", "302"], "3")
    assert found and [lane.id for lane in plan] == ["101", "499", "302"]


def test_route_correction_prepends_the_missing_roadblock_behind() -> None:
    graph = lg.lane_graph_of(_chain_patch(("1",)))
    assert lg.correct_route(graph, ["1"]) == ["0", "800", "1"]
    # The backward search too shallow: the forward search from the ego's roadblock finds the route instead.
    assert lg.correct_route(graph, ["1"], search_depth_backward=1) == ["0", "800", "1"]


def test_route_correction_fills_a_gap_between_unlinked_roadblocks() -> None:
    graph = lg.lane_graph_of(_chain_patch(("0", "1")))
    assert lg.correct_route(graph, ["0", "1"]) == ["0", "800", "1"]
    assert lg.correct_route(graph, ["0", "800", "1"]) == ["0", "800", "1"]


def test_route_correction_cuts_a_loop_at_a_repeated_junction() -> None:
    patch = _junction_patch()
    second = shapely.box(45, -2, 55, 2)  # a connector overlapping 900 by 40 m^2
    patch = MapPatch(location="t", radius=100.0, roadblocks=patch.roadblocks,
                     roadblock_connectors={**patch.roadblock_connectors, "901": second}, lanes=patch.lanes,
                     route_roadblock_ids=patch.route_roadblock_ids, roadblock_edges=patch.roadblock_edges)
    graph = lg.lane_graph_of(patch)
    assert lg.remove_route_loops(graph, ["1", "900", "3", "901", "4"]) == ["1", "900", "3"]


def _reference_bfs(edges, start, targets, max_depth, forward):
    """The reference's queue-based BFS, written out (every walk expanded, parents keyed by (id, depth))."""
    side = 1 if forward else 0
    queue = deque([start, None])
    parent = {(start, 1): None}
    depth = 1
    while queue:
        node = queue.popleft()
        if depth > max_depth:
            break
        if node is None:
            depth += 1
            queue.append(None)
            if queue[0] is None:
                break
            continue
        if node in targets:
            path, d = [node], depth
            while parent[(path[-1], d)] is not None:
                path.append(parent[(path[-1], d)])
                d -= 1
            return (path[::-1] if forward else path), True
        for nxt in edges.get(node, ((), ()))[side]:
            queue.append(nxt)
            parent[(nxt, depth + 1)] = node
    return [], False


def test_bfs_equals_the_reference_walk_expansion_on_random_graphs() -> None:
    rng = random.Random(0)
    for _ in range(300):
        nodes = [str(i) for i in range(rng.randint(2, 8))]
        out = {n: tuple(rng.sample(nodes, rng.randint(0, min(3, len(nodes))))) for n in nodes}
        inc = {n: tuple(m for m in nodes for _ in range(out[m].count(n))) for n in nodes}
        edges = {n: (inc[n], out[n]) for n in nodes}
        start = rng.choice(nodes)
        targets = rng.sample(nodes, rng.randint(1, 2))
        depth = rng.randint(1, 6)
        forward = rng.random() < 0.5
        assert lg.bfs_roadblocks(edges, start, targets, depth, forward) == \
            _reference_bfs(edges, start, set(targets), depth, forward)


def test_starting_lane_is_the_route_lane_under_the_rear_axle_else_the_nearest() -> None:
    graph = lg.lane_graph_of(_junction_patch())
    lanes = lg.route_lanes(graph, ["1", "900", "3"])
    footprint = pc._ego_box(np.zeros(3))
    assert lg.starting_lane(lanes, np.zeros(3), np.array([1.461, 0.0]), footprint).id == "101"
    # Ego 6 m left of every lane: the lane nearest to its footprint.
    pose = np.array([50.0, 6.0, 0.0])
    assert lg.starting_lane(lanes, pose, pose[:2] + [1.461, 0], pc._ego_box(pose)).id == "500"


def test_discrete_path_interpolates_by_arc_length_with_heading() -> None:
    path = lg.DiscretePath.from_states(lg.discrete_path_of(LineString([(0, 0), (10, 0), (10, 10)])))
    assert path.length == pytest.approx(20.0)
    # A vertex's heading points to the next vertex, so the corner (10, 0) already heads pi/2 (nuPlan's discrete
    # path) and the heading turns over the first segment.
    assert np.allclose(path.interpolate([5.0, 15.0, 50.0]),
                       [[5, 0, np.pi / 4], [10, 5, np.pi / 2], [10, 10, np.pi / 2]])
    left = path.parallel(1.0)
    assert np.allclose(left.states[0], [0, 1, 0])


# --------------------------------------------------------------------------------------------- the planner
def _free_speeds(poses: np.ndarray) -> np.ndarray:
    """IDM speeds v[0..39] from unrolled straight-line poses (progress' = progress + dt * v)."""
    return np.diff(poses[:, 0]) / 0.1


def test_empty_road_follows_the_centerline_up_to_the_speed_limit() -> None:
    ego_speed = 8.0
    ref = pc.pdm_closed_reference(_straight_patch(), _agents(), np.array([ego_speed, 0.0]), np.zeros(2))
    assert ref.poses.shape == (41, 3) and ref.states.poses.shape == (1, 41, 3)
    assert ref.centerline.description == pc.CENTERLINE_PDM_CLOSED and ref.centerline.lane_ids == ("101",)
    assert ref.route_roadblock_ids == ("1",) and ref.route_lane_ids == frozenset({"101"})
    assert ref.speed_limit_mps == SPEED_LIMIT and ref.target_speed_mps == SPEED_LIMIT
    assert ref.lateral_offset_m == 0.0
    assert np.allclose(ref.poses[:, 1:], 0.0, atol=1e-6)
    v = _free_speeds(ref.poses)
    # Step 1 sees the zero-initialised leader row (NAVSIM) and brakes at the 3 m/s^2 clip; then free-road IDM.
    assert v[0] == pytest.approx(ego_speed) and v[1] == pytest.approx(ego_speed - 0.3)
    # Free road: the leader is the path's end (350 m of path) with half the ego length as its rear.
    x, expected = 50.0 + 0.1 * ego_speed, [ego_speed - 0.3]
    for _ in range(38):
        s_star = 1.0 + 1.5 * expected[-1] + expected[-1] ** 2 / (2 * np.sqrt(1.5 * 3.0))
        accel = 1.5 * (1 - (expected[-1] / SPEED_LIMIT) ** 10 - (s_star / (350.0 - x - EGO_LENGTH / 2)) ** 2)
        x += 0.1 * expected[-1]
        expected.append(expected[-1] + 0.1 * accel)
    assert np.allclose(v[1:], expected, atol=1e-6)
    assert v[-1] > 0.97 * SPEED_LIMIT and v.max() <= SPEED_LIMIT
    # The simulated states follow the reference (LQR + bicycle) and start at the logged ego.
    assert np.allclose(ref.states.poses[0, 0], 0.0) and ref.states.velocity[0, 0, 0] == ego_speed
    assert abs(ref.states.poses[0, -1, 0] - ref.poses[-1, 0]) < 1.0


def test_a_missing_speed_limit_falls_back_to_15_mps() -> None:
    patch = _patch([_lane("101", "1", [(-50, 0), (300, 0)], speed=float("nan"))], ("1",))
    ref = pc.pdm_closed_reference(patch, _agents(), np.array([5.0, 0.0]), np.zeros(2))
    assert ref.speed_limit_mps is None
    assert np.allclose(np.unique(ref.proposal_target_speeds), 15.0 * np.array([0.2, 0.4, 0.6, 0.8, 1.0]))


def test_lateral_offsets_of_one_metre_exist_left_and_right() -> None:
    ref = pc.pdm_closed_reference(_straight_patch(), _agents(), np.array([5.0, 0.0]), np.zeros(2))
    assert ref.proposal_poses.shape == (15, 41, 3)
    assert list(ref.proposal_lateral_offsets) == [0.0] * 5 + [-1.0] * 5 + [1.0] * 5
    assert np.allclose(ref.proposal_poses[5:10, :, 1], -1.0) and np.allclose(ref.proposal_poses[10:, :, 1], 1.0)
    # Offset by 1 m, the 2.3 m wide ego leaves the 3.5 m road: DAC = 0, score 0.
    assert np.all(ref.proposal_scores[5:] == 0.0) and ref.proposal_index == 4


def test_a_stopped_lead_vehicle_makes_every_policy_stop_behind_it_with_the_min_gap() -> None:
    lead_x = 30.0
    objects = pc.forecast_objects(_agents(("lead", lead_x, 0.0, 0.0)))
    config = pc.PDMClosedConfig(proposal_num_poses=200)
    path = lg.DiscretePath.from_states(lg.discrete_path_of(_straight_patch().lanes[0].baseline))
    targets = SPEED_LIMIT * np.array(config.speed_limit_fractions)
    props = pc.unroll_proposals([path], [0.0], targets, 6.0, objects, [], config)
    gap = (lead_x - 4.5 / 2) - (props.poses[:, -1, 0] + EGO_FRONT_LENGTH)
    assert np.allclose(gap, config.min_gap_to_lead_agent_m, atol=0.1)
    assert np.all(np.abs(props.velocity[:, -1]) < 0.05)
    assert np.all(props.poses[:, :, 0] + EGO_FRONT_LENGTH < lead_x - 4.5 / 2)  # never touches it


def test_the_reference_stops_for_a_stopped_lead_and_not_on_a_free_road() -> None:
    ego = np.array([8.0, 0.0])
    blocked = pc.pdm_closed_reference(_straight_patch(), _agents(("lead", 30.0, 0.0, 0.0)), ego, np.zeros(2))
    free = pc.pdm_closed_reference(_straight_patch(), _agents(("far", 30.0, 40.0, 0.0)), ego, np.zeros(2))
    assert blocked.poses[-1, 0] + EGO_FRONT_LENGTH < 30.0 - 2.25
    assert free.poses[-1, 0] > 30.0 and free.target_speed_mps == SPEED_LIMIT
    assert blocked.proposal_scores.max() > 0.0  # a safe proposal exists


def test_a_moving_lead_is_followed_and_forecast_at_constant_velocity() -> None:
    objects = pc.forecast_objects(_agents(("lead", 20.0, 0.0, 5.0)))
    obs = pc.forecast_observation(objects)
    assert obs.boxes.shape == (51, 1, 7)
    # Sampled every 0.2 s, held for the odd steps.
    assert np.allclose(obs.boxes[:4, 0, 0], [20.0, 20.0, 21.0, 21.0]) and obs.boxes[-1, 0, 0] == pytest.approx(45.0)
    ref = pc.pdm_closed_reference(_straight_patch(), _agents(("lead", 20.0, 0.0, 5.0)), np.array([8.0, 0.0]),
                                  np.zeros(2))
    lead_rear = 20.0 - 2.25 + 5.0 * np.arange(41) * 0.1
    assert np.all(ref.poses[:, 0] + EGO_FRONT_LENGTH < lead_rear)


def test_an_agent_driving_backwards_is_forecast_along_its_velocity() -> None:
    boxes = _agents(("rev", 20.0, 0.0, -3.0))  # heading 0, moving towards -x
    objects = pc.forecast_objects(boxes)
    assert np.allclose(objects.velocity_xy, [[-3.0, 0.0]])


def test_a_red_light_on_the_route_stops_the_proposals_before_its_connector() -> None:
    ego = np.array([8.0, 0.0])
    lanes = [_lane("101", "1", [(-50, 0), (30, 0)]),
             _lane("500", "900", [(30, 0), (50, 0)], incoming="101", outgoing="301"),
             _lane("301", "3", [(50, 0), (200, 0)])]
    patch = _patch(lanes, ("1", "900", "3"))
    red = pc.pdm_closed_reference(patch, _agents(), ego, np.zeros(2), traffic_lights=[("500", True)])
    green = pc.pdm_closed_reference(patch, _agents(), ego, np.zeros(2), traffic_lights=[("500", False)])
    assert red.red_light_ids == ("500",) and green.red_light_ids == ()
    assert red.centerline.lane_ids == ("101", "500", "301")
    assert np.all(red.proposal_poses[:, :, 0] + EGO_FRONT_LENGTH < 30.0)
    assert green.poses[-1, 0] + EGO_FRONT_LENGTH > 30.0


def test_a_track_overlapping_the_ego_now_is_ignored() -> None:
    ref = pc.pdm_closed_reference(_straight_patch(), _agents(("touch", 1.0, 0.5, 0.0)), np.array([5.0, 0.0]),
                                  np.zeros(2))
    assert ref.ignored_track_tokens == ("touch",)
    assert ref.proposal_scores.max() > 0.0 and ref.poses[-1, 0] > 15.0


def test_route_correction_and_centerline_through_the_public_entry() -> None:
    ref = pc.pdm_closed_reference(_chain_patch(("1",)), _agents(), np.array([5.0, 0.0]), np.zeros(2))
    assert ref.route_roadblock_ids == ("0", "800", "1")
    assert ref.starting_lane_id == "51" and ref.centerline.lane_ids == ("51", "61", "101")
    assert ref.route_lane_ids == frozenset({"51", "61", "101"})


def test_no_lane_on_the_route_is_a_map_error() -> None:
    with pytest.raises(MapError):
        pc.pdm_closed_reference(MapPatch(location="t", radius=100.0), _agents(), np.zeros(2), np.zeros(2))


def test_the_scenario_scene_runs_end_to_end(scenario_patch: MapPatch) -> None:
    from tests.metrics.scenario import make_scene

    ref = pc.pdm_closed_reference_from_scene(make_scene([], 8.0), scenario_patch)
    assert ref.route_roadblock_ids == ("1", "900", "3")
    assert ref.centerline.lane_ids == ("101", "500", "301") and ref.poses.shape == (41, 3)
    assert ref.poses[-1, 0] > 30.0 and np.all(np.abs(ref.poses[:, 1]) < 1e-6)


def test_lane_successors_agree_with_the_map_patch_rule() -> None:
    patch = _junction_patch()
    graph = lg.lane_graph_of(patch)
    for lane in patch.lanes:
        assert set(graph.lane_successors[lane.id]) == {e.id for e in patch.outgoing_edges(lane.id)}
