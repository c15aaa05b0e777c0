"""NAVSIM v2.2's reactive traffic (`navsim_IDM` policy) for M candidate ego rollouts at once. Pure: no I/O.

Read from refs/tags/v2.2 (traffic_agents_policies/navsim_IDM_traffic_agents.py, planning/simulation/observation/
navsim_idm_agents.py, navsim_idm/navsim_idm_agent_manager.py, navsim_idm/navsim_idm_agents_builder.py,
config/common/traffic_agents_policy/navsim_IDM_traffic_agents.yaml) and nuplan-devkit v1.2
(simulation/observation/idm/{idm_agent,idm_agent_manager,idm_policy,idm_agents_builder}.py, simulation/path,
occupancy_map/strtree_occupancy_map.py). Our own implementation of the same rules:

- who is an IDM agent: every VEHICLE of the current frame, in detection order, whose centre lies in a lane (else in
  an intersection: then a lane connector) containing it, the segment with the smallest |raw heading difference|
  (not wrapped, global headings) being its starting segment; it is snapped to the nearest pose of that segment's
  baseline (heading from a point 0.5 m further on), dropped when that is more than `snap_threshold_m` (3 m) away,
  or when its snapped box meets the logged ego box at t = 0 or an earlier agent's snapped box (touching counts);
  speed = |velocity| (NaN: the ego's speed);
- the path: the starting segment's baseline only. v2.2 passes no traffic-light status (the metric cache has none),
  so `plan_route` never runs: no successor is ever appended, and an agent brakes for the end of its segment as for
  a stopped leader (free road: gap = path end - progress, leader half length = own half length). nuPlan's
  InterpolatedPath of a baseline keeps all but its LAST point (create_path_from_se2 zips the points with the n - 1
  repeated-point flags) and drops a point whose next segment has zero length; headings are interpolated unwrapped;
- target velocity: the segment's speed limit when > 0, else the builder's running value (its loop variable
  `target_velocity = route.speed_limit_mps or target_velocity` carries the last agent's limit into the next agent),
  else 10 m/s;
- every step (dt 0.1 s, 40 steps) the ego state of the PREVIOUS step drives it (the policy builds ego states 0 .. 39
  for iterations 1 .. 40) as a box CENTRED AT THE REAR AXLE (CarFootprint(center=rear axle pose)); agents farther
  than `radius_m` from that point are removed for good; then agent by agent, in order (Gauss-Seidel: later agents
  see earlier agents' new state): the occupancy geometries meeting the path-to-go buffered by half the width (flat
  caps) are its candidate leaders; the nearest by polygon distance from its own occupancy geometry (its snapped box
  before its first step, then its projected footprint: the path from progress - length / 2 to progress + length / 2
  + v x headway buffered by half the width, united with its box) leads, with speed |v_ego| or the agent's speed,
  projected by the cosine of the heading difference, gap = that distance, leader half length 0; forward Euler:
  progress += dt v, v = max(v + dt clip(a_IDM, -decel, accel), 0) with a_IDM = a (1 - (v / v0)^4 - (s* / s)^2),
  s* = gap_min + v T + v (v - v_lead) / (2 sqrt(a b)), s = max(gap - leader half length, gap_min);
- the observation of each step: the active agents' boxes at their (clamped) progress, plus, for every other vehicle
  of the current frame that is either stationary (< 0.1 m/s) outside lanes and intersections or more than the snap
  threshold from its starting segment, its box at t = 0 (open loop, parked) unless it meets an active agent's box
  at that step; every other vehicle is gone after t = 0 (an agent off the map, one dropped for overlapping, one
  out of range). t = 0 itself is the logged frame (nothing dropped).
Deviations: the occupancy geometries are not simplified (nuPlan simplifies them by 1e-5 m before each query); a
nearest-leader tie goes to the first in agent order, the ego last (the STRtree's choice is unspecified); headings
of the log are compared wrapped to (-pi, pi] (OpenScene stores them unwrapped, which can only change the starting
segment's choice among several overlapping ones); a two-point baseline keeps both points (nuPlan's path would
have one and raise).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from goalflow_core.data.map_types import MapPatch
from goalflow_core.geometry import EGO_LENGTH, EGO_WIDTH, box_corners_2d, wrap_angle

NUM_STEPS = 40
STEP_S = 0.1
HEADING_LOOKAHEAD_M = 0.5  # NuPlanPolylineMapObject distance_for_heading_estimation


@dataclass(frozen=True)
class IDMParams:
    """navsim_IDM_traffic_agents.yaml (v2.2)."""

    target_velocity: float = 10.0
    min_gap_m: float = 1.0
    headway_s: float = 1.5
    accel_max: float = 1.0
    decel_max: float = 2.0
    radius_m: float = 100.0
    snap_threshold_m: float = 3.0
    stationary_speed: float = 0.1
    dt: float = STEP_S
    num_steps: int = NUM_STEPS


def idm_step(progress: np.ndarray, velocity: np.ndarray, gap: np.ndarray, lead_velocity: np.ndarray,
             lead_half_length: np.ndarray, target_velocity: np.ndarray, params: IDMParams | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """One forward-Euler IDM step (IDMPolicy.solve_forward_euler_idm_policy + IDMAgent.propagate), elementwise.

    gap: the leader's progress ahead of the agent (free road: the path left); lead_half_length subtracted from it.
    Returns (progress, velocity) after dt; velocity is clipped at 0.
    """
    params = params or IDMParams()
    v = np.asarray(velocity, dtype=np.float64)
    s_star = params.min_gap_m + v * params.headway_s + v * (v - lead_velocity) / (
        2.0 * np.sqrt(params.accel_max * params.decel_max))
    s_alpha = np.maximum(np.asarray(gap, dtype=np.float64) - lead_half_length, params.min_gap_m)
    accel = params.accel_max * (1.0 - (v / target_velocity) ** 4 - (s_star / s_alpha) ** 2)
    accel = np.minimum(np.maximum(-params.decel_max, accel), params.accel_max)
    return progress + params.dt * v, np.maximum(v + params.dt * accel, 0.0)


@dataclass(frozen=True)
class LanePath:
    """An agent's path: nuPlan's InterpolatedPath of a baseline's discrete points (ego frame)."""

    xy: np.ndarray  # (N, 2)
    heading: np.ndarray  # (N,) unwrapped
    progress: np.ndarray  # (N,) increasing

    @staticmethod
    def of_baseline(coords: np.ndarray) -> LanePath:
        coords = np.asarray(coords, dtype=np.float64)[:, :2]
        vectors = np.diff(coords, axis=0)
        heading = np.arctan2(vectors[:, 1], vectors[:, 0])
        heading = np.append(heading, heading[-1])
        progress = np.concatenate([[0.0], np.cumsum(np.hypot(vectors[:, 0], vectors[:, 1]))])
        repeated = np.isclose(np.diff(progress), 0.0)
        keep = np.flatnonzero(~repeated)  # zip(points, progress, flags) stops at n - 1: the last point goes
        if len(keep) < 2:  # nuPlan's InterpolatedPath would refuse (< 2 points); we keep the whole baseline
            keep = np.concatenate([keep, [len(coords) - 1]])
        return LanePath(coords[keep], np.unwrap(heading[keep]), progress[keep])

    @property
    def start(self) -> float:
        return float(self.progress[0])

    @property
    def end(self) -> float:
        return float(self.progress[-1])

    def clamp(self, progress: np.ndarray) -> np.ndarray:
        return np.maximum(self.start, np.minimum(progress, self.end))

    def state_at(self, progress: np.ndarray) -> np.ndarray:
        """(..., 3) x, y, heading (wrapped) at progresses inside the path."""
        p = np.asarray(progress, dtype=np.float64)
        x = np.interp(p, self.progress, self.xy[:, 0])
        y = np.interp(p, self.progress, self.xy[:, 1])
        h = wrap_angle(np.interp(p, self.progress, self.heading))
        return np.stack([x, y, h], axis=-1)

    def to_go(self, progress: float) -> np.ndarray:
        """trim_path_up_to_progress: the state at `progress`, then the points beyond it (else the last two)."""
        after = np.flatnonzero(self.progress > progress)
        if len(after) == 0:
            return self.xy[-2:]
        return np.concatenate([self.state_at(progress)[None, :2], self.xy[after[0]:]], axis=0)

    def between(self, start: float, end: float) -> np.ndarray:
        """trim_path: the state at `start`, the points strictly between, the state at `end` (nuPlan's edge cases)."""
        front = np.flatnonzero(self.progress > start)
        if len(front) == 0:
            return self.xy[-2:]
        tail = np.flatnonzero(self.progress < end)
        if len(tail) == 0:
            return self.xy[:2]
        ends = self.state_at(np.array([start, end]))[:, :2]
        return np.concatenate([ends[:1], self.xy[front[0]:tail[-1] + 1], ends[1:]], axis=0)


