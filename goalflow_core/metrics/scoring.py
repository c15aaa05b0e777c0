"""The one scoring path: NAVSIM v1.1's `pdm_score` for every trajectory a view shows. No I/O beyond the map query.

`build_scoring_context(scene)` does once per scene what NAVSIM's metric cache does
(navsim/planning/metric_caching/metric_cache_processor.py):
- the map around the ego centre, radius 100 m (PDMDrivableMap.from_simulation: roadblocks, roadblock connectors,
  intersections and car parks whose polygon meets the map-axis-aligned box centre +- 100 m, nuPlan's proximal
  query; lanes are the interior edges of those roadblocks and roadblock connectors);
- the GT observation at 10 Hz (metrics.observation);
- PDM-Closed run once (metrics.pdm_closed): its corrected route gives the on-route lanes, its Dijkstra centerline is
  the line EP is measured along, and its trajectory, simulated and scored like any other, is the EP reference.

`score_plan(context, trajectories, samples)` then scores each trajectory as `pdm_score` does: LQR tracker + bicycle
at 10 Hz (unless the config names the "interpolated" deviation), the PDM scorer, and EP normalised by
max(own, PDM-Closed) progress x multipliers. Rows are independent of one another, so a trajectory gets the same
numbers whether it is scored alone (eval), with the other named ones (the interactive page) or with all samples
(a recording).

`MetricsConfig(version="v2.2")` scores NAVSIM v2.2's EPDMS instead (metrics.v2): the context then holds v2.2's
observation (4 s, tracks overlapping the ego at t = 0 dropped), the red on-route connectors per step, the logged
past for HC, PDM-Closed's multiplier NC x DAC x DDC x TLC for EP, and the logged human's own v2.2 rows for the
human filter (config.human_filter); `score_plan(..., previous_frame=)` gives EC (metrics.previous_frame).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.affinity

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Scene
from goalflow_core.errors import InvalidParameter, MapError
from goalflow_core.geometry import EGO_REAR_AXLE_TO_CENTER
from goalflow_core.metrics.observation import observation_from_scene
from goalflow_core.metrics.pdm import (
    TRAFFIC_REACTIVE,
    VERSION_V1_0,
    VERSION_V2_2,
    MetricsConfig,
    PreviousPlan,
    SceneContext,
    TrajectoryMetrics,
    build_scene_context,
    score_states,
)
from goalflow_core.metrics.pdm_closed import PDMClosedConfig, PDMClosedReference, pdm_closed_reference_from_scene
from goalflow_core.metrics.previous_frame import PreviousFrame, previous_plan_rows, previous_poses
from goalflow_core.metrics.states import (
    STATE_MODE_LQR,
    EgoStates,
    compute_states,
    interpolated_states,
)
from goalflow_core.metrics.v2.epdms import HUMAN_FILTER_OFF, EPDMSWeights, ScorerRows, scorer_rows
from goalflow_core.metrics.v2.inputs import history_from_scene, reactive_traffic, scene_red_lights, v22_observation

NAVSIM_MAP_RADIUS_M = 100.0  # MetricCacheProcessor._map_radius: drivable map around the ego centre
PDM_CLOSED_MAP_RADIUS_M = 200.0  # route lanes for PDM-Closed's centerline (NAVSIM reads the whole map)
REFERENCE_STEP_S = 0.1


@dataclass(frozen=True)
class ScoringContext:
    """One scene's scoring inputs, built once by `build_scoring_context`.

    Attributes:
        token: the scene token (a context never scores another scene).
        scene_context: map, observation and ego dynamics in the current ego frame (metrics.pdm.SceneContext).
        config: the scoring options (NAVSIM v1.1 defaults).
        reference: PDM-Closed's plan (metrics.pdm_closed.PDMClosedReference), None where it could not be built.
        reference_scores: the reference's own scores under the GT observation (1 row), None without reference.
        reference_progress_m: the reference's raw progress x multipliers, the EP normaliser; None without reference.
        reference_note: why there is no reference ("" when there is one).
        human_rows: v2.2 only: the logged human trajectory's own rows (scored alone, no past: NAVSIM's human
            filter run), None when the filter is off or the human could not be scored.
    """

    token: str
    scene_context: SceneContext
    config: MetricsConfig
    reference: PDMClosedReference | None
    reference_scores: TrajectoryMetrics | None
    reference_progress_m: float | None
    reference_note: str = ""
    human_rows: ScorerRows | None = None


HUMAN_POSES = 8  # the human trajectory NAVSIM scores: 4 s at 2 Hz


def _v22_rows(scores: TrajectoryMetrics, config: MetricsConfig) -> ScorerRows:
    """The unfiltered v2.2 scorer rows of scores computed without a human filter."""
    weights = EPDMSWeights(config.progress_weight, config.ttc_weight, config.lane_keeping_weight,
                           config.history_comfort_weight, config.extended_comfort_weight)
    return scorer_rows(scores.nc, scores.dac, scores.ddc, scores.tlc, scores.ep, scores.ttc, scores.lk, scores.hc,
                       weights)


def _human_rows(scene: Scene, context: SceneContext, config: MetricsConfig) -> ScorerRows | None:
    """The human filter's run (evaluate/pdm_score.py): the logged future (float32, as NAVSIM's Trajectory holds
    it) simulated like any plan and scored alone, without the past trajectory (HC = 1) and without a reference
    (EP = 1); None on synthetic scenes (17-character tokens), with the filter off or without 8 future poses."""
    if config.human_filter == HUMAN_FILTER_OFF or len(scene.token) == 17:
        return None
    try:
        human = np.asarray(scene.future_trajectory(HUMAN_POSES), dtype=np.float32).astype(np.float64)
    except (ValueError, IndexError):
        return None
    if human.shape != (HUMAN_POSES, 3):
        return None
    states = compute_states(human[None], context.ego_velocity, context.ego_acceleration, config.state_mode)
    scores = score_states(states, dataclasses.replace(context, history=None), config, reference_progress_m=None)
    return _v22_rows(scores, config)


@dataclass(frozen=True)
class PlanScores:
    """Per-trajectory scores of one plan: rows [0, M) are the samples, then the named trajectories.

    Attributes:
        scores: TrajectoryMetrics with one row per trajectory (sub-metrics, first-failure steps, states).
        num_samples: M.
        named: name ("output", "chosen", "shadow", "human", ...) -> row in `metrics`.
    """

    scores: TrajectoryMetrics
    num_samples: int
    named: dict[str, int]

    def row(self, name: str) -> dict[str, float | int | str]:
        """The named trajectory's sub-metrics as plain values (TrajectoryMetrics.row)."""
        return self.scores.row(self.named[name])

    def why_failed(self, name: str) -> str:
        return self.scores.why_failed(self.named[name])


