"""The expert ego driver: a route through the layout, a smooth reference path, IDM speed, OpenScene's command.

The ego pose is the rear axle (NAVSIM). The reference path is the lane centerlines of the route with a quintic
lane-change blend and optional sideways nudges around blockages, so the pose (point + tangent heading) is
kinematically consistent; the speed follows IDM behind leaders, pedestrians and red lights, with the speed capped
by the path curvature (lateral acceleration <= 2 m/s^2) and jerk-limited acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from goalflow_core.data.types import DrivingCommand
from goalflow_core.geometry import EGO_FRONT_LENGTH, EGO_LENGTH, EGO_REAR_AXLE_TO_CENTER, EGO_WIDTH, global_to_local
from goalflow_core.world import polyline as pl
from goalflow_core.world.layouts import Layout
from goalflow_core.world.traffic import (
    IDM_ACCEL,
    Obstacle,
    ObstacleSet,
    Path,
    SignalPlan,
    idm_acceleration,
    leader_gap,
    red_light_gap,
)

COMMAND_DISTANCE = 20.0  # OpenScene helpers/driving_command.py: `distance=20`
COMMAND_LATERAL_THRESHOLD = 2.0  # `lateral_offset=2`
LANE_CHANGE_LENGTH = 38.0
MAX_LATERAL_ACCEL = 2.0
MAX_JERK = 4.0
EGO_TOKEN = "ego"


# ---------------------------------------------------------------------------------------------- the route
def choose_lane_sequence(layout: Layout, start_lane: int, turn: str | None, max_length: float = 420.0) -> list[int]:
    """Lane ids from `start_lane` onward, taking the connector of `turn` ("left"/"straight"/"right") at junctions
    (the first connector when that turn is not available)."""
    ids, length = [start_lane], layout.lanes[start_lane].length
    while layout.lanes[ids[-1]].successors and length < max_length:
        options = [layout.lanes[i] for i in layout.lanes[ids[-1]].successors]
        match = [c for c in options if c.turn == turn] or [c for c in options if c.turn == "straight"] or options
        ids.append(match[0].id)
        length += layout.lanes[ids[-1]].length
    return ids


def roadblocks_of(layout: Layout, lane_ids: list[int]) -> list[int]:
    """Unique roadblock (and roadblock-connector) ids of `lane_ids`, in order."""
    return list(dict.fromkeys(layout.lanes[i].roadblock_id for i in lane_ids))


@dataclass
class EgoRoute:
    """What the ego will drive.

    Attributes:
        lane_ids: lanes and connectors in order (a lane change goes from lane_ids[0] to its neighbour lane_ids[1]).
        roadblock_ids: route roadblocks in order (the frames' `roadblock_ids`).
        path: the rear-axle reference path (global metres).
        lane_change: (s_start, s_end) of the lane-change blend on `path`, or None.
        nudges: (s_centre, lateral offset m) of sideways nudges.
    """

    lane_ids: list[int]
    roadblock_ids: list[int]
    path: Path
    lane_change: tuple[float, float] | None = None
    nudges: tuple[tuple[float, float], ...] = ()


def plan_route(layout: Layout, start_lane: int, turn: str | None = None, lane_change: str | None = None,
               lane_change_s: float = 30.0, nudges: tuple[tuple[float, ...], ...] = (),
               lane_change_length: float = LANE_CHANGE_LENGTH) -> EgoRoute:
    """Plan the route: optional lane change ("left"/"right") starting at `lane_change_s` on the start lane and
    blending over `lane_change_length` metres, then the connector of `turn` at the next junction. `nudges` =
    (s_start, s_end, offset[, ramp]) lateral bumps on the path (left positive; ramp: metres, default 14)."""
    lane = layout.lanes[start_lane]
    if lane_change is not None:
        target = lane.left_neighbor if lane_change == "left" else lane.right_neighbor
        if target is None:
            raise ValueError(f"lane {start_lane} has no {lane_change} neighbour")
        s0 = float(np.clip(lane_change_s, 5.0, lane.length - lane_change_length - 5.0))
        s1 = s0 + lane_change_length
        rest = choose_lane_sequence(layout, target, turn)
        path = _lane_change_path(layout, start_lane, rest, s0, s1)
        lane_ids, change = [start_lane, *rest], (s0, s1)
    else:
        lane_ids = choose_lane_sequence(layout, start_lane, turn)
        path, change = Path.from_lanes(layout, lane_ids, step=0.5), None
    applied = []
    for s_a, s_b, off, *ramp in nudges:
        path = _nudged(path, s_a, s_b, off, *ramp)
        applied.append((0.5 * (s_a + s_b), off))
    return EgoRoute(lane_ids, roadblocks_of(layout, lane_ids), path, change, tuple(applied))


def _lane_change_path(layout: Layout, start_lane: int, rest: list[int], s0: float, s1: float) -> Path:
    src = layout.lanes[start_lane]
    dst = layout.lanes[rest[0]]
    s_blend = np.arange(s0, s1 + 1e-9, 0.5)
    p_src = pl.interpolate_pose(src.centerline, src.cum, s_blend)[:, :2]
    s_dst, _ = pl.project(dst.centerline, dst.cum, p_src)
    p_dst = pl.interpolate_pose(dst.centerline, dst.cum, s_dst)[:, :2]
    w = pl.smoothstep5((s_blend - s0) / (s1 - s0))[:, None]
    blend = (1 - w) * p_src + w * p_dst
    head = pl.interpolate_pose(src.centerline, src.cum, np.arange(0.0, s0, 0.5))[:, :2]
    tail_dst = pl.interpolate_pose(dst.centerline, dst.cum, np.arange(s_dst[-1] + 0.5, dst.length, 0.5))[:, :2]
    parts = [head, blend, tail_dst, dst.centerline[-1:]]
    for lane_id in rest[1:]:
        parts.append(layout.lanes[lane_id].centerline[1:])
    points = pl.resample(np.concatenate([p for p in parts if len(p)]), 0.5)
    cum = pl.cumulative_length(points)
    # Lane spans by projecting each lane's end onto the path (the lane change hands over at mid-blend).
    s_prev = 0.5 * (s0 + s1)
    spans = [(start_lane, 0.0, s_prev)]
    for lane_id in rest:
        end = layout.lanes[lane_id].centerline[-1]
        s_end = float(pl.project(points, cum, end[None], (s_prev, s_prev + layout.lanes[lane_id].length + 60))[0][0])
        spans.append((lane_id, s_prev, max(s_end, s_prev)))
        s_prev = max(s_end, s_prev)
    return Path(points, cum, spans)


def _nudged(path: Path, s_a: float, s_b: float, offset_m: float, ramp: float = 14.0) -> Path:
    """The path shifted left by `offset_m` between s_a and s_b, with quintic ramps of `ramp` metres either side."""
    s = path.cum
    up = pl.smoothstep5((s - (s_a - ramp)) / ramp)
    down = 1.0 - pl.smoothstep5((s - s_b) / ramp)
    d = offset_m * np.minimum(up, down)
    points = pl.offset(path.points, d)
    return Path(points, pl.cumulative_length(points), path.lane_spans)


# ---------------------------------------------------------------------------------------------- driving command
def route_centerline(layout: Layout, ego_xy: np.ndarray, route_roadblock_ids: list[int]) -> np.ndarray | None:
    """OpenScene's discrete route centerline: from the route lane holding the ego (else the nearest route lane),
    follow successors inside the route as far along the route as possible; concatenate the baselines."""
    route = [int(r) for r in dict.fromkeys(route_roadblock_ids)]
    lanes = [lane for lane in layout.lanes.values() if lane.roadblock_id in route]
    if not lanes:
        return None
    point = shapely.Point(float(ego_xy[0]), float(ego_xy[1]))
    current = None
    best = np.inf
    for lane in lanes:
        if lane.polygon.contains(point):
            current = lane
            break
        dist = lane.polygon.distance(point)
        if dist < best:
            current, best = lane, dist
    assert current is not None
    rank = {rb: i for i, rb in enumerate(route)}

    def deepest(lane_id: int, depth: int) -> list[int]:
        lane = layout.lanes[lane_id]
        best_chain: list[int] = []
        if depth < 30:
            for nxt in lane.successors:
                if layout.lanes[nxt].roadblock_id in rank:
                    chain = deepest(nxt, depth + 1)
                    key = rank[layout.lanes[chain[-1]].roadblock_id]
                    if not best_chain or key > rank[layout.lanes[best_chain[-1]].roadblock_id]:
                        best_chain = chain
        return [lane_id, *best_chain]

    chain = deepest(current.id, 0)
    return pl.concat(*[layout.lanes[i].centerline for i in chain])


def pdm_path_interpolate(points: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(n, 3) poses at arc lengths `s` (clipped) as PDMPath interpolates: x, y and the (unwrapped) vertex heading
    linearly in progress, vertex headings pointing to the next vertex (nuPlan's discrete baseline path)."""
    d = np.diff(points, axis=0)
    heading = np.unwrap(np.append(np.arctan2(d[:, 1], d[:, 0]), np.arctan2(d[-1, 1], d[-1, 0])))
    s = np.clip(s, 0.0, cum[-1])
    return np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1]), np.interp(s, cum, heading)],
                    axis=-1)