def _ragged_lines(first: np.ndarray, last: np.ndarray, head: np.ndarray | None, tail: np.ndarray | None,
                  xy: np.ndarray) -> np.ndarray:
    """Linestrings [head_i] + xy[first_i .. last_i] + [tail_i] in one shapely call (head / tail optional)."""
    inner = np.maximum(last - first + 1, 0)
    extra = (head is not None) + (tail is not None)
    lengths = inner + extra
    line = np.repeat(np.arange(len(first)), lengths)
    pos = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    k = pos - (1 if head is not None else 0)  # index among the inner points
    coords = xy[np.clip(first[line] + k, 0, len(xy) - 1)]
    if head is not None:
        at = pos == 0
        coords[at] = head[line[at]]
    if tail is not None:
        at = pos == lengths[line] - 1
        coords[at] = tail[line[at]]
    return shapely.linestrings(coords, indices=line)


def nearest_pose(baseline: shapely.LineString, x: float, y: float) -> tuple[float, np.ndarray]:
    """(arc length, (x, y, heading)) of the point of `baseline` nearest to (x, y), heading toward 0.5 m further on
    (or from 0.5 m back at the end): NuPlanPolylineMapObject.get_nearest_pose_from_position."""
    arc = float(baseline.project(shapely.Point(x, y)))
    p1 = baseline.interpolate(arc)
    p2 = baseline.interpolate(arc + HEADING_LOOKAHEAD_M)
    if p1.equals(p2):
        p0 = baseline.interpolate(arc - HEADING_LOOKAHEAD_M)
        heading = float(np.arctan2(p1.y - p0.y, p1.x - p0.x))
    else:
        heading = float(np.arctan2(p2.y - p1.y, p2.x - p1.x))
    return arc, np.array([p1.x, p1.y, heading])


