"""Traffic: vehicles that follow lanes with IDM, pedestrians and cyclists, static obstacles, signal phases.

Everything is in the global map frame. An agent's pose is the centre of its box; `Path` arc length is measured along
the lane centerlines it follows. The simulation is stepped at 10 Hz by `world.generate`; the ego is passed in as an
obstacle so traffic reacts to it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from goalflow_core.world import polyline as pl
from goalflow_core.world.layouts import RGB, Layout

# IDM parameters (Treiber et al.): desired time gap, jam distance, max acceleration, comfortable deceleration.
IDM_TIME_GAP = 1.3
IDM_MIN_GAP = 2.5
IDM_ACCEL = 1.5
IDM_DECEL = 2.5
MAX_BRAKE = 7.0
PEDESTRIAN_MARGIN = 1.0  # extra lateral clearance drivers keep from pedestrians

VEHICLE_TYPES: dict[str, tuple[float, float, float]] = {  # length, width, height (m)
    "car": (4.6, 1.9, 1.5), "suv": (4.9, 2.0, 1.8), "van": (5.4, 2.05, 2.2), "truck": (8.5, 2.5, 3.2),
    "bus": (11.5, 2.55, 3.1),
}
VEHICLE_COLOURS: tuple[RGB, ...] = (
    (196, 30, 36), (28, 70, 170), (230, 230, 226), (26, 26, 30), (150, 154, 160), (30, 120, 60), (220, 160, 20),
    (120, 30, 110), (210, 90, 20), (60, 150, 200),
)
PEDESTRIAN_COLOURS: tuple[RGB, ...] = ((200, 40, 140), (40, 160, 200), (230, 200, 30), (90, 200, 80), (240, 110, 60))


def idm_acceleration(speed: float, desired_speed: float, gap: float, closing_speed: float,
                     accel: float = IDM_ACCEL, decel: float = IDM_DECEL, time_gap: float = IDM_TIME_GAP,
                     min_gap: float = IDM_MIN_GAP) -> float:
    """Intelligent Driver Model acceleration (m/s^2). `gap` = free bumper-to-bumper distance (inf: no leader),
    `closing_speed` = own speed minus the leader's speed along the path."""
    desired_speed = max(desired_speed, 0.1)
    free = 1.0 - (max(speed, 0.0) / desired_speed) ** 4
    if not np.isfinite(gap):
        return accel * free
    s_star = min_gap + max(0.0, speed * time_gap + speed * closing_speed / (2.0 * np.sqrt(accel * decel)))
    return accel * (free - (s_star / max(gap, 0.1)) ** 2)


@dataclass
class Path:
    """A polyline an agent follows, made of lane centerlines (possibly shifted sideways).

    Attributes:
        points: (N, 2) float64 global metres. cum: (N,) arc length.
        lane_spans: (lane_id, s_start, s_end) of each lane along the path.
    """

    points: np.ndarray
    cum: np.ndarray
    lane_spans: list[tuple[int, float, float]]

    @staticmethod
    def from_lanes(layout: Layout, lane_ids: list[int], step: float = 1.0) -> Path:
        parts, spans, s = [], [], 0.0
        for lane_id in lane_ids:
            line = layout.lanes[lane_id].centerline
            if parts and np.linalg.norm(line[0] - parts[-1][-1]) < 1e-6:
                line = line[1:]
            length = float(pl.cumulative_length(np.concatenate([parts[-1][-1:], line]) if parts else line)[-1])
            spans.append((lane_id, s, s + length))
            s += length
            parts.append(line)
        points = pl.resample(np.concatenate(parts), step)
        return Path(points, pl.cumulative_length(points), spans)

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def pose(self, s: float | np.ndarray) -> np.ndarray:
        """(..., 3) (x, y, heading) at arc length s."""
        return pl.interpolate_pose(self.points, self.cum, s)

    def lane_at(self, s: float) -> int:
        for lane_id, s0, s1 in self.lane_spans:
            if s0 <= s < s1:
                return lane_id
        return self.lane_spans[-1][0]

    def stop_points(self, layout: Layout) -> list[tuple[float, int]]:
        """(arc length of the stop line, id of the connector it guards) for every signalised stop on the path."""
        out = []
        for (lane_id, s0, _), nxt in zip(self.lane_spans[:-1], self.lane_spans[1:], strict=True):
            lane = layout.lanes[lane_id]
            if lane.stop_line_s is not None:
                out.append((s0 + lane.stop_line_s, nxt[0]))
        return out


