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
  `history_from_scene` (headings turned into the current ego frame, where the simulated states live).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Scene
from goalflow_core.geometry import ego_corners
from goalflow_core.metrics.observation import AgentObservation, observation_from_scene
from goalflow_core.metrics.v2.history_comfort import HistoryStates, interpolate_history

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