@dataclass(frozen=True)
class StartingSegment:
    """get_starting_segment of one vehicle: its lane / connector, progress along the baseline, snapped pose."""

    lane_index: int
    progress: float
    snapped: np.ndarray  # (3,) x, y, heading (ego frame)
    lateral_deviation: float


def _contains(polygon: shapely.Geometry | None, x: float, y: float) -> bool:
    return polygon is not None and not polygon.is_empty and bool(shapely.contains_xy(polygon, x, y))


def starting_segment(patch: MapPatch, x: float, y: float, yaw: float, ego_heading_global: float
                     ) -> tuple[StartingSegment | None, bool]:
    """(the starting segment or None, whether the centre is in a lane or an intersection)."""
    lanes = [i for i, lane in enumerate(patch.lanes) if not lane.is_connector and _contains(lane.polygon, x, y)]
    in_lanes = bool(lanes)
    if not lanes:
        if not any(_contains(p, x, y) for p in patch.intersections.values()):
            return None, False
        in_lanes = True
        lanes = [i for i, lane in enumerate(patch.lanes) if lane.is_connector and _contains(lane.polygon, x, y)]
    lanes = [i for i in lanes if patch.lanes[i].baseline is not None and patch.lanes[i].baseline.length > 0]
    if not lanes:
        return None, in_lanes
    agent_heading = float(wrap_angle(yaw + ego_heading_global))
    poses = [nearest_pose(patch.lanes[i].baseline, x, y) for i in lanes]
    diffs = [float(wrap_angle(pose[2] + ego_heading_global)) - agent_heading for _, pose in poses]
    best = int(np.argmin(np.abs(diffs)))
    arc, pose = poses[best]
    return StartingSegment(lanes[best], arc, pose, float(np.hypot(pose[0] - x, pose[1] - y))), in_lanes