def proximal_box(radius: float, ego_heading_global: float) -> shapely.Polygon:
    """nuPlan's proximal query region in the ego frame: the box ego centre +- radius, axis-aligned in the map frame
    (so rotated by -heading here)."""
    center = (EGO_REAR_AXLE_TO_CENTER, 0.0)
    square = shapely.box(center[0] - radius, -radius, center[0] + radius, radius)
    return shapely.affinity.rotate(square, -float(ego_heading_global), origin=center, use_radians=True)


def restrict_to_region(patch: MapPatch, region: shapely.Polygon) -> MapPatch:
    """The part of `patch` that NAVSIM's drivable map keeps for a query region: roadblocks, roadblock connectors,
    intersections and car parks meeting it, and the lanes / connectors of the kept roadblocks and roadblock
    connectors (their interior edges)."""

    def meets(polygons: dict[str, shapely.Geometry]) -> dict[str, shapely.Geometry]:
        return {fid: poly for fid, poly in polygons.items() if poly is not None and poly.intersects(region)}

    roadblocks = meets(patch.roadblocks)
    connectors = meets(patch.roadblock_connectors)
    intersections = meets(patch.intersections)
    carparks = meets(patch.carparks)
    parents = set(roadblocks) | set(connectors)
    lanes = tuple(lane for lane in patch.lanes if lane.roadblock_id in parents)
    parts = [*roadblocks.values(), *intersections.values(), *carparks.values()]
    return dataclasses.replace(
        patch, roadblocks=roadblocks, roadblock_connectors=connectors, intersections=intersections,
        carparks=carparks, lanes=lanes, drivable_area=shapely.union_all(parts) if parts else None,
    )


