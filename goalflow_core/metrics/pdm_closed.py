"""PDM-Closed, NAVSIM v1.1's EP (ego progress) reference, run once per scene. Pure functions, no I/O.

Written from NAVSIM's definitions (metric_cache_processor.py, pdm_planner/abstract_pdm_closed_planner.py,
proposal/{pdm_generator,batch_idm_policy}.py, observation/{pdm_observation,pdm_object_manager}.py, and
evaluate/pdm_score.py for how the cached trajectory is used). Everything is in the current ego frame (rear axle at
the origin, heading 0, metres, seconds):

1. route: `lane_graph.correct_route` (Fix 1/2/3) on the patch's route; route lanes = the interior lanes of the
   corrected roadblocks; the starting lane and the Dijkstra centerline (`lane_graph`);
2. observation: the current detections within 100 m of the ego centre (nearest 50 vehicles, 25 pedestrians,
   10 bicycles, 50 static objects), agents moved at constant velocity along their heading (flipped when they drive
   backwards), sampled every 0.2 s and held for the odd 0.1 s steps; red-light lane connectors on the route are
   static obstacles for the generator only; tracks that overlap the ego now are ignored;
3. proposals: 5 IDM policies (target speed = the starting lane's speed limit, or 15 m/s without one, x 0.2 .. 1.0)
   on 3 paths (the centerline, and its parallels at -1 m and +1 m), unrolled at 0.1 s for 40 steps with the
   leading obstacle (the nearest one ahead in the path's corridor) refreshed every second step;
4. each proposal tracked by the LQR + kinematic bicycle from the logged ego state (metrics.states) and scored by
   `pdm.score_states` against that observation; EP normalised over the 15 proposals (NAVSIM's
   `_aggregate_scores`); the best score wins (first on ties).
The reference trajectory is the winner's unrolled (unsimulated) poses at 0, 0.1, ..., 4.0 s: what `pdm_score`
samples from the cached 5 s trajectory (its last second never enters the score, so it is not unrolled).

NAVSIM behaviours kept on purpose (they change the output):
- the leading-obstacle row of step 1 is the zero-initialised one (the update rate of 2 skips step 1, which copies
  step 0), so the first IDM step always sees an obstacle at progress 0 and brakes (at most 3 m/s^2);
- one leading-obstacle record is shared by a path's proposals within a step, so a field not written for a
  proposal (the velocity when nothing is ahead or for a red light, the rear length) keeps the previous
  proposal's value;
- the reference's first pose is the ego projected onto the chosen path, not the ego pose itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import shapely

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Annotations, Scene
from goalflow_core.errors import MapError
from goalflow_core.geometry import (
    EGO_LENGTH,
    EGO_REAR_AXLE_TO_CENTER,
    EGO_WIDTH,
    box_corners_2d,
    ego_corners,
    wrap_angle,
)
from goalflow_core.metrics import lane_graph as lg
from goalflow_core.metrics.observation import AGENT_CLASS_NAMES, AgentObservation
from goalflow_core.metrics.pdm import (
    VERSION_V1_1,
    VERSION_V2_2,
    MetricsConfig,
    TrajectoryMetrics,
    aggregate_pdms,
    build_scene_context,
    normalised_progress,
    score_states,
)
from goalflow_core.metrics.route import RouteCenterline
from goalflow_core.metrics.states import (
    STATE_MODE_LQR,
    EgoStates,
    LQRParams,
    sample_times,
    simulate_lqr_reference,
)
from goalflow_core.metrics.v2.epdms import EPDMSWeights, normalised_progress_v2, scorer_rows

CENTERLINE_PDM_CLOSED = "PDM-Closed's Dijkstra centerline over the corrected route's lanes (NAVSIM v1.1)"
RED_LIGHT_PREFIX = "red_light_"


@dataclass(frozen=True)
class PDMClosedConfig:
    """NAVSIM v1.1's PDM-Closed constants, by name (metric_cache_processor.py and the classes it builds)."""

    interval_s: float = 0.1
    trajectory_num_poses: int = 50  # future_sampling: 5 s (the corridor length uses it)
    proposal_num_poses: int = 40  # proposal_sampling: 4 s
    output_num_poses: int = 40  # pdm_score samples the cached trajectory at 0 .. 4 s
    map_radius_m: float = 100.0
    # BatchIDMPolicy
    speed_limit_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    fallback_target_velocity_mps: float = 15.0
    min_gap_to_lead_agent_m: float = 1.0
    headway_time_s: float = 1.5
    accel_max_mps2: float = 1.5
    decel_max_mps2: float = 3.0
    idm_acceleration_exponent: float = 10.0
    lateral_offsets_m: tuple[float, ...] = (-1.0, 1.0)
    # PDMGenerator / PDMObservation
    leading_agent_update_rate: int = 2
    observation_sample_res: int = 2
    # PDMObjectManager
    max_vehicles: int = 50
    max_pedestrians: int = 25
    max_bicycles: int = 10
    max_static_objects: int = 50
    # route correction and centerline (route_utils, abstract_pdm_planner)
    roadblock_candidate_radius_m: float = lg.ROADBLOCK_CANDIDATE_RADIUS_M
    heading_error_threshold_rad: float = lg.HEADING_ERROR_THRESHOLD_RAD
    displacement_error_threshold_m: float = lg.DISPLACEMENT_ERROR_THRESHOLD_M
    search_depth_backward: int = lg.SEARCH_DEPTH_BACKWARD
    search_depth_forward: int = lg.SEARCH_DEPTH_FORWARD
    dijkstra_search_depth: int = lg.DIJKSTRA_SEARCH_DEPTH
    # PDMScorer (v1.1 defaults) and the tracker
    metrics: MetricsConfig = field(default_factory=lambda: MetricsConfig(version=VERSION_V1_1,
                                                                         state_mode=STATE_MODE_LQR))
    lqr: LQRParams = field(default_factory=LQRParams)

    @property
    def observation_num_samples(self) -> int:
        """Forecast length in steps: the proposals + 1 s for TTC, at least the trajectory (PDMObservation)."""
        extra = self.proposal_num_poses + int(round(1.0 / self.interval_s))
        return extra if extra > self.trajectory_num_poses else self.trajectory_num_poses