def _box_polygon(x: float, y: float, yaw: float, length: float, width: float) -> shapely.Polygon:
    return shapely.Polygon(box_corners_2d(np.array([[x, y, 0.0, length, width, 0.0, yaw]]))[0])


@dataclass(frozen=True)
class IDMAgent:
    """One IDM agent: column `column` of the vehicles, its path and initial state."""

    column: int
    path: LanePath
    progress: float
    velocity: float
    length: float
    width: float
    target_velocity: float
    initial_polygon: shapely.Polygon = field(repr=False)


@dataclass(frozen=True)
class ReactiveAgents:
    """The candidate-independent part: the current frame's vehicles (boxes (V, 7), ego frame), the IDM agents among
    them (in detection order) and the open-loop parked ones (columns)."""

    boxes: np.ndarray
    agents: tuple[IDMAgent, ...]
    parked: np.ndarray  # (P,) columns
    params: IDMParams = field(default_factory=IDMParams)

    @property
    def num_vehicles(self) -> int:
        return int(self.boxes.shape[0])


def build_reactive_agents(boxes: np.ndarray, speeds: np.ndarray, patch: MapPatch, ego_speed: float,
                          ego_heading_global: float, ego_box: shapely.Polygon, params: IDMParams | None = None
                          ) -> ReactiveAgents:
    """build_idm_agents_on_map_rails + the parked-vehicle rule on the current frame's vehicles.

    boxes: (V, 7) [x, y, z, length, width, height, yaw] in the ego frame, detection order; speeds: (V,) |v| m/s
    (NaN allowed); ego_box: the logged ego footprint at t = 0.
    """
    params = params or IDMParams()
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    occupied: list[shapely.Polygon] = [ego_box]
    agents: list[IDMAgent] = []
    parked: list[int] = []
    running_target = params.target_velocity
    for col, box in enumerate(boxes):
        x, y, yaw = float(box[0]), float(box[1]), float(box[6])
        segment, in_lanes = starting_segment(patch, x, y, yaw, ego_heading_global)
        speed = float(speeds[col])
        stationary = speed < params.stationary_speed  # NaN: not stationary
        if segment is None:
            if stationary and not in_lanes:
                parked.append(col)
            continue
        if segment.lateral_deviation > params.snap_threshold_m:
            parked.append(col)
            continue
        snapped = _box_polygon(segment.snapped[0], segment.snapped[1], segment.snapped[2], box[3], box[4])
        if any(snapped.intersects(other) for other in occupied):
            continue
        occupied.append(snapped)
        lane = patch.lanes[segment.lane_index]
        limit = float(lane.speed_limit_mps)
        valid_limit = limit == limit
        if valid_limit and limit != 0.0:
            running_target = limit
        target = limit if valid_limit and limit > 0.0 else running_target
        velocity = ego_speed if not np.isfinite(speed) else speed
        agents.append(IDMAgent(col, LanePath.of_baseline(np.asarray(lane.baseline.coords)), segment.progress,
                               velocity, float(box[3]), float(box[4]), float(target), snapped))
    return ReactiveAgents(boxes, tuple(agents), np.array(parked, dtype=np.int64), params)


