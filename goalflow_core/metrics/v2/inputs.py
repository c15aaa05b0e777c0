"""What NAVSIM v2.2's metric cache and log-replay traffic policy take from a scene, beyond v1.1's (issue 25).

Read from refs/tags/v2.2 (metric_cache_processor.py, pdm_observation.py, log_replay_traffic_agents.py):
- observation: the GT boxes of frames cur .. cur + 8 (4 s, not v1.1's 5 s) interpolated to 10 Hz (41 times), then
  the log-replay policy drops every track whose box at t = 0 intersects the logged ego box (touching counts,
  static objects included) from every time (`simulate_environment`); `drop_overlapping_tracks`;
- red lights: `_interpolate_traffic_light_status` holds each 2 Hz frame's statuses for 5 steps and keeps 41, so
  step t reads frame cur + t // 5; `_get_traffic_light_geometries` keeps a status that is RED and whose lane
  connector id is a key of the route lane dict, the interior edges (lanes and lane connectors) of the LOGGED route
  roadblocks (`planner_initialization.route_roadblock_ids`, not PDM-Closed's corrected route), and puts the
  connector's polygon in that step's occupancy map; `red_light_polygons`;
- history: the ego states of the frames cur - 3 .. cur (rear-axle heading, logged acceleration) for HC;
  `history_from_scene` (headings turned into the current ego frame, where the simulated states live);
- reactive traffic (`MetricsConfig(traffic="reactive")`, navsim_IDM_traffic_agents.py +
  abstract_traffic_agents_policy.simulate_environment): t = 0 is the logged frame with nothing dropped
  (current_tracked_objects), the vehicles after it come from the IDM rollout of each candidate (metrics.v2.reactive)
  and every other class from the interpolated log (future_tracked_objects, nothing dropped); `reactive_traffic`,
  `reactive_observation`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Scene
from goalflow_core.geometry import ego_corners
from goalflow_core.metrics.observation import AgentObservation, PerSampleObservation, observation_from_scene
from goalflow_core.metrics.v2.history_comfort import HistoryStates, interpolate_history
from goalflow_core.metrics.v2.reactive import IDMParams, ReactiveAgents, build_reactive_agents, simulate_reactive

V22_OBSERVATION_HORIZON_S = 4.0  # proposal_sampling.time_horizon: 41 states at 0.1 s
TRAFFIC_LIGHT_HOLD_STEPS = 5  # int(database_interval 0.5 s / interval 0.1 s)
NUM_STATES = 41
HISTORY_FRAMES = 4  # get_ego_past_trajectory(0, 1.5): frames cur - 3 .. cur

RedLights = tuple[tuple[tuple[str, BaseGeometry], ...], ...]  # per step: (connector id, polygon) of the red ones


def ego_box_now() -> shapely.Polygon:
    """The logged ego's footprint at t = 0 in the current ego frame (rear axle at the origin, heading 0)."""
    return shapely.Polygon(ego_corners(np.zeros((1, 1, 3)))[0, 0])


def overlapping_track_tokens(observation: AgentObservation) -> tuple[str, ...]:
    """Tokens of the tracks whose box at t = 0 intersects the logged ego box (the log-replay policy's drop set)."""
    if observation.num_tracks == 0 or observation.num_times == 0:
        return ()
    ego = ego_box_now()
    polygons = observation.polygons()[0]
    return tuple(token for token, polygon in zip(observation.track_tokens, polygons, strict=True)
                 if polygon is not None and polygon.intersects(ego))


def drop_tracks(observation: AgentObservation, tokens: Sequence[str]) -> AgentObservation:
    """The observation without the named tracks (at every time)."""
    drop = set(tokens)
    keep = np.array([t not in drop for t in observation.track_tokens], dtype=bool)
    if keep.all():
        return observation
    return AgentObservation(observation.times_s, observation.boxes[:, keep], observation.valid[:, keep],
                            tuple(t for t, k in zip(observation.track_tokens, keep, strict=True) if k),
                            observation.names[keep], observation.is_agent[keep], observation.first_speed[keep])