@dataclass(frozen=True)
class ForecastObjects:
    """The current detections PDM-Closed sees, in the order of its occupancy maps (static, then vehicles,
    pedestrians, bicycles, each nearest first). K objects.

    Attributes:
        tokens: K track tokens.
        boxes: (K, 7) float64 [x, y, z, length, width, height, yaw] now, current ego frame.
        names: (K,) class names.
        is_agent: (K,) bool, vehicle / pedestrian / bicycle (moved at constant velocity); else static.
        speed: (K,) float64 |v| m/s now.
        velocity_xy: (K, 2) float64 forecast velocity: |v| along the heading, flipped when driving backwards
            (0 for static objects).
    """

    tokens: tuple[str, ...]
    boxes: np.ndarray
    names: np.ndarray
    is_agent: np.ndarray
    speed: np.ndarray
    velocity_xy: np.ndarray

    def corners_at(self, t: float) -> np.ndarray:
        """(K, 4, 2) box corners at t seconds."""
        return box_corners_2d(self.boxes) + (self.velocity_xy * t)[:, None, :]

    def subset(self, keep: np.ndarray) -> ForecastObjects:
        idx = np.flatnonzero(keep)
        return ForecastObjects(tuple(self.tokens[i] for i in idx), self.boxes[idx], self.names[idx],
                               self.is_agent[idx], self.speed[idx], self.velocity_xy[idx])