class _Store:
    """Every occupancy geometry of a rollout in one growing object array (ids are global), with per-agent caches
    keyed by exact (progress, velocity) floats."""

    def __init__(self, num_agents: int) -> None:
        self.array = np.empty(64, dtype=object)
        self.size = 0
        self.keys: list[dict[tuple[float, float], int]] = [{} for _ in range(num_agents)]

    def add(self, geometries: list[shapely.Geometry] | np.ndarray) -> np.ndarray:
        n = len(geometries)
        if self.size + n > len(self.array):
            grown = np.empty(max(2 * len(self.array), self.size + n), dtype=object)
            grown[:self.size] = self.array[:self.size]
            self.array = grown
        ids = np.arange(self.size, self.size + n)
        self.array[ids] = list(geometries)
        self.size += n
        return ids

    def indices(self, agent: int, progress: np.ndarray, velocity: np.ndarray, make) -> np.ndarray:
        """Ids of the agent's geometries of (progress, velocity) pairs; `make(p, v)` builds the missing ones."""
        cache = self.keys[agent]
        keys = list(zip(progress.tolist(), velocity.tolist(), strict=True))
        missing = list(dict.fromkeys(k for k in keys if k not in cache))
        if missing:
            made = make(np.array([k[0] for k in missing]), np.array([k[1] for k in missing]))
            for k, i in zip(missing, self.add(made), strict=True):
                cache[k] = int(i)
        return np.array([cache[k] for k in keys], dtype=np.int64)


def _lines(parts: list[np.ndarray]) -> np.ndarray:
    """Linestrings of ragged coordinate arrays, in one shapely call."""
    coords = np.concatenate(parts, axis=0)
    index = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
    return shapely.linestrings(coords, indices=index)


def _boxes(poses: np.ndarray, length: float, width: float) -> np.ndarray:
    n = len(poses)
    return shapely.polygons(box_corners_2d(np.column_stack([poses[:, 0], poses[:, 1], np.zeros(n),
                                                            np.full(n, length), np.full(n, width), np.zeros(n),
                                                            poses[:, 2]])))