def scoring_map_patch(scene: Scene, radius: float = NAVSIM_MAP_RADIUS_M) -> MapPatch:
    """The scene's map as NAVSIM's scorer sees it: objects meeting the box ego centre +- `radius` (map axes)."""
    if scene.map is None:
        raise MapError(f"scene {scene.token} has no map ({scene.map_missing_reason}); scoring needs its GPKG map")
    frame = scene.current_frame
    # Both boxes are axis-aligned in the map frame; the rear-axle one must hold the centre one.
    reach = radius + EGO_REAR_AXLE_TO_CENTER + 1.0
    patch = scene.map.query(frame.ego.pose_global, reach, frame.roadblock_ids)
    return restrict_to_region(patch, proximal_box(radius, float(frame.ego.pose_global[2])))


def build_scoring_context(scene: Scene, config: MetricsConfig | None = None) -> ScoringContext:
    """NAVSIM's metric cache for one scene (see the module docstring); raises MapError without a map."""
    patch = scoring_map_patch(scene)
    frame = scene.current_frame
    route_patch = scene.map.query(frame.ego.pose_global, PDM_CLOSED_MAP_RADIUS_M, frame.roadblock_ids)
    return scoring_context_from_patches(scene, patch, route_patch, config)


def scoring_context_from_patches(scene: Scene, drivable_patch: MapPatch, route_patch: MapPatch | None = None,
                                 config: MetricsConfig | None = None) -> ScoringContext:
    """The scoring context from map patches already in the ego frame: `drivable_patch` is what the scorer sees
    (`scoring_map_patch`), `route_patch` what PDM-Closed plans on (default: the same patch)."""
    config = config or MetricsConfig()
    if config.version == VERSION_V2_2:
        return _scoring_context_v22(scene, drivable_patch, route_patch, config)
    ego = scene.current_frame.ego
    observation = observation_from_scene(scene)
    try:
        reference = pdm_closed_reference_from_scene(scene, drivable_patch if route_patch is None else route_patch)
        note = ""
    except MapError as err:
        reference, note = None, str(err)
    if reference is None:
        context = build_scene_context(drivable_patch, observation, ego.velocity_ego, ego.acceleration_ego)
        return ScoringContext(scene.token, context, config, None, None, None, note or "no PDM-Closed reference")
    context = build_scene_context(drivable_patch, observation, ego.velocity_ego, ego.acceleration_ego,
                                  centerline=reference.centerline, route_lane_ids=reference.route_lane_ids)
    reference_states = _reference_states(reference, context, config)
    scores = score_states(reference_states, context, config, reference_progress_m=None)
    multiplier = scores.nc * scores.dac * (scores.ddc if config.version == VERSION_V1_0 else 1.0)
    progress = float(scores.ep_raw_m[0] * multiplier[0])
    return ScoringContext(scene.token, context, config, reference, scores, progress)


def _scoring_context_v22(scene: Scene, drivable_patch: MapPatch, route_patch: MapPatch | None,
                         config: MetricsConfig) -> ScoringContext:
    """v2.2's metric cache (metric_cache_processor.py at refs/tags/v2.2) and the log-replay policy's drop: see
    metrics.v2.inputs. PDM-Closed picks its proposal with the v2.2 scorer, as NAVSIM v2.2's does."""
    ego = scene.current_frame.ego
    observation, dropped = v22_observation(scene)
    plan_patch = drivable_patch if route_patch is None else route_patch
    extras = dict(red_lights=scene_red_lights(scene, plan_patch), history=history_from_scene(scene),
                  dropped_track_tokens=dropped)
    if config.traffic == TRAFFIC_REACTIVE:  # IDM agents on the lanes of the PDM-Closed patch (the whole map in NAVSIM)
        extras["reactive"] = reactive_traffic(scene, plan_patch)
    try:
        planner = PDMClosedConfig(metrics=MetricsConfig(version=VERSION_V2_2, state_mode=STATE_MODE_LQR,
                                                        human_filter=HUMAN_FILTER_OFF))
        reference = pdm_closed_reference_from_scene(scene, plan_patch, planner)
        note = ""
    except MapError as err:
        reference, note = None, str(err)
    if reference is None:
        context = build_scene_context(drivable_patch, observation, ego.velocity_ego, ego.acceleration_ego, **extras)
        return ScoringContext(scene.token, context, config, None, None, None, note or "no PDM-Closed reference",
                              _human_rows(scene, context, config))
    context = build_scene_context(drivable_patch, observation, ego.velocity_ego, ego.acceleration_ego,
                                  centerline=reference.centerline, route_lane_ids=reference.route_lane_ids, **extras)
    scores = score_states(_reference_states(reference, context, config), context, config, reference_progress_m=None)
    multiplier = scores.nc * scores.dac * scores.ddc * scores.tlc
    progress = float(scores.ep_raw_m[0] * multiplier[0])
    if context.reactive is not None:  # the EP reference's NC is taken under each candidate's own traffic
        context = dataclasses.replace(
            context, reactive=context.reactive.with_reference(_reference_states(reference, context, config)))
    return ScoringContext(scene.token, context, config, reference, scores, progress, "",
                          _human_rows(scene, context, config))