@dataclass
class Agent:
    """One traffic participant.

    Attributes:
        token: 16-hex track token. name: NAVSIM class (vehicle, pedestrian, bicycle, traffic_cone, ...).
        kind: car / suv / van / truck / bus / pedestrian / cyclist / parked / cone / barrier.
        size: (3,) length, width, height in metres. color: RGB of its body.
        path: what it follows (None for static objects). s: arc length on it. lateral: offset left of it (m).
        speed / accel: along the path (m/s, m/s^2). desired_speed: IDM v0.
        pose: (3,) current global (x, y, yaw) of the box centre. start_time: pedestrians wait until then (s).
        active: False once it has left the world.
    """

    token: str
    name: str
    kind: str
    size: np.ndarray
    color: RGB
    pose: np.ndarray
    path: Path | None = None
    s: float = 0.0
    lateral: float = 0.0
    speed: float = 0.0
    accel: float = 0.0
    desired_speed: float = 0.0
    start_time: float = 0.0
    active: bool = True
    stops: list[tuple[float, int]] = field(default_factory=list)
    crossing: bool = False
    leader: tuple[float, float] | None = None  # cached (gap, leader speed), refreshed every other step

    def box(self) -> np.ndarray:
        """(7,) [x, y, z, length, width, height, yaw], z = box centre height above ground."""
        length, width, height = self.size
        return np.array([self.pose[0], self.pose[1], height / 2, length, width, height, self.pose[2]])

    def velocity(self) -> np.ndarray:
        """(3,) global velocity m/s."""
        return np.array([self.speed * np.cos(self.pose[2]), self.speed * np.sin(self.pose[2]), 0.0])

    def update_pose(self) -> None:
        if self.path is None:
            return
        x, y, h = self.path.pose(self.s)
        self.pose = np.array([x - self.lateral * np.sin(h), y + self.lateral * np.cos(h), h])


@dataclass(frozen=True)
class Obstacle:
    """A box something may have to stop for: centre (x, y), yaw, length, width, speed along its yaw, class name."""

    x: float
    y: float
    yaw: float
    length: float
    width: float
    speed: float
    name: str
    key: str


@dataclass(frozen=True)
class ObstacleSet:
    """Obstacles packed for vectorised corridor checks.

    Attributes:
        arr: (N, 7) float64 [x, y, yaw, length, width, speed, is_pedestrian] (box centres, global frame).
        keys: (N,) track tokens (an agent skips itself by key).
    """

    arr: np.ndarray
    keys: np.ndarray

    @staticmethod
    def of(obstacles: list[Obstacle]) -> ObstacleSet:
        arr = np.array([[o.x, o.y, o.yaw, o.length, o.width, o.speed, o.name == "pedestrian"] for o in obstacles],
                       dtype=np.float64).reshape(-1, 7)
        return ObstacleSet(arr, np.array([o.key for o in obstacles], dtype=object))


def obstacles_of(agents: list[Agent]) -> list[Obstacle]:
    return [Obstacle(a.pose[0], a.pose[1], a.pose[2], a.size[0], a.size[1], a.speed, a.name, a.token)
            for a in agents if a.active]


