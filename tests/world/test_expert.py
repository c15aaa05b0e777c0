"""The expert: OpenScene's driving command, future poses inside the drivable area, plausible dynamics."""

from __future__ import annotations

import pickle

import numpy as np
import shapely

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.data.types import DrivingCommand
from goalflow_core.geometry import box_corners_2d, ego_corners, global_to_local, local_to_global, yaw_from_quaternion
from goalflow_core.metrics.states import compute_states
from goalflow_core.world import polyline as pl
from goalflow_core.world.expert import ExpertDriver, driving_command, pdm_path_interpolate, plan_route
from goalflow_core.world.generate import GenerationConfig, plan_dataset, setup_scenario, simulate
from goalflow_core.world.layouts import Layout, build_layout
from goalflow_core.world.traffic import SignalPlan
from tests.world.conftest import WorldSplit


def _command_from_map(patch, ego_xy_local: np.ndarray) -> DrivingCommand:  # noqa: ANN001
    """OpenScene's rule recomputed from the map as the reader returns it (an independent implementation)."""
    route = set(patch.route_roadblock_ids)
    lanes = {lane.id: lane for lane in patch.lanes if lane.roadblock_id in route}
    point = shapely.Point(*ego_xy_local)
    current = next((lane for lane in lanes.values() if lane.polygon.contains(point)), None)
    if current is None:
        current = min(lanes.values(), key=lambda lane: lane.polygon.distance(point))
    order = {rb: i for i, rb in enumerate(patch.route_roadblock_ids)}
    chain = [current]
    while True:
        last = chain[-1]
        if last.is_connector:
            nxt = [lanes[last.outgoing_lane_id]] if last.outgoing_lane_id in lanes else []
        else:
            nxt = [c for c in lanes.values() if c.is_connector and c.incoming_lane_id == last.id]
        nxt = [n for n in nxt if order[n.roadblock_id] >= order[chain[-1].roadblock_id]]
        if not nxt:
            break
        chain.append(nxt[0])
    line = np.concatenate([np.asarray(lane.baseline.coords) for lane in chain])
    cum = pl.cumulative_length(line)
    s, _ = pl.project(line, cum, ego_xy_local[None])
    a, b = pdm_path_interpolate(line, cum, np.array([s[0], s[0] + 20.0]))
    y = global_to_local(b, a)[1]
    return DrivingCommand.LEFT if y >= 2 else DrivingCommand.RIGHT if y <= -2 else DrivingCommand.STRAIGHT


def test_command_matches_the_route_read_back_from_the_map(world_split: WorldSplit) -> None:
    dataset = NavsimDataset(world_split.root, "demo", scene_filter=SceneFilter(1, 0, frame_interval=1),
                            use_index_cache=False)
    commands = []
    for token in dataset.tokens():
        scene = dataset.load_scene(token)
        frame = scene.current_frame
        patch = scene.map.query(frame.ego.pose_global, 80.0, frame.roadblock_ids)
        assert _command_from_map(patch, np.zeros(2)) == frame.ego.command
        commands.append(frame.ego.command)
    # Log 0 turns left at a junction: forward on the approach, then left; never right.
    assert commands[0] == DrivingCommand.STRAIGHT
    assert DrivingCommand.LEFT in commands and DrivingCommand.RIGHT not in commands
    first_left = commands.index(DrivingCommand.LEFT)
    assert all(c == DrivingCommand.LEFT for c in commands[first_left:first_left + 3])


def test_driving_command_on_synthetic_routes() -> None:
    layout = build_layout("cross", "x", np.array([0.0, 0.0]), 0.0, 1, 3)
    for turn, expected in (("left", DrivingCommand.LEFT), ("right", DrivingCommand.RIGHT),
                           ("straight", DrivingCommand.STRAIGHT)):
        start = next(lane for lane in sorted(layout.lanes.values(), key=lambda lane: lane.id)
                     if not lane.is_connector and any(layout.lanes[c].turn == turn for c in lane.successors))
        route = plan_route(layout, start.id, turn)
        pose = pl.interpolate_pose(start.centerline, start.cum, start.length - 3.0)
        assert DrivingCommand.from_one_hot(driving_command(layout, pose, route.roadblock_ids)) == expected
        far = pl.interpolate_pose(start.centerline, start.cum, 10.0)
        assert DrivingCommand.from_one_hot(driving_command(layout, far, route.roadblock_ids)) == \
            DrivingCommand.STRAIGHT
    assert DrivingCommand.from_one_hot(driving_command(layout, np.zeros(3), [])) == DrivingCommand.UNKNOWN


def test_future_ego_poses_stay_inside_the_drivable_area(world_split: WorldSplit) -> None:
    dataset = NavsimDataset(world_split.root, "demo", scene_filter=SceneFilter(4, 10, frame_interval=1),
                            use_index_cache=False)
    for token in dataset.tokens():
        scene = dataset.load_scene(token)
        current = scene.current_frame.ego.pose_global
        patch = scene.map.query(current, 80.0, scene.current_frame.roadblock_ids)
        drivable = patch.drivable_area.buffer(0.05)
        corners = ego_corners(scene.future_trajectory())  # (10, 4, 2), current ego frame
        assert shapely.contains_xy(drivable, corners[..., 0].ravel(), corners[..., 1].ravel()).all()
        # ...and the same poses in the global frame agree with the frames' own poses.
        future_global = local_to_global(scene.future_trajectory(), current)
        own = np.stack([f.ego.pose_global for f in scene.frames[scene.current_index + 1:]])
        np.testing.assert_allclose(future_global[:, :2], own[:, :2], atol=1e-6)