def forecast_objects(annotations: Annotations, config: PDMClosedConfig = PDMClosedConfig()) -> ForecastObjects:
    """Select and forecast the current detections (PDMObservation._get_object_manager, PDMObjectManager)."""
    boxes = np.asarray(annotations.boxes_ego, dtype=np.float64).reshape(-1, 7)
    names = np.asarray(annotations.names, dtype=object).reshape(-1)
    velocity = np.asarray(annotations.velocities_ego, dtype=np.float64).reshape(-1, 3)[:, :2]
    center = np.array([EGO_REAR_AXLE_TO_CENTER, 0.0])
    distance = np.hypot(boxes[:, 0] - center[0], boxes[:, 1] - center[1])
    within = distance <= config.map_radius_m
    is_agent = np.array([str(n) in AGENT_CLASS_NAMES for n in names], dtype=bool)
    order: list[int] = []
    groups = [(~is_agent, config.max_static_objects)]
    groups += [(names == kind, limit) for kind, limit in (("vehicle", config.max_vehicles),
                                                          ("pedestrian", config.max_pedestrians),
                                                          ("bicycle", config.max_bicycles))]
    for mask, limit in groups:
        idx = np.flatnonzero(mask & within)
        order.extend(idx[np.argsort(distance[idx], kind="stable")][:limit].tolist())
    sel = np.array(order, dtype=np.int64)
    speed = np.hypot(velocity[sel, 0], velocity[sel, 1])
    heading = boxes[sel, 6]
    forward = np.abs(wrap_angle(heading - np.arctan2(velocity[sel, 1], velocity[sel, 0]))) < np.pi / 2
    track_heading = np.where(forward, heading, heading + np.pi)
    velocity_xy = np.stack([np.cos(track_heading), np.sin(track_heading)], axis=-1) * speed[:, None]
    velocity_xy[~is_agent[sel]] = 0.0
    tokens = tuple(str(annotations.track_tokens[i]) for i in sel)
    return ForecastObjects(tokens, boxes[sel], names[sel], is_agent[sel], speed, velocity_xy)