def leader_gap(path: Path, s_front: float, lateral: float, half_width: float, obstacles: ObstacleSet,
               horizon: float = 60.0, skip: str = "") -> tuple[float, float]:
    """Nearest obstacle ahead inside the corridor of `path` (lateral offset `lateral`, half width `half_width`).

    Returns (gap from `s_front` to the obstacle's near edge, obstacle speed along the path); (inf, 0) if none.
    Pedestrians get a wider corridor and are also checked one second ahead of where they are.
    """
    i0 = max(int(np.searchsorted(path.cum, s_front - 8.0)) - 1, 0)
    i1 = int(np.searchsorted(path.cum, s_front + horizon)) + 1
    window = path.points[i0 : i1 + 1]
    lo, hi = window.min(axis=0) - 6.0, window.max(axis=0) + 6.0
    arr = obstacles.arr
    sel = (arr[:, 0] > lo[0]) & (arr[:, 0] < hi[0]) & (arr[:, 1] > lo[1]) & (arr[:, 1] < hi[1]) \
        & (obstacles.keys != skip)
    arr = arr[sel]
    if not len(arr):
        return float("inf"), 0.0
    ped = arr[:, 6] > 0
    ahead = arr[:, 5:6] * np.stack([np.cos(arr[:, 2]), np.sin(arr[:, 2])], 1)
    arr = np.concatenate([arr, arr[ped]])
    arr[len(arr) - int(ped.sum()):, :2] += ahead[ped]
    s, d = pl.project(path.points, path.cum, arr[:, :2], (s_front - 8.0, s_front + horizon))
    rel = arr[:, 2] - path.pose(s)[:, 2]
    along = np.abs(arr[:, 3] * np.cos(rel)) / 2 + np.abs(arr[:, 4] * np.sin(rel)) / 2
    across = np.abs(arr[:, 3] * np.sin(rel)) / 2 + np.abs(arr[:, 4] * np.cos(rel)) / 2
    margin = np.where(arr[:, 6] > 0, PEDESTRIAN_MARGIN, 0.35)
    gap = s - along - s_front
    hit = (np.abs(d - lateral) <= half_width + across + margin) & (gap >= -along - 0.5) & (s >= s_front - 1.0) \
        & (s <= s_front + horizon)
    if not hit.any():
        return float("inf"), 0.0
    k = int(np.argmin(np.where(hit, gap, np.inf)))
    return max(float(gap[k]), 0.0), float(arr[k, 5] * np.cos(rel[k]))