def drop_overlapping_tracks(observation: AgentObservation) -> tuple[AgentObservation, tuple[str, ...]]:
    """(observation after the log-replay policy's drop, the dropped tokens)."""
    dropped = overlapping_track_tokens(observation)
    return drop_tracks(observation, dropped), dropped


def v22_observation(scene: Scene) -> tuple[AgentObservation, tuple[str, ...]]:
    """The scorer's observation in v2.2: 4 s at 10 Hz, overlapping tracks dropped (and their tokens)."""
    return drop_overlapping_tracks(observation_from_scene(scene, V22_OBSERVATION_HORIZON_S))


def route_lane_polygons(patch: MapPatch, route_roadblock_ids: Sequence[str]) -> dict[str, BaseGeometry]:
    """Lane / lane connector id -> polygon of the interior edges of the given route roadblocks (and connectors)."""
    route = set(route_roadblock_ids)
    return {lane.id: lane.polygon for lane in patch.lanes
            if lane.roadblock_id in route and lane.polygon is not None and not lane.polygon.is_empty}


def red_light_polygons(traffic_lights_per_frame: Sequence[Sequence[tuple[str, bool]]],
                       route_lanes: dict[str, BaseGeometry], num_states: int = NUM_STATES,
                       hold_steps: int = TRAFFIC_LIGHT_HOLD_STEPS) -> RedLights:
    """Per simulated step (num_states), the red on-route connectors (id, polygon): step t reads frame t // hold.

    traffic_lights_per_frame: the (lane_connector_id, is_red) lists of frames cur, cur + 1, ...; a step past the
    last frame given has no red light (NavSimScenario.get_traffic_light_status_at_iteration yields nothing past the
    scene's frames; navtest scenes always have the 8 future frames).
    """
    per_frame = []
    for statuses in traffic_lights_per_frame:
        red = []
        for connector_id, is_red in statuses:
            key = str(connector_id)
            if is_red and key in route_lanes:
                red.append((key, route_lanes[key]))
        per_frame.append(tuple(red))
    return tuple(per_frame[step // hold_steps] if step // hold_steps < len(per_frame) else ()
                 for step in range(num_states))


def scene_red_lights(scene: Scene, patch: MapPatch, num_states: int = NUM_STATES) -> RedLights:
    """`red_light_polygons` of a scene: frames cur .. cur + 8, the current frame's logged route on `patch`."""
    cur = scene.current_index
    frames = scene.frames[cur: cur + (num_states - 1) // TRAFFIC_LIGHT_HOLD_STEPS + 1]
    lanes = route_lane_polygons(patch, scene.current_frame.roadblock_ids)
    return red_light_polygons([f.traffic_lights for f in frames], lanes, num_states)


def history_from_scene(scene: Scene, num_frames: int = HISTORY_FRAMES) -> HistoryStates | None:
    """HC's logged past (metrics.v2.history_comfort.interpolate_history) of frames cur - 3 .. cur, headings in the
    current ego frame; None with fewer than two frames (NAVSIM would then have no past trajectory)."""
    cur = scene.current_index
    frames = scene.frames[max(0, cur - num_frames + 1): cur + 1]
    if len(frames) < 2:
        return None
    times = np.array([f.timestamp_us for f in frames], dtype=np.int64)
    if not (np.diff(times) > 0).all():
        return None
    heading_now = float(scene.current_frame.ego.pose_global[2])
    headings = np.array([float(f.ego.pose_global[2]) - heading_now for f in frames])
    headings = (headings + np.pi) % (2 * np.pi) - np.pi
    accelerations = np.array([np.asarray(f.ego.acceleration_ego, dtype=np.float64)[:2] for f in frames])
    return interpolate_history(times, headings, accelerations)


VEHICLE_CLASS = "vehicle"


@dataclass(frozen=True)
class ReactiveTraffic:
    """What the reactive policy needs of a scene (candidate-independent), built once by `reactive_traffic`.

    Attributes:
        base: the logged observation of frames cur .. cur + 8 at 10 Hz, nothing dropped (K tracks).
        vehicle_tracks: (V,) the columns of `base` that are vehicles at t = 0, in detection order.
        current_tracks: the columns of `base` in the current frame (t = 0 shows those only).
        agents: the IDM agents and parked vehicles among them (metrics.v2.reactive.ReactiveAgents).
        reference_states: PDM-Closed's scored states (1 row), set by metrics.scoring: NAVSIM scores each candidate
            beside PDM-Closed under the candidate's own traffic, so the EP reference's NC is per candidate.
    """

    base: AgentObservation
    vehicle_tracks: np.ndarray
    current_tracks: np.ndarray
    agents: ReactiveAgents
    reference_states: object | None = None

    def with_reference(self, states: object) -> ReactiveTraffic:
        return dataclasses.replace(self, reference_states=states)


def reactive_traffic(scene: Scene, patch: MapPatch, params: IDMParams | None = None) -> ReactiveTraffic:
    """The reactive policy's inputs: the undropped 4 s observation and the IDM agents on `patch` (ego frame)."""
    base = observation_from_scene(scene, V22_OBSERVATION_HORIZON_S)
    current = scene.boxes_in_current_frame(scene.current_index)
    column = {token: i for i, token in enumerate(base.track_tokens)}
    vehicle_rows = [j for j, name in enumerate(current.names) if str(name) == VEHICLE_CLASS]
    tracks = np.array([column[current.track_tokens[j]] for j in vehicle_rows], dtype=np.int64)
    boxes = np.asarray(current.boxes_ego, dtype=np.float64)[vehicle_rows, :7].reshape(-1, 7)
    velocities = np.asarray(current.velocities_ego, dtype=np.float64)[vehicle_rows].reshape(-1, 3)
    speeds = np.hypot(velocities[:, 0], velocities[:, 1])
    ego = scene.current_frame.ego
    ego_speed = float(np.hypot(*np.asarray(ego.velocity_ego, dtype=np.float64)[:2]))
    agents = build_reactive_agents(boxes, speeds, patch, ego_speed, float(ego.pose_global[2]), ego_box_now(),
                                   params)
    now = np.array([column[token] for token in current.track_tokens], dtype=np.int64)
    return ReactiveTraffic(base, tracks, now, agents)


def reactive_observation(traffic: ReactiveTraffic, ego_poses: np.ndarray, ego_speed: np.ndarray
                         ) -> PerSampleObservation:
    """Each candidate's observation (simulate_environment): t = 0 the logged frame, then its own IDM vehicles and
    the logged non-vehicles. ego_poses (M, T, 3) rear-axle states, ego_speed (M, T)."""
    base = traffic.base
    m, t = ego_poses.shape[:2]
    if base.num_times < t:
        raise ValueError(f"the reactive observation needs {t} logged times, the scene has {base.num_times}")
    boxes = np.broadcast_to(base.boxes[None, :t], (m, t) + base.boxes.shape[1:]).copy()
    valid = np.broadcast_to(base.valid[None, :t], (m, t, base.num_tracks)).copy()
    is_vehicle = np.array([str(n) == VEHICLE_CLASS for n in base.names], dtype=bool)
    now = np.zeros(base.num_tracks, dtype=bool)  # current_tracked_objects: the logged frame itself
    now[traffic.current_tracks] = True
    boxes[:, 0, ~now] = np.nan
    valid[:, 0, ~now] = False
    boxes[:, 1:, is_vehicle] = np.nan  # vehicles after t = 0 are the policy's only
    valid[:, 1:, is_vehicle] = False
    if len(traffic.vehicle_tracks):
        sim_boxes, sim_valid = simulate_reactive(traffic.agents, ego_poses, ego_speed)
        cols = traffic.vehicle_tracks
        boxes[:, 1:, cols] = sim_boxes[:, 1:]
        valid[:, 1:, cols] = sim_valid[:, 1:]
    return PerSampleObservation(base.times_s[:t], boxes, valid, base.track_tokens, base.names, base.is_agent,
                                base.first_speed)