def driving_command(layout: Layout, ego_pose: np.ndarray, route_roadblock_ids: list[int]) -> np.ndarray:
    """(4,) int64 one-hot (left, forward, right, unknown), as OpenScene's helpers/driving_command.py computes it:
    the route centerline pose 20 m ahead of the ego's projection, in the frame of the projected pose; left if its
    y >= 2 m, right if <= -2 m, else forward; unknown without a route."""
    centre = route_centerline(layout, ego_pose[:2], route_roadblock_ids)
    if centre is None or len(centre) < 2:
        return DrivingCommand.UNKNOWN.one_hot()
    cum = pl.cumulative_length(centre)
    s_now, _ = pl.project(centre, cum, np.asarray(ego_pose[:2])[None])
    poses = pdm_path_interpolate(centre, cum, np.array([s_now[0], s_now[0] + COMMAND_DISTANCE]))
    target = global_to_local(poses[1], poses[0])
    if target[1] >= COMMAND_LATERAL_THRESHOLD:
        return DrivingCommand.LEFT.one_hot()
    if target[1] <= -COMMAND_LATERAL_THRESHOLD:
        return DrivingCommand.RIGHT.one_hot()
    return DrivingCommand.STRAIGHT.one_hot()


# ---------------------------------------------------------------------------------------------- the driver
def speed_profile(path: Path, layout: Layout, decel: float = 1.2) -> np.ndarray:
    """(N,) allowed speed at each path vertex: lane limit, curvature limit sqrt(a_lat / |k|), braking in advance."""
    kappa = np.convolve(np.abs(pl.curvature(path.points)), np.ones(11) / 11, mode="same")
    v = np.sqrt(MAX_LATERAL_ACCEL / np.maximum(kappa, 1e-4))
    for lane_id, s0, s1 in path.lane_spans:
        sel = (path.cum >= s0) & (path.cum <= s1)
        v[sel] = np.minimum(v[sel], layout.lanes[lane_id].speed_limit_mps)
    ds = np.diff(path.cum)
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * decel * ds[i]))
    return v