class SignalPlan:
    """Protected phases: one approach green at a time for `green_s`, then `clearance_s` all-red, cycling.

    `offset_s` shifts the cycle (t = 0 is the first recorded frame).
    """

    def __init__(self, phases: list[list[int]], green_s: float = 11.0, clearance_s: float = 3.0,
                 offset_s: float = 0.0) -> None:
        self.phases = phases
        self.green_s = green_s
        self.clearance_s = clearance_s
        self.offset_s = offset_s

    @property
    def cycle_s(self) -> float:
        return len(self.phases) * (self.green_s + self.clearance_s)

    def green_connectors(self, t: float) -> set[int]:
        if not self.phases:
            return set()
        local = (t + self.offset_s) % self.cycle_s
        k = int(local // (self.green_s + self.clearance_s))
        in_green = local - k * (self.green_s + self.clearance_s) < self.green_s
        return set(self.phases[k]) if in_green else set()

    def is_red(self, connector_id: int, t: float) -> bool:
        return connector_id not in self.green_connectors(t) and any(connector_id in p for p in self.phases)

    def states(self, t: float) -> list[tuple[int, bool]]:
        """(lane_connector_id, is_red) for every signalised connector (OpenScene's traffic_lights)."""
        green = self.green_connectors(t)
        return [(cid, cid not in green) for phase in self.phases for cid in phase]


def red_light_gap(stops: list[tuple[float, int]], s_front: float, speed: float, signals: SignalPlan,
                  t: float) -> float:
    """Gap from `s_front` to the first red stop line ahead that can still be stopped for (inf if none)."""
    for s_stop, connector in stops:
        gap = s_stop - s_front
        if gap < -0.3 or not signals.is_red(connector, t):
            continue
        if speed * speed / (2.0 * max(gap, 0.1)) > 4.5:  # too close to stop comfortably: go on
            continue
        return max(gap, 0.0)
    return float("inf")


def step_traffic(agents: list[Agent], ego: Obstacle, layout: Layout, signals: SignalPlan, t: float,
                 dt: float, tick: int = 0) -> None:
    """Advance every moving agent by `dt` seconds (in place): IDM behind leaders / red lights, pedestrians walk.

    Each vehicle looks for its leader on every other `tick` (alternating between agents) and dead-reckons the gap
    in between, which halves the cost at 10 Hz without visible effect.
    """
    everyone = obstacles_of(agents) + [ego]
    obstacles = ObstacleSet.of(everyone)
    for k, agent in enumerate(agents):
        if not agent.active or agent.path is None:
            continue
        if agent.name == "pedestrian":
            _step_pedestrian(agent, everyone, t, dt)
            continue
        s_front = agent.s + agent.size[0] / 2
        if agent.leader is None or (tick + k) % 2 == 0:
            gap, lead_speed = leader_gap(agent.path, s_front, agent.lateral, agent.size[1] / 2, obstacles,
                                         skip=agent.token)
        else:
            gap, lead_speed = agent.leader
            gap = max(gap - (agent.speed - lead_speed) * dt, 0.0)
        agent.leader = (gap, lead_speed)
        red = red_light_gap(agent.stops, s_front, agent.speed, signals, t)
        if red < gap:
            gap, lead_speed = red, 0.0
        limit = layout.lanes[agent.path.lane_at(agent.s)].speed_limit_mps
        v0 = min(agent.desired_speed, limit) if agent.name == "vehicle" else agent.desired_speed
        acc = idm_acceleration(agent.speed, v0, gap, agent.speed - lead_speed)
        agent.accel = float(np.clip(acc, -MAX_BRAKE, IDM_ACCEL))
        new_speed = max(0.0, agent.speed + agent.accel * dt)
        agent.s += 0.5 * (agent.speed + new_speed) * dt
        agent.speed = new_speed
        if agent.s >= agent.path.length - 0.5:
            agent.active = False
        agent.update_pose()


def _step_pedestrian(agent: Agent, obstacles: list[Obstacle], t: float, dt: float) -> None:
    assert agent.path is not None
    if t < agent.start_time:
        agent.speed = 0.0
        return
    if agent.crossing and agent.s < 0.8:
        # Step off the curb only when no vehicle is close and moving (gap acceptance).
        here = agent.pose[:2]
        for o in obstacles:
            if o.name in ("vehicle", "bicycle") and o.speed > 0.5:
                dist = float(np.hypot(o.x - here[0], o.y - here[1]))
                if dist < max(12.0, 3.0 * o.speed):
                    agent.speed = 0.0
                    return
    agent.speed = agent.desired_speed
    agent.s += agent.speed * dt
    if agent.s >= agent.path.length:
        agent.active = False
    agent.update_pose()


# ---------------------------------------------------------------------------------------------- spawning
def random_lane_path(layout: Layout, start_lane: int, rng: np.random.Generator, max_length: float = 450.0) -> list[int]:
    """Lane ids from `start_lane` following random successors until the world ends or `max_length`."""
    ids, length = [start_lane], layout.lanes[start_lane].length
    while layout.lanes[ids[-1]].successors and length < max_length:
        nxt = layout.lanes[ids[-1]].successors
        ids.append(int(nxt[int(rng.integers(len(nxt)))]))
        length += layout.lanes[ids[-1]].length
    return ids


def make_vehicle(token: str, layout: Layout, lane_ids: list[int], s: float, rng: np.random.Generator,
                 kind: str | None = None, speed_factor: float = 1.0) -> Agent:
    kinds = ("car", "car", "car", "suv", "suv", "van", "truck", "bus")
    kind = kind or kinds[int(rng.integers(len(kinds)))]
    size = np.array(VEHICLE_TYPES[kind])
    path = Path.from_lanes(layout, lane_ids)
    desired = layout.lanes[lane_ids[0]].speed_limit_mps * rng.uniform(0.8, 1.02) * speed_factor
    color = VEHICLE_COLOURS[int(rng.integers(len(VEHICLE_COLOURS)))] if kind in ("car", "suv") else \
        ((236, 236, 230) if kind != "bus" else (230, 190, 30))
    agent = Agent(token, "vehicle", kind, size, color, np.zeros(3), path, s, 0.0, desired * rng.uniform(0.7, 1.0),
                  0.0, desired)
    agent.stops = path.stop_points(layout)
    agent.update_pose()
    return agent


def make_cyclist(token: str, layout: Layout, lane_ids: list[int], s: float, rng: np.random.Generator) -> Agent:
    path = Path.from_lanes(layout, lane_ids)
    lateral = -(layout.lanes[lane_ids[0]].width / 2 - 0.8)
    speed = float(rng.uniform(4.0, 5.5))
    agent = Agent(token, "bicycle", "cyclist", np.array([1.8, 0.7, 1.7]), (40, 40, 44), np.zeros(3), path, s,
                  lateral, speed, 0.0, speed)
    agent.stops = path.stop_points(layout)
    agent.update_pose()
    return agent


def make_pedestrian(token: str, points: np.ndarray, rng: np.random.Generator, crossing: bool,
                    start_time: float = 0.0, s: float = 0.0) -> Agent:
    pts = pl.resample(points, 1.0)
    path = Path(pts, pl.cumulative_length(pts), [(-1, 0.0, float(pl.cumulative_length(pts)[-1]))])
    speed = float(rng.uniform(1.1, 1.6))
    color = PEDESTRIAN_COLOURS[int(rng.integers(len(PEDESTRIAN_COLOURS)))]
    agent = Agent(token, "pedestrian", "pedestrian", np.array([0.6, 0.6, float(rng.uniform(1.6, 1.9))]), color,
                  np.zeros(3), path, s, 0.0, 0.0, 0.0, speed, start_time, crossing=crossing)
    agent.update_pose()
    return agent


def make_static(token: str, kind: str, pose: np.ndarray, rng: np.random.Generator) -> Agent:
    """A parked car (class vehicle), a traffic cone or a barrier at a global box-centre pose (x, y, yaw)."""
    if kind == "parked":
        size = np.array(VEHICLE_TYPES["car" if rng.random() < 0.7 else "suv"])
        color = VEHICLE_COLOURS[int(rng.integers(len(VEHICLE_COLOURS)))]
        return Agent(token, "vehicle", "parked", size, color, np.asarray(pose, dtype=np.float64))
    if kind == "cone":
        return Agent(token, "traffic_cone", "cone", np.array([0.4, 0.4, 0.7]), (250, 110, 20),
                     np.asarray(pose, dtype=np.float64))
    return Agent(token, "barrier", "barrier", np.array([0.4, 2.0, 1.0]), (240, 160, 30),
                 np.asarray(pose, dtype=np.float64))


def spawn_traffic(layout: Layout, rng: np.random.Generator, token_of: Callable[[int], str],
                  keep_clear: list[tuple[np.ndarray, float]], density: float = 1.0,
                  focus: tuple[np.ndarray, float] | None = None) -> list[Agent]:
    """Vehicles along every lane, a cyclist, pedestrians on sidewalks and crosswalks, parked cars in carparks.

    `token_of(i)` makes the i-th track token; `keep_clear` is [(xy, radius)] where nothing may spawn (the ego);
    `focus` = (xy, radius) limits spawning to what can reach the ego's surroundings during a log.
    """
    agents: list[Agent] = []

    def clear(xy: np.ndarray, radius: float = 0.0) -> bool:
        if focus is not None and np.linalg.norm(xy - focus[0]) > focus[1]:
            return False
        return all(np.linalg.norm(xy - c) > r + radius for c, r in keep_clear)

    for lane in sorted(layout.lanes.values(), key=lambda lane: lane.id):
        if lane.is_connector:
            continue
        s = float(rng.uniform(4.0, 25.0))
        while s < lane.length - 10.0:
            xy = pl.interpolate_pose(lane.centerline, lane.cum, s)[:2]
            if clear(xy, 6.0):
                lane_ids = random_lane_path(layout, lane.id, rng)
                agent = make_vehicle(token_of(len(agents)), layout, lane_ids, s, rng)
                if agent.size[0] < lane.length - s:
                    agents.append(agent)
            s += float(rng.uniform(22.0, 55.0)) / density
    rightmost = [lane for lane in layout.entry_lanes() if lane.right_neighbor is None]
    if rightmost and rng.random() < 0.7:
        lane = rightmost[int(rng.integers(len(rightmost)))]
        s = float(rng.uniform(10.0, 60.0))
        xy = pl.interpolate_pose(lane.centerline, lane.cum, s)[:2]
        if clear(xy, 6.0):
            agents.append(make_cyclist(token_of(len(agents)), layout, random_lane_path(layout, lane.id, rng), s, rng))
    for path in layout.sidewalk_paths:
        cum = pl.cumulative_length(path)
        for s in np.arange(rng.uniform(5.0, 30.0), cum[-1] - 5.0, rng.uniform(25.0, 60.0) / density):
            pts = path if rng.random() < 0.5 else path[::-1].copy()
            s_start = float(s) if pts is path else float(cum[-1] - s)
            if clear(pl.interpolate_pose(pts, pl.cumulative_length(pts), s_start)[:2]):
                agents.append(make_pedestrian(token_of(len(agents)), pts, rng, crossing=False, s=s_start))
    for crossing in layout.ped_crossings:
        if rng.random() < 0.55:
            pts = crossing if rng.random() < 0.5 else crossing[::-1].copy()
            agents.append(make_pedestrian(token_of(len(agents)), pts, rng, crossing=True,
                                          start_time=float(rng.uniform(0.0, 6.0))))
    for x, y, yaw in layout.parking_spots:
        agents.append(make_static(token_of(len(agents)), "parked", np.array([x, y, yaw]), rng))
    return agents