def _reference_states(reference: PDMClosedReference, context: SceneContext, config: MetricsConfig) -> EgoStates:
    """The reference's states as pdm_score simulates them: PDM-Closed's chosen proposal tracked by the LQR + bicycle
    from the logged ego state (the reference carries them); in the interpolated deviation, its poses unsimulated."""
    if config.state_mode == STATE_MODE_LQR:
        return reference.states
    poses = np.asarray(reference.poses, dtype=np.float64)[None, 1:]  # the current pose is prepended again
    return interpolated_states(poses, context.ego_velocity, context.ego_acceleration, interval_s=REFERENCE_STEP_S)


def _states_with_previous(batch: np.ndarray, scene: SceneContext, previous: PreviousFrame,
                          config: MetricsConfig) -> tuple[EgoStates, EgoStates]:
    """The states of `batch` (this frame) and of the previous frame's trajectories, simulated in one batch, each
    row from its own frame's logged ego state (rows are simulated alone, so the bits are those of two calls)."""
    before = previous_poses(previous)
    count = len(batch)
    velocity = np.concatenate([np.broadcast_to(scene.ego_velocity[:2], (count, 2)),
                               np.broadcast_to(np.asarray(previous.ego_velocity)[:2], (len(before), 2))])
    acceleration = np.concatenate([np.broadcast_to(scene.ego_acceleration[:2], (count, 2)),
                                   np.broadcast_to(np.asarray(previous.ego_acceleration)[:2], (len(before), 2))])
    both = compute_states(np.concatenate([batch, before]), velocity, acceleration, config.state_mode)

    def rows(part: slice) -> EgoStates:
        return dataclasses.replace(both, poses=both.poses[part], velocity=both.velocity[part],
                                   acceleration=both.acceleration[part], steering_angle=both.steering_angle[part])

    return rows(slice(0, count)), rows(slice(count, None))


def score_plan(context: ScoringContext, trajectories: Mapping[str, np.ndarray],
               samples: np.ndarray | None = None, previous_plan: PreviousPlan | None = None,
               previous_frame: PreviousFrame | None = None) -> PlanScores:
    """Score named (8, 3) trajectories and optional samples (M, 8, 3), ego frame, poses at 0.5 .. 4.0 s.

    Every view (recording, interactive page, eval) calls this, so one trajectory always gets one set of numbers.
    v2.2 only (ignored by v1.x), for EC (NaN without either): previous_frame, the same planner's plan of the scene
    0.5 s earlier (metrics.previous_frame pairs each row with it), or previous_plan, one previous plan's states
    for every row.
    """
    rows = [] if samples is None else [np.asarray(samples, dtype=np.float64).reshape(-1, 8, 3)]
    num_samples = 0 if samples is None else len(rows[0])
    named = {}
    for i, (name, trajectory) in enumerate(trajectories.items()):
        poses = np.asarray(trajectory, dtype=np.float64)
        if poses.shape != (8, 3):
            raise InvalidParameter(f"trajectory {name!r} must be (8, 3) poses, got shape {poses.shape}")
        rows.append(poses[None])
        named[name] = num_samples + i
    if not rows:
        raise InvalidParameter("score_plan needs at least one trajectory")
    batch = np.concatenate(rows, axis=0)
    scene = context.scene_context
    v22 = context.config.version == VERSION_V2_2
    if v22 and previous_frame is not None:  # one simulation for this frame's rows and the previous frame's
        states, previous_states = _states_with_previous(batch, scene, previous_frame, context.config)
        previous_plan = previous_plan_rows(previous_frame, context.config, named, len(batch), previous_states)
    else:
        states = compute_states(batch, scene.ego_velocity, scene.ego_acceleration, context.config.state_mode)
    if v22:
        scores = score_states(states, scene, context.config, context.reference_progress_m,
                              human_rows=context.human_rows, previous_plan=previous_plan)
    else:
        scores = score_states(states, scene, context.config, context.reference_progress_m)
    return PlanScores(scores, num_samples, named)