@dataclass
class EgoState:
    """The ego along its path: s (rear axle arc length), speed (m/s), accel (m/s^2)."""

    s: float
    speed: float
    accel: float = 0.0


class ExpertDriver:
    """Drives `route.path` with IDM behind obstacles and red lights; `step` advances it by dt.

    `emergency_jerk` (m/s^3, None: the default limits) lets the braking build up that fast when IDM asks for more
    than 3 m/s^2 (a driver who stamps on the brake), `time_gap` is IDM's desired headway (s); the demo world's
    hard-braking scenario tailgates with both.
    """

    def __init__(self, layout: Layout, route: EgoRoute, s0: float, speed0: float,
                 emergency_jerk: float | None = None, time_gap: float = 1.5) -> None:
        self.layout = layout
        self.route = route
        self.v_allowed = speed_profile(route.path, layout)
        self.kappa = np.convolve(pl.curvature(route.path.points), np.ones(9) / 9, mode="same")
        self.stops = route.path.stop_points(layout)
        self.state = EgoState(s0, speed0)
        self.emergency_jerk = emergency_jerk
        self.time_gap = time_gap

    def pose(self) -> np.ndarray:
        """(3,) global rear-axle (x, y, heading)."""
        return self.route.path.pose(self.state.s)

    def curvature(self) -> float:
        return float(np.interp(self.state.s, self.route.path.cum, self.kappa))

    def obstacle(self) -> Obstacle:
        """The ego as a box obstacle for traffic (box centre, not rear axle)."""
        x, y, h = self.pose()
        c = EGO_REAR_AXLE_TO_CENTER
        return Obstacle(x + c * np.cos(h), y + c * np.sin(h), h, EGO_LENGTH, EGO_WIDTH, self.state.speed, "vehicle",
                        EGO_TOKEN)

    def desired_speed(self) -> float:
        return float(np.interp(self.state.s + 3.0, self.route.path.cum, self.v_allowed))

    def step(self, obstacles: list[Obstacle], signals: SignalPlan, t: float, dt: float) -> None:
        """Advance by `dt` seconds given the other road users and the signals at time `t`."""
        st = self.state
        s_front = st.s + EGO_FRONT_LENGTH
        gap, lead_speed = leader_gap(self.route.path, s_front, 0.0, EGO_WIDTH / 2, ObstacleSet.of(obstacles),
                                     horizon=70.0,
                                     skip=EGO_TOKEN)
        red = red_light_gap(self.stops, s_front, st.speed, signals, t)
        if red < gap:
            gap, lead_speed = red, 0.0
        target = idm_acceleration(st.speed, self.desired_speed(), gap, st.speed - lead_speed, accel=IDM_ACCEL,
                                  decel=2.0, time_gap=self.time_gap, min_gap=3.0)
        target = float(np.clip(target, -6.0, 2.0))
        # Jerk limit, looser when braking harder is needed (safety over comfort).
        up, down = MAX_JERK * dt, (3.0 if target < -3.0 else MAX_JERK) * dt
        if self.emergency_jerk is not None and target < -3.0:
            down = self.emergency_jerk * dt
        accel = float(np.clip(target, st.accel - down, st.accel + up))
        if st.speed <= 0.0 and accel < 0.0:
            accel = 0.0
        new_speed = max(0.0, st.speed + accel * dt)
        st.s = min(st.s + 0.5 * (st.speed + new_speed) * dt, self.route.path.length)
        st.accel = (new_speed - st.speed) / dt
        st.speed = new_speed