def simulate_reactive(setup: ReactiveAgents, ego_poses: np.ndarray, ego_speed: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The vehicles' boxes under IDM for M ego rollouts.

    ego_poses: (M, T, 3) rear-axle states 0 .. T - 1 (T = 41), ego frame; ego_speed: (M, T).
    Returns boxes (M, T, V, 7) and valid (M, T, V): t = 0 is the logged frame, t >= 1 the IDM agents, the parked
    vehicles (unless an active agent's box meets them) and nothing else.
    """
    params = setup.params
    m, t = ego_poses.shape[:2]
    v_count = setup.num_vehicles
    boxes = np.full((m, t, v_count, 7), np.nan)
    valid = np.zeros((m, t, v_count), dtype=bool)
    boxes[:, 0] = setup.boxes[None]
    valid[:, 0] = True
    agents = setup.agents
    n = len(agents)
    parked_polygons = [shapely.Polygon(box_corners_2d(setup.boxes[c][None])[0]) for c in setup.parked]
    if n == 0:
        if len(setup.parked):
            boxes[:, 1:, setup.parked] = setup.boxes[setup.parked][None, None]
            valid[:, 1:, setup.parked] = True
        return boxes, valid
    progress = np.array([[a.progress for a in agents]] * m, dtype=np.float64)  # (M, N)
    velocity = np.array([[a.velocity for a in agents]] * m, dtype=np.float64)
    active = np.ones((m, n), dtype=bool)
    store = _Store(n)
    # each agent's occupancy geometry: its snapped box before its first step
    geom_id = np.repeat(store.add([a.initial_polygon for a in agents])[None], m, axis=0)
    rear_half = np.array([a.length / 2 for a in agents])
    buffer_cache: list[dict[float, shapely.Geometry]] = [{} for _ in agents]
    rows_all = np.arange(m)

    def footprints(j: int, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """IDMAgent.projected_footprint of (progress, velocity) pairs (trim_path's cases, vectorised)."""
        a = agents[j]
        path = a.path
        box = _boxes(path.state_at(path.clamp(p)), a.length, a.width)
        start = path.clamp(p - a.length / 2)
        end = path.clamp(p + a.length / 2 + v * params.headway_s)
        last_index = len(path.progress) - 1
        front = np.searchsorted(path.progress, start, side="right")  # first point beyond start
        back = np.searchsorted(path.progress, end, side="left") - 1  # last point before end
        states = path.state_at(np.concatenate([start, end]))[:, :2]
        at_end = front > last_index  # nothing beyond start: the last two points
        at_start = ~at_end & (back < 0)  # nothing before end: the first two points
        normal = ~(at_end | at_start)
        lines = np.empty(len(p), dtype=object)
        if normal.any():
            lines[normal] = _ragged_lines(front[normal], back[normal], states[:len(p)][normal],
                                          states[len(p):][normal], path.xy)
        if at_end.any():
            lines[at_end] = shapely.linestrings(path.xy[-2:])
        if at_start.any():
            lines[at_start] = shapely.linestrings(path.xy[:2])
        return shapely.union(shapely.buffer(lines, a.width / 2, cap_style="flat"), box)

    def path_buffers(j: int, p: np.ndarray) -> np.ndarray:
        """The path to go from each progress, buffered by half the width (flat caps)."""
        cache = buffer_cache[j]
        missing = [float(x) for x in p if float(x) not in cache]
        if missing:
            a = agents[j]
            path = a.path
            q = path.clamp(np.array(missing))
            front = np.searchsorted(path.progress, q, side="right")
            beyond = front > len(path.progress) - 1  # nothing beyond: the last two points
            lines = np.empty(len(q), dtype=object)
            if (~beyond).any():
                lines[~beyond] = _ragged_lines(front[~beyond], np.full(int((~beyond).sum()), len(path.progress) - 1),
                                               path.state_at(q[~beyond])[:, :2], None, path.xy)
            if beyond.any():
                lines[beyond] = shapely.linestrings(path.xy[-2:])
            for x, geometry in zip(missing, shapely.buffer(lines, a.width / 2, cap_style="flat"), strict=True):
                cache[x] = geometry
        out = np.empty(len(p), dtype=object)
        out[:] = [cache[float(x)] for x in p]
        return out

    def pose_of(j: int, p: np.ndarray) -> np.ndarray:
        a = agents[j]
        return a.path.state_at(a.path.clamp(p))

    pose = np.stack([np.repeat(pose_of(j, np.array([a.progress]))[None], m, axis=0)[:, 0]
                     for j, a in enumerate(agents)], axis=1)  # (M, N, 3) each agent's pose at its progress

    for step in range(1, t):
        ego = ego_poses[:, step - 1]  # the previous state (the policy's ego_future_trajectory[step - 1])
        ego_v = ego_speed[:, step - 1]
        ego_polygons = _boxes(ego, EGO_LENGTH, EGO_WIDTH)  # centred at the rear axle: CarFootprint(center=rear axle)
        # _filter_agents_out_of_range: agent centres (at their current progress) vs the ego "centre"
        far = np.hypot(pose[..., 0] - ego[:, None, 0], pose[..., 1] - ego[:, None, 1]) > params.radius_m
        active &= ~far
        for j in range(n):
            rows = np.flatnonzero(active[:, j])
            if len(rows) == 0:
                continue
            p_rows, v_rows = progress[rows, j], velocity[rows, j]
            uniq_p, inv_p = np.unique(p_rows, return_inverse=True)
            buffers = path_buffers(j, uniq_p)
            own = geom_id[rows, j]
            # other agents meeting the path to go (pairs deduplicated by (buffer, geometry id))
            others = np.delete(np.arange(n), j)
            r_idx, c_idx = np.nonzero(active[rows][:, others])
            dist = np.full((len(rows), n - 1), np.inf)
            if len(r_idx):
                gid = geom_id[rows[r_idx], others[c_idx]]
                _, first, inverse = np.unique(inv_p[r_idx] * store.size + gid, return_index=True,
                                              return_inverse=True)
                hit = shapely.intersects(buffers[inv_p[r_idx[first]]], store.array[gid[first]])[inverse]
                if hit.any():
                    hr, hc, hg = r_idx[hit], c_idx[hit], gid[hit]
                    _, first2, inverse2 = np.unique(own[hr] * store.size + hg, return_index=True,
                                                    return_inverse=True)
                    dist[hr, hc] = shapely.distance(store.array[own[hr[first2]]], store.array[hg[first2]])[inverse2]
            if n > 1:
                nearest = np.argmin(dist, axis=1)  # the first of equally near ones, in agent order
                lead = others[nearest]
                best_dist = dist[np.arange(len(rows)), nearest]
            else:
                lead = np.zeros(len(rows), dtype=np.int64)
                best_dist = np.full(len(rows), np.inf)
            best_speed = velocity[rows, lead]
            best_heading = pose[rows, lead, 2]
            ego_hit = shapely.intersects(buffers[inv_p], ego_polygons[rows])
            if ego_hit.any():
                hs = np.flatnonzero(ego_hit)
                d = shapely.distance(store.array[own[hs]], ego_polygons[rows[hs]])
                better = d < best_dist[hs]
                bs = hs[better]
                best_dist[bs] = d[better]
                best_speed[bs] = ego_v[rows[bs]]
                best_heading[bs] = ego[rows[bs], 2]
            led = np.isfinite(best_dist)
            gap = np.where(led, best_dist, agents[j].path.end - p_rows)
            lead_speed = np.where(led, best_speed * np.cos(wrap_angle(best_heading - pose[rows, j, 2])), 0.0)
            lead_half = np.where(led, 0.0, rear_half[j])
            new_p, new_v = idm_step(p_rows, v_rows, gap, lead_speed, lead_half, agents[j].target_velocity, params)
            progress[rows, j] = new_p
            velocity[rows, j] = new_v
            pose[rows, j] = pose_of(j, new_p)
            geom_id[rows, j] = store.indices(j, new_p, new_v, lambda p, v, j=j: footprints(j, p, v))
        # the observation of this step
        agent_boxes = []
        for j, a in enumerate(agents):
            rows = np.flatnonzero(active[:, j])
            if len(rows) == 0:
                continue
            box = boxes[rows, step, a.column]
            box[:] = setup.boxes[a.column]
            box[:, 0], box[:, 1], box[:, 6] = pose[rows, j, 0], pose[rows, j, 1], pose[rows, j, 2]
            boxes[rows, step, a.column] = box
            valid[rows, step, a.column] = True
            agent_boxes.append(a.column)
        if len(setup.parked):
            shown = np.ones((m, len(setup.parked)), dtype=bool)
            if agent_boxes:
                cols = np.array(agent_boxes)
                polys = np.full((m, len(cols)), None, dtype=object)
                ok = valid[:, step, cols]
                r, c = np.nonzero(ok)
                polys[r, c] = shapely.polygons(box_corners_2d(boxes[r, step, cols[c]]))
                for i, polygon in enumerate(parked_polygons):
                    hit = np.zeros((m, len(cols)), dtype=bool)
                    hit[r, c] = shapely.intersects(polys[r, c], polygon)
                    shown[:, i] = ~hit.any(axis=1)
            for i, col in enumerate(setup.parked):
                rows = rows_all[shown[:, i]]
                boxes[rows, step, col] = setup.boxes[col]
                valid[rows, step, col] = True
    return boxes, valid