def test_ego_motion_is_smooth_and_consistent_with_its_speed(world_split: WorldSplit) -> None:
    path = world_split.root / "navsim_logs" / "demo" / f"{world_split.logs[0].log_name}.pkl"
    with open(path, "rb") as handle:
        frames = pickle.load(handle)
    xy = np.array([f["ego2global_translation"][:2] for f in frames])
    yaw = np.unwrap([yaw_from_quaternion(f["ego2global_rotation"]) for f in frames])
    v = np.array([f["ego_dynamic_state"][0] for f in frames])
    acc = np.array([f["ego_dynamic_state"][2:] for f in frames])
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    np.testing.assert_allclose(step, 0.25 * (v[:-1] + v[1:]), atol=0.35)  # trapezoid over 0.5 s
    assert (v >= 0).all() and v.max() < 14.0
    assert np.abs(acc[:, 0]).max() < 4.0 and np.abs(acc[:, 1]).max() < 3.0
    assert np.abs(np.diff(v)).max() / 0.5 < 4.0
    heading_of_motion = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
    moving = step > 0.5
    assert np.abs(np.angle(np.exp(1j * (heading_of_motion - yaw[:-1]))))[moving].max() < 0.35


def test_blocked_lane_and_nudge_scenarios_pass_the_obstacle_without_touching_it() -> None:
    config = GenerationConfig(n_logs=8, frames_per_log=20)
    _, logs = plan_dataset(config)
    for spec in (logs[1], logs[7]):  # parked car blocking the lane; van sticking into the lane
        layout = spec.layout.build()
        state = setup_scenario(layout, spec)
        obstacle = min((a for a in state.agents if a.path is None and a.kind in ("parked", "van")),
                       key=lambda a: np.hypot(*(a.pose[:2] - state.driver.pose()[:2])))
        snaps = simulate(state, 20)
        obstacle_poly = shapely.Polygon(box_corners_2d(obstacle.box()[None])[0])
        gaps = [shapely.Polygon(ego_corners(s.ego_pose)).distance(obstacle_poly) for s in snaps]
        assert min(gaps) > 0.3
        start, end = global_to_local(snaps[0].ego_pose, obstacle.pose), global_to_local(snaps[-1].ego_pose,
                                                                                       obstacle.pose)
        assert start[0] < 0 < end[0]  # behind it at the start, past it at the end
        assert snaps[-1].ego_speed > 3.0


def _lqr_tracked_corners(layout: Layout, start_lane: int, turn: str | None, s0: float, speed0: float,
                         seconds: float) -> np.ndarray:
    """Footprint corners (K, 41, 4, 2), global, of NAVSIM's LQR + bicycle states tracking the expert's logged 4-s
    future from each 2 Hz frame of a free drive (no traffic, no signals), started from the state the writer logs."""
    driver = ExpertDriver(layout, plan_route(layout, start_lane, turn), s0, speed0)
    states = []  # 10 Hz: pose, speed, accel, curvature
    for step in range(int(round(seconds * 10)) + 1):
        states.append((driver.pose().copy(), driver.state.speed, driver.state.accel, driver.curvature()))
        driver.step([], SignalPlan([]), step * 0.1, 0.1)
    out = []
    for i in range(0, len(states) - 40, 5):
        pose, speed, accel, kappa = states[i]
        future = np.stack([global_to_local(states[i + 5 * j][0], pose) for j in range(1, 9)])
        tracked = compute_states(future[None], np.array([speed, 0.0]), np.array([accel, speed ** 2 * kappa]),
                                 "lqr_bicycle")
        out.append(ego_corners(local_to_global(tracked.poses[0], pose)))
    return np.stack(out)


def test_turns_and_bends_stay_on_the_road_under_navsims_lqr_tracking() -> None:
    """From every frame of a drive through each junction right turn (the tightest corner) and along the curb lane of
    both bends, the logged future as NAVSIM's tracker drives it (zero initial steering: it lags the turn, then
    overshoots by up to ~1.3 m) keeps the whole footprint inside the drivable area. Before the 1 m shoulders and the
    ~11 m right-turn radius, the right turns left it by up to 1.6 m and the bends by 0.3 m."""
    drives = []
    for kind in ("tee", "cross"):
        layout = build_layout(kind, kind, np.array([664_000.0, 3_996_000.0]), 0.7, 100, 2)
        for lane in layout.lanes.values():
            if lane.is_connector and lane.turn == "right":
                entry = layout.lanes[lane.entry_lane_id]
                drives.append((f"{kind} right turn {lane.id}", layout, entry.id, "right", entry.length - 30.0, 8.0))
    for side in ("left", "right"):
        layout = build_layout("curve", "curve", np.array([664_000.0, 3_996_000.0]), 0.7, 100, 2, side)
        curb_lanes = [lane for lane in layout.entry_lanes() if lane.right_neighbor is None and lane.length > 300]
        drives.extend((f"{side} bend lane {lane.id}", layout, lane.id, None, 100.0, 11.0) for lane in curb_lanes)
    assert len(drives) == 2 + 4 + 2 * 2  # right turns of the tee and the cross; both directions of both bends
    for name, layout, start, turn, s0, speed0 in drives:
        corners = _lqr_tracked_corners(layout, start, turn, s0, speed0, 14.0)
        inside = shapely.contains_xy(layout.drivable_area, corners[..., 0], corners[..., 1])
        frame, step, _ = np.argwhere(~inside)[0] if not inside.all() else (None, None, None)
        assert inside.all(), f"{name}: a corner leaves the road from frame {frame}, at {step / 10 if step else 0} s"