def forecast_observation(objects: ForecastObjects, config: PDMClosedConfig = PDMClosedConfig()) -> AgentObservation:
    """The scorer's 10 Hz view of the forecast: boxes at 0 .. 5 s, each step holding the last 0.2 s sample
    (PDMObservation.__getitem__ maps step i to sample i // 2)."""
    steps = config.observation_num_samples
    res = config.observation_sample_res
    times = sample_times(steps * config.interval_s, config.interval_s)
    held = (np.arange(len(times)) // res) * res * config.interval_s  # (T,)
    k = len(objects.tokens)
    boxes = np.repeat(objects.boxes[None], len(times), axis=0)
    boxes[..., :2] += held[:, None, None] * objects.velocity_xy[None]
    return AgentObservation(times, boxes, np.ones((len(times), k), dtype=bool), objects.tokens,
                            np.asarray(objects.names, dtype=object), objects.is_agent.copy(), objects.speed.copy())


def red_light_obstacles(graph: lg.LaneGraph, traffic_lights: Sequence[tuple[str, bool]],
                        route_lane_ids: Sequence[str]) -> list[tuple[str, shapely.Geometry]]:
    """(token, polygon) of the red lane connectors on the route (PDMObservation._get_traffic_light_geometries)."""
    route = set(route_lane_ids)
    out = []
    for connector_id, is_red in traffic_lights:
        cid = str(connector_id)
        if is_red and cid in route and cid in graph.lanes:
            out.append((f"{RED_LIGHT_PREFIX}{cid}", graph.lanes[cid].polygon))
    return out


# --------------------------------------------------------------------------------------------- proposals
@dataclass(frozen=True)
class Proposals:
    """P = paths x policies proposals, path-major (index = path * num_policies + policy).

    Attributes:
        poses: (P, 41, 3) float64 unrolled rear-axle poses at 0 .. 4 s (row 0 = the ego projected on the path).
        progress: (P, 41) float64 IDM progress along each proposal's path, metres.
        velocity: (P, 41) float64 IDM speed m/s.
        target_speed: (P,) float64 m/s.  lateral_offset: (P,) float64 metres (left positive).
    """

    poses: np.ndarray
    progress: np.ndarray
    velocity: np.ndarray
    target_speed: np.ndarray
    lateral_offset: np.ndarray


def _idm_step(progress: np.ndarray, velocity: np.ndarray, lead: np.ndarray, target: np.ndarray,
              config: PDMClosedConfig) -> tuple[np.ndarray, np.ndarray]:
    """One forward-Euler IDM step (BatchIDMPolicy.propagate); lead (P, 3) = progress, velocity, rear length."""
    gap_min, headway = config.min_gap_to_lead_agent_m, config.headway_time_s
    a, b = config.accel_max_mps2, config.decel_max_mps2
    s_star = gap_min + velocity * headway + velocity * (velocity - lead[:, 1]) / (2.0 * np.sqrt(a * b))
    s_alpha = np.maximum(lead[:, 0] - progress - lead[:, 2], gap_min)
    with np.errstate(divide="ignore", invalid="ignore"):
        accel = a * (1.0 - (velocity / target) ** config.idm_acceleration_exponent - (s_star / s_alpha) ** 2)
    accel = np.clip(accel, -b, a)
    return progress + config.interval_s * velocity, velocity + config.interval_s * accel


def _ego_box(pose: np.ndarray) -> shapely.Geometry:
    return shapely.polygons(ego_corners(np.asarray(pose, dtype=np.float64).reshape(1, 3))[0])


def unroll_proposals(paths: Sequence[lg.DiscretePath], lateral_offsets: Sequence[float], target_speeds: np.ndarray,
                     ego_speed: float, objects: ForecastObjects, red_lights: Sequence[tuple[str, shapely.Geometry]],
                     config: PDMClosedConfig = PDMClosedConfig()) -> Proposals:
    """PDMGenerator.generate_proposals: IDM policies unrolled along each path for `proposal_num_poses` steps.

    `objects` must already exclude the tracks that overlap the ego now. The corridor of a path is its vertices
    from the ego's progress over max(target) x 5 s, buffered by half the ego width (square caps); obstacles meeting
    it are projected (centroid) on the path, and for each proposal the nearest one ahead of its progress (by
    polygon distance from the ego box of the previous step) becomes the leader, with its speed projected on the
    ego heading (0 for static objects, unchanged for red lights).
    """
    n_pol = len(target_speeds)
    steps = config.proposal_num_poses
    dt = config.interval_s
    rate = config.leading_agent_update_rate
    poses = np.zeros((len(paths) * n_pol, steps + 1, 3))
    progress = np.zeros((len(paths) * n_pol, steps + 1))
    velocity = np.zeros_like(progress)
    red_polygons = [polygon for _, polygon in red_lights]
    num_objects = len(objects.tokens)
    corridor_length = abs(float(np.max(target_speeds))) * config.trajectory_num_poses * dt
    polygon_cache: dict[int, np.ndarray] = {}

    def obstacles_at(time_idx: int) -> np.ndarray:
        sample = (time_idx // config.observation_sample_res) * config.observation_sample_res
        if sample not in polygon_cache:
            polys = shapely.polygons(objects.corners_at(sample * dt)) if num_objects else np.zeros(0, dtype=object)
            polygon_cache[sample] = np.concatenate([polys, np.array(red_polygons, dtype=object)])
        return polygon_cache[sample]

    corridors = []
    for path_idx, path in enumerate(paths):
        rows = slice(path_idx * n_pol, (path_idx + 1) * n_pol)
        start = float(path.project(np.zeros((1, 2)))[0])
        progress[rows, 0] = start
        velocity[rows, 0] = ego_speed
        poses[rows, 0] = path.interpolate([start])[0]
        corridor = path.substring(start, start + corridor_length).buffer(EGO_WIDTH / 2, cap_style="square")
        shapely.prepare(corridor)
        corridors.append(corridor)
    targets = np.tile(np.asarray(target_speeds, dtype=np.float64), len(paths))
    lead = np.zeros((len(paths) * n_pol, 3))  # step 0's rows stay zero: step 1 copies them
    for t in range(1, steps + 1):
        if t % rate == 0:
            polygons = obstacles_at(t)
            ego_boxes = shapely.polygons(ego_corners(poses[:, t - 1]))  # (P,) ego boxes of step t-1
            lead = np.zeros_like(lead)
            for path_idx, path in enumerate(paths):
                base = path_idx * n_pol
                hit = np.flatnonzero(shapely.intersects(corridors[path_idx], polygons)) if len(polygons) \
                    else np.zeros(0, dtype=np.int64)
                if len(hit):
                    hit_progress = path.project(shapely.get_coordinates(shapely.centroid(polygons[hit])))
                    distances = shapely.distance(ego_boxes[base:base + n_pol, None], polygons[hit][None, :])
                    ahead = hit_progress[None, :] > progress[base:base + n_pol, t - 1, None]
                    distances = np.where(ahead, distances, np.inf)  # (n_pol, H)
                record = np.zeros(3)  # shared by the path's proposals within this step, as in the reference
                for p in range(n_pol):
                    row = base + p
                    if len(hit) and ahead[p].any():
                        j = int(np.argmin(distances[p]))  # first of the nearest, in occupancy-map order
                        nearest = int(hit[j])
                        record[0] = progress[row, t - 1] + float(distances[p, j])
                        if nearest < num_objects:  # not a red light
                            if objects.is_agent[nearest]:
                                relative = objects.boxes[nearest, 6] - poses[row, t - 1, 2]
                                record[1] = objects.speed[nearest] * np.cos(relative)
                            else:
                                record[1] = 0.0
                    else:
                        record[0] = path.line.length
                        record[2] = EGO_LENGTH / 2
                    lead[row] = record
        progress[:, t], velocity[:, t] = _idm_step(progress[:, t - 1], velocity[:, t - 1], lead, targets, config)
        for path_idx, path in enumerate(paths):
            rows = slice(path_idx * n_pol, (path_idx + 1) * n_pol)
            poses[rows, t] = path.interpolate(progress[rows, t])
    offsets = np.repeat(np.asarray(lateral_offsets, dtype=np.float64), n_pol)
    return Proposals(poses, progress, velocity, targets, offsets)


def simulate_reference(reference: np.ndarray, ego_velocity: np.ndarray, ego_acceleration: np.ndarray,
                       params: LQRParams | None = None) -> EgoStates:
    """LQR + kinematic bicycle tracking full 41-pose references (B, 41, 3) from the logged ego state at the
    origin (PDMSimulator.simulate_proposals); row 0 of each reference is used as given."""
    return simulate_lqr_reference(reference, ego_velocity, ego_acceleration, params)


# --------------------------------------------------------------------------------------------- the reference
@dataclass(frozen=True)
class PDMClosedReference:
    """PDM-Closed's output for one scene, current ego frame (rear axle, x forward, y left).

    Attributes:
        poses: (41, 3) float64 rear-axle (x, y, heading) at 0, 0.1, ..., 4.0 s: the chosen proposal's unrolled
            poses, i.e. the cached trajectory as pdm_score samples it. Row 0 is the ego projected onto the chosen
            path (NAVSIM's trajectory starts there), not (0, 0, 0).
        states: the chosen proposal tracked by the LQR + bicycle from the logged ego state (1, 41): exactly the
            states pdm_score re-simulates for the reference (score them against the GT observation for its EP).
        centerline: PDM-Closed's Dijkstra centerline (the EP line), `lane_ids` = the lanes Dijkstra chained.
        route_roadblock_ids: the corrected route (Fix 1/2/3), duplicates removed.
        route_lane_ids: the lanes and lane connectors of the corrected route's roadblocks (the scorer's on-route
            lanes).
        starting_lane_id: the lane PDM-Closed starts from.  centerline_reached_route_end: Dijkstra reached the
            last roadblock of its window (else it returned the deepest path).
        speed_limit_mps: the starting lane's speed limit (None -> the 15 m/s fallback was used).
        proposal_index / target_speed_mps / lateral_offset_m: the chosen proposal.
        proposal_scores: (P,) float64 PDM-Closed's scores of its proposals (EP normalised over them).
        proposal_poses: (P, 41, 3) float64 unrolled poses of every proposal.
        proposal_target_speeds / proposal_lateral_offsets: (P,) float64.
        red_light_ids: the red route lane connectors treated as obstacles.
        ignored_track_tokens: tracks overlapping the ego now (ignored by the generator and the scorer).
    """

    poses: np.ndarray
    states: EgoStates
    centerline: RouteCenterline
    route_roadblock_ids: tuple[str, ...]
    route_lane_ids: frozenset[str]
    starting_lane_id: str
    centerline_reached_route_end: bool
    speed_limit_mps: float | None
    proposal_index: int
    target_speed_mps: float
    lateral_offset_m: float
    proposal_scores: np.ndarray
    proposal_poses: np.ndarray
    proposal_target_speeds: np.ndarray
    proposal_lateral_offsets: np.ndarray
    red_light_ids: tuple[str, ...] = ()
    ignored_track_tokens: tuple[str, ...] = ()


def _aggregate(metrics: TrajectoryMetrics, config: MetricsConfig) -> np.ndarray:
    """PDMScorer._aggregate_scores over the proposals: EP normalised by the best proposal's progress x
    multipliers (the pairwise rule with that best as the reference). Under v2.2 (`_aggregate_pdm_scores` at
    refs/tags/v2.2): multipliers NC x DAC x DDC x TLC, EP = clip(raw / max(raw x multipliers), 0, 1) (1 for all
    at most 5 m), the score (5 EP + 5 TTC + 2 LK + 2 HC) / 14 (no past trajectory: HC = 1)."""
    if config.version == VERSION_V2_2:
        multiplier = metrics.nc * metrics.dac * metrics.ddc * metrics.tlc
        ep = normalised_progress_v2(metrics.ep_raw_m, multiplier, config.progress_distance_threshold)
        weights = EPDMSWeights(config.progress_weight, config.ttc_weight, config.lane_keeping_weight,
                               config.history_comfort_weight, config.extended_comfort_weight)
        return scorer_rows(metrics.nc, metrics.dac, metrics.ddc, metrics.tlc, ep, metrics.ttc, metrics.lk,
                           metrics.hc, weights).pdm_score
    multiplier = metrics.nc * metrics.dac
    weighted_progress = metrics.ep_raw_m * multiplier
    ep = normalised_progress(weighted_progress, multiplier, float(weighted_progress.max()),
                             config.progress_distance_threshold)
    return aggregate_pdms(multiplier, ep, metrics.ttc, metrics.comfort, config)


def pdm_closed_reference(map_patch: MapPatch, annotations: Annotations, ego_velocity: np.ndarray,
                         ego_acceleration: np.ndarray, traffic_lights: Sequence[tuple[str, bool]] = (),
                         config: PDMClosedConfig = PDMClosedConfig()) -> PDMClosedReference:
    """Run PDM-Closed on one scene.

    Args:
        map_patch: the map around the current pose (ego frame), with `route_roadblock_ids` and `roadblock_edges`.
        annotations: the current frame's detections in the current ego frame (boxes (N, 7), velocities (N, 3)).
        ego_velocity / ego_acceleration: (2,) logged rear-axle (longitudinal, lateral) m/s and m/s^2.
        traffic_lights: (lane connector id, is_red) of the current frame.
    Raises:
        MapError: no roadblock near the ego or no lane on the route (PDM-Closed cannot start).
    """
    graph = lg.lane_graph_of(map_patch)
    ego_pose = np.zeros(3)
    try:
        route = lg.correct_route(graph, map_patch.route_roadblock_ids, ego_pose, config.search_depth_backward,
                                 config.search_depth_forward)
    except ValueError as exc:
        raise MapError(f"PDM-Closed cannot start: {exc}") from exc
    route = list(dict.fromkeys(route))
    lanes = lg.route_lanes(graph, route)
    footprint = _ego_box(ego_pose)
    start = lg.starting_lane(lanes, ego_pose, np.array([EGO_REAR_AXLE_TO_CENTER, 0.0]), footprint)
    if start is None:
        raise MapError("PDM-Closed cannot start: no lane on the (corrected) route in the map patch")
    centerline, plan, reached = lg.discrete_centerline(graph, route, start, config.dijkstra_search_depth)
    route_lane_ids = [lane.id for lane in lanes]

    objects = forecast_objects(annotations, config)
    red_lights = red_light_obstacles(graph, traffic_lights, route_lane_ids)
    # v2.2's scorer checks TLC against every red route connector of the observation, the current statuses held
    # at every step (PDMObservation.update), the ones the ego lies within included.
    scored_red_lights = tuple(tuple((token[len(RED_LIGHT_PREFIX):], polygon) for token, polygon in red_lights)
                              for _ in range(config.proposal_num_poses + 1))
    # Obstacles overlapping the ego now are ignored from then on (red lights only when the ego lies within).
    overlap = shapely.intersects(footprint, shapely.polygons(objects.corners_at(0.0))) if objects.tokens \
        else np.zeros(0, dtype=bool)
    ignored = tuple(t for t, hit in zip(objects.tokens, overlap, strict=True) if hit)
    objects = objects.subset(~overlap)
    red_lights = [(token, polygon) for token, polygon in red_lights if not footprint.within(polygon)]

    speed_limit = None if not np.isfinite(start.speed_limit_mps) else float(start.speed_limit_mps)
    base_speed = config.fallback_target_velocity_mps if speed_limit is None else speed_limit
    targets = np.asarray(config.speed_limit_fractions, dtype=np.float64) * base_speed
    paths = [centerline] + [centerline.parallel(offset) for offset in config.lateral_offsets_m]
    offsets = [0.0, *config.lateral_offsets_m]
    v = np.asarray(ego_velocity, dtype=np.float64)[:2]
    acc = np.asarray(ego_acceleration, dtype=np.float64)[:2]
    proposals = unroll_proposals(paths, offsets, targets, float(v[0]), objects, red_lights, config)

    states = simulate_reference(proposals.poses, v, acc, config.lqr)
    centerline_ref = RouteCenterline(centerline.line, tuple(lane.id for lane in plan), CENTERLINE_PDM_CLOSED)
    context = build_scene_context(replace(map_patch, route_roadblock_ids=tuple(route)),
                                  forecast_observation(objects, config), v, acc, centerline=centerline_ref,
                                  red_lights=scored_red_lights if config.metrics.version == VERSION_V2_2 else ())
    metrics = score_states(states, context, config.metrics)
    scores = _aggregate(metrics, config.metrics)
    best = int(np.argmax(scores))
    n_out = config.output_num_poses + 1
    chosen = EgoStates(states.poses[best:best + 1, :n_out], states.velocity[best:best + 1, :n_out],
                       states.acceleration[best:best + 1, :n_out], states.steering_angle[best:best + 1, :n_out],
                       states.times_s[:n_out], states.state_mode)
    return PDMClosedReference(
        poses=proposals.poses[best, :n_out].copy(), states=chosen, centerline=centerline_ref,
        route_roadblock_ids=tuple(route), route_lane_ids=frozenset(route_lane_ids), starting_lane_id=start.id,
        centerline_reached_route_end=reached, speed_limit_mps=speed_limit, proposal_index=best,
        target_speed_mps=float(proposals.target_speed[best]), lateral_offset_m=float(proposals.lateral_offset[best]),
        proposal_scores=scores, proposal_poses=proposals.poses[:, :n_out],
        proposal_target_speeds=proposals.target_speed, proposal_lateral_offsets=proposals.lateral_offset,
        red_light_ids=tuple(token[len(RED_LIGHT_PREFIX):] for token, _ in red_lights), ignored_track_tokens=ignored,
    )


def pdm_closed_reference_from_scene(scene: Scene, map_patch: MapPatch,
                                    config: PDMClosedConfig = PDMClosedConfig()) -> PDMClosedReference:
    """PDM-Closed on a Scene's current frame: its detections, traffic lights and logged ego dynamics."""
    frame = scene.current_frame
    return pdm_closed_reference(map_patch, frame.annotations, frame.ego.velocity_ego, frame.ego.acceleration_ego,
                                frame.traffic_lights, config)


__all__ = [
    "CENTERLINE_PDM_CLOSED", "ForecastObjects", "PDMClosedConfig", "PDMClosedReference", "Proposals",
    "forecast_objects", "forecast_observation", "pdm_closed_reference", "pdm_closed_reference_from_scene",
    "red_light_obstacles", "simulate_reference", "unroll_proposals",
]
