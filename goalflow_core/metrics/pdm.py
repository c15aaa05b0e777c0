"""Per-trajectory PDM-style metrics (NAVSIM v1 PDM score) for M candidate trajectories. No I/O.

Follows NAVSIM's `PDMScorer` (pdm_scorer.py, pdm_scorer_utils.get_collision_type, pdm_comfort_metrics) on 41
states at 0.1 s in the current ego frame:
- ego areas per state: NON_DRIVABLE (a corner outside the drivable area), MULTIPLE_LANES (>= 2 lane polygons
  hold a corner and none holds all four), ONCOMING (the box centre in no on-route lane or connector);
- NC: at-fault collisions with the 10 Hz GT boxes (agents 0, static objects 0.5), tracks first met in a
  non-at-fault collision ignored afterwards;
- DAC: no NON_DRIVABLE state; `dac_last_point`: GoalFlow's variant that looks at the last state only;
- DDC: oncoming distance over any 1 s window (v1.1's fixed window) < 2 m -> 1, < 6 m -> 0.5, else 0;
- TTC: the ego polygon pushed 0, 0.3, 0.6, 0.9 s ahead at its speed meets a box ahead (or, in multiple lanes /
  off road / an intersection, a box not behind);
- EP: progress along the route centerline x multipliers, normalised per trajectory by max(own, reference), the
  reference being PDM-Closed's progress x multipliers (NAVSIM scores each trajectory beside PDM-Closed's; see
  metrics.scoring); without a reference a trajectory is normalised by its own progress;
- comfort: the six NAVSIM bounds on Savitzky-Golay derivatives.
PDMS v1.1 (default) = NC * DAC * (5 TTC + 5 EP + 2 C) / 12; v1.0 (GoalFlow's NAVSIM) also multiplies DDC.
v2.2 (`_score_states_v22`, the sub-metrics of metrics.v2) scores NAVSIM v2.2's EPDMS = NC * DAC * DDC * TLC *
(5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 (/ 14 without EC), after the human filter.

Implementation (vectorised over candidates x time): corner / centre containment with `shapely.contains_xy` on the
prepared drivable union and on each lane polygon (bounding-box prefiltered); box overlaps with a float32
bounding-circle broad phase and an exact separating-axis test (equal to shapely's `intersects` for rectangles,
tested), instead of NAVSIM's STRtree query per time step; the front-edge test with shapely linestrings. The
reference's sequential skip lists reduce to "the earliest event of each (candidate, track) pair decides".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Scene
from goalflow_core.errors import InvalidParameter, MapError
from goalflow_core.geometry import EGO_LENGTH, EGO_WIDTH, box_corners_2d, wrap_angle
from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES, comfort_checks
from goalflow_core.metrics.observation import AgentObservation, PerSampleObservation, observation_from_scene
from goalflow_core.metrics.route import CENTERLINE_GIVEN, RouteCenterline, build_route_centerline, progress_along
from goalflow_core.metrics.states import STATE_MODE_LQR, STATE_MODES, EgoStates, compute_states
from goalflow_core.metrics.v2.epdms import (
    HUMAN_FILTER_MODES,
    HUMAN_FILTER_OFF,
    HUMAN_FILTER_RECOMPUTE,
    SUB_METRIC_COLUMNS,
    EPDMSWeights,
    ScorerRows,
    apply_human_filter,
    final_scores,
    pairwise_progress_v2,
    scorer_rows,
)
from goalflow_core.metrics.v2.extended_comfort import extended_comfort
from goalflow_core.metrics.v2.history_comfort import HistoryStates, history_comfort_checks
from goalflow_core.metrics.v2.inputs import reactive_observation
from goalflow_core.metrics.v2.lane import driving_direction_v2, in_intersections, lane_keeping
from goalflow_core.metrics.v2.signals import bicycle_yaw_rates
from goalflow_core.metrics.v2.ttc import ttc_within_horizon

VERSION_V1_1 = "v1.1"
VERSION_V1_0 = "v1.0"
VERSION_V2_2 = "v2.2"
# the sub-metrics `failing_metrics` names, in its tie order
_V1_FAILURE_KEYS: tuple[str, ...] = ("nc", "dac", "ddc", "ttc", "comfort")
_V22_FAILURE_KEYS: tuple[str, ...] = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec")
VERSIONS: tuple[str, ...] = (VERSION_V1_1, VERSION_V1_0, VERSION_V2_2)

OUTCOME_SAFE = "safe"
OUTCOME_COLLISION = "collision"
OUTCOME_OFF_ROAD = "off_road"
OUTCOME_OTHER = "other_failure"

COLLISION_STOPPED_EGO = "stopped_ego"
COLLISION_STOPPED_TRACK = "stopped_track"
COLLISION_ACTIVE_REAR = "active_rear"
COLLISION_ACTIVE_FRONT = "active_front"
COLLISION_ACTIVE_LATERAL = "active_lateral"
_COLLISION_TYPES = (COLLISION_STOPPED_EGO, COLLISION_STOPPED_TRACK, COLLISION_ACTIVE_REAR, COLLISION_ACTIVE_FRONT,
                    COLLISION_ACTIVE_LATERAL)

EGO_BOUNDING_RADIUS = 0.5 * float(np.hypot(EGO_LENGTH, EGO_WIDTH))  # box centre -> corner

DDC_FIXED = "fixed_window"
TRAFFIC_LOG_REPLAY = "log_replay"
TRAFFIC_REACTIVE = "reactive"
TRAFFIC_MODES: tuple[str, ...] = (TRAFFIC_LOG_REPLAY, TRAFFIC_REACTIVE)
DDC_GOALFLOW_BUG = "goalflow_v1.0_bug"


@dataclass(frozen=True)
class MetricsConfig:
    """Scoring options (defaults = NAVSIM's default_scoring_parameters.yaml and PDMScorerConfig).

    Attributes:
        version: "v1.1" (PDMS without DDC), "v1.0" (GoalFlow's NAVSIM: DDC is a multiplier) or "v2.2" (NAVSIM
            v2.2's EPDMS: NC x DAC x DDC x TLC x (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16, metrics.v2).
        human_filter: v2.2 only: "recompute" (the v2.2 tag, after NAVSIM #151: the filtered columns change the
            score), "columns_only" (before #151: only the shown columns change) or "off" (metrics.v2.epdms).
        state_mode: "lqr_bicycle" (default: NAVSIM's LQR tracker + kinematic bicycle at 10 Hz) or "interpolated"
            (a named fast deviation: the poses interpolated, unsimulated).
        ddc_variant: "fixed_window" (v1.1's 1 s window) or "goalflow_v1.0_bug" (the window slices candidates).
        traffic: v2.2 only: "log_replay" (default, NAVSIM's non_reactive) or "reactive" (NAVSIM's navsim_IDM
            policy: every candidate's simulated states drive its own IDM rollout of the vehicles, and NC, TTC and
            the EP reference's NC are computed against that candidate's traffic; metrics.v2.reactive).
    """

    version: str = VERSION_V1_1
    state_mode: str = STATE_MODE_LQR
    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    comfort_weight: float = 2.0
    progress_distance_threshold: float = 5.0  # m (yaml; the dataclass default 0.1 is overridden)
    ttc_stopped_speed_threshold: float = 5e-3  # m/s
    collision_stopped_speed_threshold: float = 5e-2  # m/s (get_collision_type, is_track_stopped)
    ttc_future_steps: tuple[int, ...] = (0, 3, 6, 9)  # x 0.1 s
    ahead_angle_deg: float = 30.0
    behind_angle_deg: float = 150.0
    ddc_horizon_s: float = 1.0
    ddc_compliance_threshold: float = 2.0
    ddc_violation_threshold: float = 6.0
    ddc_variant: str = DDC_FIXED
    human_filter: str = HUMAN_FILTER_RECOMPUTE
    lane_keeping_weight: float = 2.0  # v2.2
    history_comfort_weight: float = 2.0  # v2.2
    extended_comfort_weight: float = 2.0  # v2.2
    traffic: str = TRAFFIC_LOG_REPLAY  # v2.2

    def __post_init__(self) -> None:
        if self.traffic not in TRAFFIC_MODES:
            raise InvalidParameter(f"traffic must be one of {TRAFFIC_MODES}, got {self.traffic!r}")
        if self.traffic == TRAFFIC_REACTIVE and self.version != VERSION_V2_2:
            raise InvalidParameter("reactive traffic is NAVSIM v2.2's (version='v2.2'); v1.x replays the log")
        if self.human_filter not in HUMAN_FILTER_MODES:
            raise InvalidParameter(f"human_filter must be one of {HUMAN_FILTER_MODES}, got {self.human_filter!r}")
        if self.version not in VERSIONS:
            raise InvalidParameter(f"metrics version must be one of {VERSIONS}, got {self.version!r}")
        if self.state_mode not in STATE_MODES:
            raise InvalidParameter(f"state_mode must be one of {STATE_MODES}, got {self.state_mode!r}")
        if self.ddc_variant not in (DDC_FIXED, DDC_GOALFLOW_BUG):
            raise InvalidParameter(f"ddc_variant must be {DDC_FIXED!r} or {DDC_GOALFLOW_BUG!r}")


@dataclass
class SceneContext:
    """Everything scoring needs about one scene, in the current ego frame; build with `build_scene_context`.

    Attributes:
        map_patch: the map around the current pose (goalflow_core.data.map_types.MapPatch, ego frame).
        observation: GT boxes at 10 Hz (metrics.observation.AgentObservation).
        ego_velocity: (2,) float64 logged (vx, vy) m/s in the ego frame.
        ego_acceleration: (2,) float64 logged (ax, ay) m/s^2 in the ego frame.
        route_lane_ids: ids of the on-route lanes and connectors (lanes of the route roadblocks).
        centerline: the EP reference line and how it was built.
        drivable_area: PDM's drivable polygon union (roadblocks, intersections, carparks), prepared.
        intersections: the union of intersection polygons (TTC's "ego in an intersection"), prepared.
        lane_ids / lane_polygons / lane_bounds / lane_on_route: lane + connector polygons (prepared), their ids,
            (L, 4) bounds and on-route mask.
        intersection_polygons: the patch's intersection polygons one by one (v2.2's LK and DDC test each alone).
        red_lights: v2.2's TLC input, per simulated step the red on-route connectors (id, polygon)
            (metrics.v2.inputs.red_light_polygons); () scores TLC = 1.
        history: v2.2's HC past (metrics.v2.history_comfort.HistoryStates), None: HC = 1 (no past trajectory).
        dropped_track_tokens: the tracks the v2.2 log-replay policy removed from `observation` (overlapping the
            ego at t = 0); () for v1.x.
        reactive: v2.2 reactive traffic's inputs (metrics.v2.inputs.ReactiveTraffic), None under log replay.
    """

    map_patch: MapPatch
    observation: AgentObservation
    ego_velocity: np.ndarray
    ego_acceleration: np.ndarray
    route_lane_ids: frozenset[str]
    centerline: RouteCenterline
    drivable_area: BaseGeometry
    intersections: BaseGeometry
    lane_ids: tuple[str, ...]
    lane_polygons: tuple[BaseGeometry, ...] = field(repr=False)
    lane_bounds: np.ndarray = field(repr=False)
    lane_on_route: np.ndarray = field(repr=False)
    intersection_polygons: tuple[BaseGeometry, ...] = field(default=(), repr=False)
    red_lights: tuple[tuple[tuple[str, BaseGeometry], ...], ...] = field(default=(), repr=False)
    history: HistoryStates | None = field(default=None, repr=False)
    dropped_track_tokens: tuple[str, ...] = ()
    reactive: object | None = field(default=None, repr=False)


def build_scene_context(map_patch: MapPatch, observation: AgentObservation, ego_velocity: np.ndarray,
                        ego_acceleration: np.ndarray, centerline: RouteCenterline | None = None,
                        route_lane_ids: frozenset[str] | None = None,
                        red_lights: tuple[tuple[tuple[str, BaseGeometry], ...], ...] = (),
                        history: HistoryStates | None = None,
                        dropped_track_tokens: tuple[str, ...] = (), reactive: object | None = None
                        ) -> SceneContext:
    """Index a map patch and observation once for repeated scoring.

    `centerline` / `route_lane_ids` default to the patch's own (the stand-in centerline of metrics.route and the
    lanes of `map_patch.route_roadblock_ids`); metrics.scoring passes PDM-Closed's (corrected route, Dijkstra).
    """
    if map_patch is None:
        raise MapError("metrics need a map patch around the ego; load the scene's GPKG map (or use the demo world)")
    drivable = map_patch.drivable_area
    if drivable is None:
        parts = [*map_patch.roadblocks.values(), *map_patch.intersections.values(), *map_patch.carparks.values()]
        drivable = shapely.union_all(parts) if parts else shapely.Polygon()
    shapely.prepare(drivable)
    intersections = shapely.union_all(list(map_patch.intersections.values())) if map_patch.intersections \
        else shapely.Polygon()
    shapely.prepare(intersections)
    lanes = [lane for lane in map_patch.lanes if lane.polygon is not None and not lane.polygon.is_empty]
    if route_lane_ids is None:
        route = set(map_patch.route_roadblock_ids)
        route_lane_ids = frozenset(lane.id for lane in map_patch.lanes if lane.roadblock_id in route)
    lane_on_route = np.array([lane.id in route_lane_ids for lane in lanes], dtype=bool)
    lane_polygons = tuple(lane.polygon for lane in lanes)
    for polygon in lane_polygons:
        shapely.prepare(polygon)
    lane_bounds = (shapely.bounds(np.array(lane_polygons, dtype=object)).reshape(-1, 4) if lane_polygons
                   else np.zeros((0, 4)))
    if centerline is None:
        centerline = build_route_centerline(map_patch)
    intersection_polygons = tuple(p for p in map_patch.intersections.values() if p is not None and not p.is_empty)
    return SceneContext(map_patch, observation, np.asarray(ego_velocity, dtype=np.float64)[:2],
                        np.asarray(ego_acceleration, dtype=np.float64)[:2], route_lane_ids, centerline, drivable,
                        intersections, tuple(lane.id for lane in lanes), lane_polygons, lane_bounds, lane_on_route,
                        intersection_polygons, tuple(red_lights), history, tuple(dropped_track_tokens), reactive)


def scene_context_from_scene(scene: Scene, map_patch: MapPatch) -> SceneContext:
    """SceneContext of a Scene: its 10 Hz observation, the current ego dynamics and the given map patch."""
    ego = scene.current_frame.ego
    return build_scene_context(map_patch, observation_from_scene(scene), ego.velocity_ego, ego.acceleration_ego)


def given_centerline(line: shapely.LineString) -> RouteCenterline:
    """Wrap a caller-provided EP reference line (ego frame)."""
    return RouteCenterline(line, (), CENTERLINE_GIVEN)


@dataclass(frozen=True)
class EgoAreas:
    """Ego area flags (M, T) bool per state, and whether the rear axle is in an intersection."""

    multiple_lanes: np.ndarray
    non_drivable: np.ndarray
    oncoming: np.ndarray
    rear_axle_in_intersection: np.ndarray


@dataclass(frozen=True)
class TrajectoryMetrics:
    """Sub-metrics of M candidates; every array is (M,) unless said otherwise. Steps index the 41 states (0.1 s).

    Attributes:
        nc: no at-fault collision {0, 0.5, 1}.  nc_step: first at-fault collision step, -1 if none.
        nc_track / nc_collision_type: track token and collision type of that first at-fault collision ("" if none).
        dac: drivable area compliance {0, 1}.  dac_step: first off-road step, -1 if none.
        dac_last_point: GoalFlow's DAC on the last state only {0, 1}.
        ddc: driving direction compliance {0, 0.5, 1}.  ddc_step: step where the worst 1 s window ends, -1 if 1.
        ttc: time to collision within bound {0, 1}.  ttc_step: first failing step, -1 if none.
        ttc_track: the track of that failure ("" if none).
        ep: normalised ego progress [0, 1].  ep_raw_m: raw progress along the centerline, metres.
        comfort: {0, 1}.  comfort_checks: (M, 6) bool per check (COMFORT_CHECK_NAMES).
        comfort_step: first step any comfort bound is violated, -1 if none. (v2.2: NaN, all True, -1: HC
        replaces it; hc_checks hold its checks.)
        pdms: the PDM score of `version`.
        multiple_lanes / non_drivable / oncoming: (M, 41) bool ego area flags.
        outcome: (M,) str, "safe" | "collision" | "off_road" | "other_failure".
        version: "v1.1" | "v1.0" | "v2.2".  state_mode: "interpolated" | "lqr_bicycle".
        ep_reference: what EP is normalised against.  centerline: how the EP line was built.
        states: the scored ego states (M, 41).
    v2.2 only (None under v1.x; under v2.2 nc, dac, ddc, ttc and ep hold v2.2's values as NAVSIM's CSV shows
    them, i.e. after the human filter, ddc without the intersection points, ttc over start steps 0 .. 31, ep
    normalised as v2.2 does, and pdms is the EPDMS; comfort stays v1.1's, for reference):
        tlc: traffic light compliance {0, 1}.  tlc_step: first step the ego touches a red on-route connector.
        tlc_connector: that connector's id ("" if none).
        lk: lane keeping {0, 1}.  lk_step: the step the 2 s run off the centerline completes, -1 if LK = 1.
        hc: history comfort {0, 1}.  hc_checks: (M, 6) bool per check over the logged past + the 41 states.
        hc_step: first violating simulated step (0 when the violation already lies in the logged past), -1 if none.
        ec: extended comfort {0, 1}, NaN without the previous frame's plan (EPDMS then / 14).
        epdms: the v2.2 final score (= pdms).
        rescued: (M,) tuples of the sub-metric columns the human filter set to 1.
        human_filter: the filter mode ("recompute", "columns_only", "off"; "" for v1.x).
    """

    nc: np.ndarray
    nc_step: np.ndarray
    nc_track: np.ndarray
    nc_collision_type: np.ndarray
    dac: np.ndarray
    dac_step: np.ndarray
    dac_last_point: np.ndarray
    ddc: np.ndarray
    ddc_step: np.ndarray
    ttc: np.ndarray
    ttc_step: np.ndarray
    ttc_track: np.ndarray
    ep: np.ndarray
    ep_raw_m: np.ndarray
    comfort: np.ndarray
    comfort_checks: np.ndarray
    comfort_step: np.ndarray
    pdms: np.ndarray
    multiple_lanes: np.ndarray
    non_drivable: np.ndarray
    oncoming: np.ndarray
    outcome: np.ndarray
    version: str
    state_mode: str
    ep_reference: str
    centerline: str
    states: EgoStates
    dt: float = 0.1
    tlc: np.ndarray | None = None
    tlc_step: np.ndarray | None = None
    tlc_connector: np.ndarray | None = None
    lk: np.ndarray | None = None
    lk_step: np.ndarray | None = None
    hc: np.ndarray | None = None
    hc_checks: np.ndarray | None = None
    hc_step: np.ndarray | None = None
    ec: np.ndarray | None = None
    epdms: np.ndarray | None = None
    rescued: np.ndarray | None = None
    human_filter: str = ""

    def __len__(self) -> int:
        return int(self.pdms.shape[0])

    def row(self, i: int) -> dict[str, float | int | str]:
        """Sample i as plain Python values (sub-metrics, first-failure steps, outcome, version, state mode)."""
        out: dict[str, float | int | str] = {
            name: float(getattr(self, name)[i])
            for name in ("nc", "dac", "dac_last_point", "ddc", "ttc", "ep", "ep_raw_m", "comfort", "pdms")
        }
        out.update({name: int(getattr(self, name)[i]) for name in ("nc_step", "dac_step", "ddc_step", "ttc_step",
                                                                   "comfort_step")})
        if self.version == VERSION_V2_2:
            out.update({name: float(getattr(self, name)[i]) for name in ("tlc", "lk", "hc", "ec", "epdms")})
            out.update({name: int(getattr(self, name)[i]) for name in ("tlc_step", "lk_step", "hc_step")})
            out.update(rescued=",".join(self.rescued[i]), human_filter=self.human_filter)
        out.update(outcome=str(self.outcome[i]), version=self.version, state_mode=self.state_mode)
        return out

    def failing_metrics(self, i: int) -> list[tuple[int, str, str]]:
        """(step, metric, description) of every failing sub-metric of sample i, earliest first (ties: NC, DAC, DDC,
        TTC, comfort). `metric` is the row key ("nc", "dac", "ddc", "ttc", "comfort"). DDC counts only for v1.0,
        where it is part of the PDMS. Under v2.2 the EPDMS sub-metrics: NC, DAC, DDC, TLC, TTC, LK, HC, EC."""
        keys = _V22_FAILURE_KEYS if self.version == VERSION_V2_2 else _V1_FAILURE_KEYS
        found = [(failure[0], order, key, failure[1]) for order, key in enumerate(keys)
                 if (failure := self._failure(key, i)) is not None]
        found.sort()
        return [(s, metric, text) for s, _, metric, text in found]

    def _failure(self, key: str, i: int) -> tuple[int, str] | None:
        """(step, description) when sub-metric `key` of sample i fails and counts under this version, else None."""
        value = float(getattr(self, key)[i])
        if not value < 1.0 or (key == "ddc" and self.version == VERSION_V1_1):  # NaN EC: no predecessor, no failure
            return None
        if key == "ec":
            return 0, ("EC=0: the plan's acceleration / jerk / yaw rates differ from the previous frame's plan (RMS "
                       "over the overlap)")
        s = int(getattr(self, f"{key}_step")[i])
        at = f"at step {s} ({s * self.dt:.1f} s)"
        if key in ("comfort", "hc"):
            checks = self.comfort_checks[i] if key == "comfort" else self.hc_checks[i]
            names = ", ".join(n for n, ok in zip(COMFORT_CHECK_NAMES, checks, strict=True) if not ok)
            where = "" if key == "comfort" else " over the logged past + plan"
            return s, f"{'comfort' if key == 'comfort' else 'HC'}=0 from step {s} ({s * self.dt:.1f} s): {names} " \
                      f"out of bounds{where}"
        texts = {
            "nc": lambda: f"NC={value:g} {at}: at-fault {self.nc_collision_type[i]} collision with track "
                          f"{self.nc_track[i]!r}",
            "dac": lambda: f"DAC=0 {at}: a footprint corner leaves the drivable area",
            "ddc": lambda: f"DDC={value:g} {at}: driving against traffic"
                           + (" (intersections excepted)" if self.version == VERSION_V2_2 else ""),
            "tlc": lambda: f"TLC=0 {at}: the ego touches on-route lane connector {self.tlc_connector[i]!r} while its "
                           "light is red",
            "ttc": lambda: f"TTC=0 {at}: within 1 s of track {self.ttc_track[i]!r}",
            "lk": lambda: f"LK=0 {at}: 2 s more than 0.5 m off the PDM-Closed centerline",
        }
        return s, texts[key]()

    def failures(self, i: int) -> list[tuple[int, str]]:
        """(step, description) of every failing sub-metric of sample i, earliest first (see `failing_metrics`)."""
        return [(s, text) for s, _, text in self.failing_metrics(i)]

    def why_failed(self, i: int) -> str:
        """One line: the earliest failing sub-metric of sample i and its step, then any others."""
        failures = self.failures(i)
        score = "EPDMS" if self.version == VERSION_V2_2 else "PDMS"
        extra = ""
        if self.version == VERSION_V2_2 and self.rescued[i]:
            extra = f"; human filter rescued {', '.join(self.rescued[i])}"
        if not failures:
            return (f"no failing sub-metric: {score} {self.version} {self.pdms[i]:.3f} (EP {self.ep[i]:.3f}, "
                    f"{self.state_mode} states{extra})")
        text = failures[0][1]
        if len(failures) > 1:
            text += "; also " + "; ".join(f for _, f in failures[1:])
        return f"{text} [{score} {self.version} {self.pdms[i]:.3f}, {self.state_mode} states{extra}]"


@dataclass(frozen=True)
class _EgoGeometry:
    """What several metrics read of the states, computed once per scoring call (M, T leading axes)."""

    centers: np.ndarray  # (M, T, 2) box centres
    corners: np.ndarray  # (M, T, 4, 2) FL, RL, RR, FR
    cos: np.ndarray  # (M, T) cos(heading)
    sin: np.ndarray  # (M, T) sin(heading)
    speed: np.ndarray  # (M, T)
    center_x: np.ndarray  # (M, T) contiguous copies of the centre coordinates (1-D gathers by flat index)
    center_y: np.ndarray

    @staticmethod
    def of(states: EgoStates) -> _EgoGeometry:
        heading = states.poses[..., 2]
        centers = states.centers()
        return _EgoGeometry(centers, states.corners(), np.cos(heading), np.sin(heading), states.speed,
                            np.ascontiguousarray(centers[..., 0]), np.ascontiguousarray(centers[..., 1]))


def compute_ego_areas(states: EgoStates, context: SceneContext, geometry: _EgoGeometry | None = None) -> EgoAreas:
    """Ego area flags per state (pdm_scorer._calculate_ego_area) plus rear axle in an intersection (TTC)."""
    m, t = states.poses.shape[:2]
    if geometry is None:
        geometry = _EgoGeometry.of(states)
    corners = geometry.corners  # (M, T, 4, 2)
    centers = geometry.centers
    in_drivable = shapely.contains_xy(context.drivable_area, corners[..., 0], corners[..., 1])
    non_drivable = ~in_drivable.all(axis=-1)

    num_lanes = len(context.lane_ids)
    multiple_lanes = np.zeros((m, t), dtype=bool)
    in_route_lane = np.zeros((m, t), dtype=bool)
    if num_lanes:
        corner_counts = np.zeros((m, t, num_lanes), dtype=np.int8)
        # Flat indices: boolean-mask indexing of (M, T, 4) arrays costs ~4x a flatnonzero + 1-D take.
        cx, cy = corners[..., 0].ravel(), corners[..., 1].ravel()  # (M * T * 4,)
        px, py = centers[..., 0].ravel(), centers[..., 1].ravel()  # (M * T,)
        route_flat = in_route_lane.reshape(-1)  # a view
        for lane_idx, (polygon, bounds) in enumerate(zip(context.lane_polygons, context.lane_bounds, strict=True)):
            x0, y0, x1, y1 = bounds
            near = np.flatnonzero((cx >= x0) & (cx <= x1) & (cy >= y0) & (cy <= y1))
            if len(near):
                inside = np.zeros(cx.shape, dtype=bool)
                inside[near] = shapely.contains_xy(polygon, cx[near], cy[near])
                corner_counts[:, :, lane_idx] = inside.reshape(m, t, 4).sum(axis=-1, dtype=np.int8)
            if context.lane_on_route[lane_idx]:
                near_c = np.flatnonzero((px >= x0) & (px <= x1) & (py >= y0) & (py <= y1))
                if len(near_c):
                    route_flat[near_c] |= shapely.contains_xy(polygon, px[near_c], py[near_c])
        multiple_lanes = ((corner_counts > 0).sum(axis=-1) > 1) & np.all(corner_counts != 4, axis=-1)
    oncoming = ~in_route_lane
    in_intersection = shapely.contains_xy(context.intersections, states.poses[..., 0], states.poses[..., 1])
    return EgoAreas(multiple_lanes, non_drivable, oncoming, in_intersection)


def _bearing_deg(poses: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """|angle| (E,) in degrees between each rear-axle heading and the direction to the target (nuPlan idm utils)."""
    dx, dy = target_xy[:, 0] - poses[:, 0], target_xy[:, 1] - poses[:, 1]
    angle = np.abs(np.degrees(wrap_angle(np.arctan2(dy, dx) - poses[:, 2])))
    # nuPlan divides by the distance: coincident centres give NaN, i.e. neither ahead nor behind.
    return np.where(np.hypot(dx, dy) > 0.0, angle, np.nan)


def _first_per_pair(sample: np.ndarray, track: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Indices of the earliest event (by `order`) of every (sample, track) pair."""
    if len(sample) == 0:
        return np.zeros(0, dtype=np.int64)
    # One stable sort of a combined key orders as lexsort((order, track, sample)) does (order >= 0).
    order = np.asarray(order, dtype=np.int64)
    span = int(order.max()) + 1
    pair = sample.astype(np.int64) * (int(track.max()) + 1) + track
    perm = np.argsort(pair * span + order, kind="stable")
    p = pair[perm]
    first = np.ones(len(perm), dtype=bool)
    first[1:] = p[1:] != p[:-1]
    return perm[first]


def _close_pairs(ego_centers: np.ndarray, agent_centers: np.ndarray, agent_radii: np.ndarray,
                 mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sample, time, track) index triples whose bounding circles overlap (the exact test follows in shapely).

    ego_centers (M, T, 2); agent_centers (T, K, 2) with NaN where a track is absent, or (M, T, K, 2) per sample
    (reactive traffic); mask (M, T) optional.
    """
    # 1 cm of slack keeps the float32 broad phase conservative; the exact float64 test follows.
    radius = (EGO_BOUNDING_RADIUS + agent_radii + 0.01).astype(np.float32)  # (K,)
    ego = ego_centers.astype(np.float32)
    agents = agent_centers.astype(np.float32)
    if mask is not None and not mask.all():
        ego[~mask] = np.float32(np.nan)  # masked states reach nothing
    # Coarse phase: only tracks that come within reach of the box around all M ego centres at some time (a time
    # whose states are all masked gets an empty box: +inf .. -inf).
    finite = ~np.isnan(ego)
    low = np.where(finite, ego, np.float32(np.inf)).min(axis=0, initial=np.float32(np.inf))  # (T, 2)
    high = np.where(finite, ego, np.float32(-np.inf)).max(axis=0, initial=np.float32(-np.inf))
    inside = ((agents >= low[:, None] - radius[None, :, None]) & (agents <= high[:, None] + radius[None, :, None]))
    near = inside.all(axis=-1)
    if agents.ndim == 4:
        near = near.any(axis=0)
    tracks = np.flatnonzero(near.any(axis=0))  # NaN (absent tracks, all-masked times) compares False
    if len(tracks) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    # Fine phase by broadcasting over (M, T, K') (contiguous, no gathered copies of the ego centres).
    if agents.ndim == 4:
        dx = ego[..., 0][:, :, None] - agents[:, :, tracks, 0]
        dy = ego[..., 1][:, :, None] - agents[:, :, tracks, 1]
    else:
        dx = ego[..., 0][:, :, None] - agents[None, :, tracks, 0]
        dy = ego[..., 1][:, :, None] - agents[None, :, tracks, 1]
    dx *= dx
    dy *= dy
    dx += dy
    # flatnonzero + divmod: np.nonzero of a 3-D mask is ~8x slower (same C order).
    flat = np.flatnonzero(dx <= radius[tracks] * radius[tracks])  # NaN compares False
    sample, rest = np.divmod(flat, dx.shape[1] * dx.shape[2])
    time, k = np.divmod(rest, dx.shape[2])
    return sample, time, tracks[k]


def rectangles_intersect(center_a: np.ndarray, half_a: np.ndarray, yaw_a: np.ndarray, center_b: np.ndarray,
                         half_b: np.ndarray, yaw_b: np.ndarray) -> np.ndarray:
    """Elementwise overlap (touching counts, as shapely's `intersects`) of rectangles by the separating axis test.

    center_*: (P, 2); half_*: (P, 2) half length / half width; yaw_*: (P,). Returns (P,) bool.
    """
    return _rectangles_intersect_trig(center_a[:, 0], center_a[:, 1], half_a[:, 0], half_a[:, 1], np.cos(yaw_a),
                                      np.sin(yaw_a), center_b[:, 0], center_b[:, 1], half_b[:, 0], half_b[:, 1],
                                      np.cos(yaw_b), np.sin(yaw_b))


def _rectangles_intersect_trig(ax: np.ndarray, ay: np.ndarray, a_half_l: np.ndarray | float,
                               a_half_w: np.ndarray | float, ca: np.ndarray, sa: np.ndarray, bx: np.ndarray,
                               by: np.ndarray, b_half_l: np.ndarray, b_half_w: np.ndarray, cb: np.ndarray,
                               sb: np.ndarray) -> np.ndarray:
    """`rectangles_intersect` by components (P,) (a's half sizes may be scalars), cosines / sines of the yaws given."""
    dx = bx - ax
    dy = by - ay
    separated = np.zeros(len(dx), dtype=bool)
    for nx, ny in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        reach_a = a_half_l * np.abs(ca * nx + sa * ny) + a_half_w * np.abs(-sa * nx + ca * ny)
        reach_b = b_half_l * np.abs(cb * nx + sb * ny) + b_half_w * np.abs(-sb * nx + cb * ny)
        separated |= np.abs(dx * nx + dy * ny) > reach_a + reach_b
    return ~separated


@dataclass(frozen=True)
class _TrackBoxes:
    """The GT boxes as the separating-axis test reads them: (T * K,) arrays, flat index time * K + track (per-sample
    observations: (M * T * K,), flat index (sample * T + time) * K + track)."""

    x: np.ndarray
    y: np.ndarray
    half_l: np.ndarray
    half_w: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    num_tracks: int
    num_times: int = 0  # > 0: per-sample boxes

    @staticmethod
    def of(obs: AgentObservation | PerSampleObservation) -> _TrackBoxes:
        flat = obs.boxes.reshape(-1, obs.boxes.shape[-1])
        yaw = flat[:, 6]
        return _TrackBoxes(flat[:, 0].copy(), flat[:, 1].copy(), flat[:, 3] / 2, flat[:, 4] / 2, np.cos(yaw),
                           np.sin(yaw), obs.num_tracks, obs.num_times if _per_sample(obs) else 0)

    def index(self, sample: np.ndarray, obs_time: np.ndarray, track: np.ndarray) -> np.ndarray:
        if self.num_times:
            return (sample * self.num_times + obs_time) * self.num_tracks + track
        return obs_time * self.num_tracks + track


def _per_sample(obs: AgentObservation | PerSampleObservation) -> bool:
    return getattr(obs, "per_sample", False)


def _track_xy(obs: AgentObservation | PerSampleObservation, sample: np.ndarray, time: np.ndarray,
              track: np.ndarray) -> np.ndarray:
    """(P, 2) box centres of (sample, time, track) triples (the sample is ignored under log replay)."""
    if _per_sample(obs):
        return obs.boxes[sample, time, track, :2]
    return obs.boxes[time, track, :2]


def _track_polygons(obs: AgentObservation | PerSampleObservation, sample: np.ndarray, time: np.ndarray,
                    track: np.ndarray) -> np.ndarray:
    """(P,) shapely box polygons of (sample, time, track) triples."""
    if _per_sample(obs):
        return shapely.polygons(box_corners_2d(obs.boxes[sample, time, track]))
    return obs.polygons()[time, track]


def _ego_hits(ego_x: np.ndarray, ego_y: np.ndarray, geometry: _EgoGeometry, state: np.ndarray, boxes: _TrackBoxes,
              obs_time: np.ndarray, track: np.ndarray, sample: np.ndarray | None = None) -> np.ndarray:
    """Exact ego-box vs track-box overlap for candidate pairs: ego centres (P,) x, y, the heading of the state with
    flat index `state` (sample * T + time) (P,), track boxes at (obs_time, track) (P,). 1-D gathers throughout
    (a (P, 2) fancy gather costs ~10x two 1-D ones)."""
    box = boxes.index(sample, obs_time, track)
    return _rectangles_intersect_trig(ego_x, ego_y, EGO_LENGTH / 2, EGO_WIDTH / 2, geometry.cos.ravel()[state],
                                      geometry.sin.ravel()[state], boxes.x[box], boxes.y[box], boxes.half_l[box],
                                      boxes.half_w[box], boxes.cos[box], boxes.sin[box])


def _overlaps_now(states: EgoStates, obs: AgentObservation, geometry: _EgoGeometry, boxes: _TrackBoxes
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sample, time, track) of every ego box overlapping a GT box at the same time step (NC, and TTC at 0 s)."""
    if obs.num_tracks == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    t = states.poses.shape[1]
    sample, time, track = _close_pairs(geometry.centers, obs.padded_centers(t), obs.radii)
    state = sample * t + time
    hit = _ego_hits(geometry.center_x.ravel()[state], geometry.center_y.ravel()[state], geometry, state, boxes, time,
                    track, sample)
    return sample[hit], time[hit], track[hit]


def _first_event_per_sample(sample: np.ndarray, events: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(samples, event) of the first entry of each sample in `events` (indices into `sample`, already ordered)."""
    samples, first = np.unique(sample[events], return_index=True)
    return samples, events[first]


def _no_at_fault_collisions(states: EgoStates, areas: EgoAreas, obs: AgentObservation, config: MetricsConfig,
                            overlaps: tuple[np.ndarray, np.ndarray, np.ndarray], geometry: _EgoGeometry
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    m = states.poses.shape[0]
    scores = np.ones(m)
    steps = np.full(m, -1, dtype=np.int64)
    tracks = np.full(m, "", dtype=object)
    types = np.full(m, "", dtype=object)
    sample, time, track = overlaps
    if len(sample) == 0:
        return scores, steps, tracks, types
    # A track first met in a non-at-fault collision is ignored afterwards, and one met in an at-fault collision
    # has already set the score, so each (sample, track) pair is decided by its earliest event alone (the
    # reference loops over time and appends non-at-fault tracks to a skip list).
    first = _first_per_pair(sample, track, time)
    sample, time, track = sample[first], time[first], track[first]

    pose = states.poses[sample, time]
    stopped_ego = geometry.speed[sample, time] <= config.collision_stopped_speed_threshold
    stopped_track = ~obs.is_agent[track] | (obs.first_speed[track] <= config.collision_stopped_speed_threshold)
    behind = _bearing_deg(pose, _track_xy(obs, sample, time, track)) > config.behind_angle_deg
    undecided = ~(stopped_ego | stopped_track | behind)
    front = np.zeros(len(sample), dtype=bool)
    if undecided.any():
        edges = shapely.linestrings(geometry.corners[sample[undecided], time[undecided]][:, [0, 3]])
        front[undecided] = shapely.intersects(edges, _track_polygons(obs, sample[undecided], time[undecided],
                                                                     track[undecided]))
    kind = np.select([stopped_ego, stopped_track, behind, front], [0, 1, 2, 3], default=4)
    lateral_at_fault = (kind == 4) & (areas.multiple_lanes[sample, time] | areas.non_drivable[sample, time])
    at_fault = (kind == 1) | (kind == 3) | lateral_at_fault

    events = np.flatnonzero(at_fault)[np.argsort(time[at_fault], kind="stable")]
    # The score is the worst at-fault value; step, track and type are those of the earliest at-fault event.
    np.minimum.at(scores, sample[events], np.where(obs.is_agent[track[events]], 0.0, 0.5))
    hit, first = _first_event_per_sample(sample, events)
    steps[hit] = time[first]
    tokens = np.array(obs.track_tokens, dtype=object)
    tracks[hit] = tokens[track[first]]
    types[hit] = np.array(_COLLISION_TYPES, dtype=object)[kind[first]]
    return scores, steps, tracks, types


def _time_to_collision(states: EgoStates, areas: EgoAreas, obs: AgentObservation, config: MetricsConfig,
                       overlaps: tuple[np.ndarray, np.ndarray, np.ndarray], geometry: _EgoGeometry,
                       boxes: _TrackBoxes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m, t = states.poses.shape[:2]
    scores = np.ones(m)
    steps = np.full(m, -1, dtype=np.int64)
    tracks = np.full(m, "", dtype=object)
    speed = geometry.speed
    moving = speed >= config.ttc_stopped_speed_threshold  # slower states are skipped
    if not moving.any() or obs.num_tracks == 0:
        return scores, steps, tracks
    futures = np.asarray(config.ttc_future_steps, dtype=np.int64)
    span = t + int(futures.max())
    agent_centers = obs.padded_centers(span)
    velocity_x, velocity_y = geometry.cos * speed, geometry.sin * speed  # (M, T)
    ev_sample, ev_time, ev_order, ev_track = [], [], [], []
    for j, future in enumerate(futures):
        if future == 0:  # the unprojected ego box: the NC overlaps, restricted to moving states
            sample, time, track = overlaps
            keep = moving[sample, time]
            ev_sample.append(sample[keep])
            ev_time.append(time[keep])
            ev_order.append(time[keep] * len(futures) + j)
            ev_track.append(track[keep])
            continue
        delta = float(future) * float(states.times_s[1])
        # The polygon pushed ahead along the heading (pdm_scorer._calculate_ttc) is the ego box moved by v*dt.
        projected_x = geometry.center_x + velocity_x * delta
        projected_y = geometry.center_y + velocity_y * delta
        sample, time, track = _close_pairs(np.stack([projected_x, projected_y], axis=-1),
                                           agent_centers[..., future:future + t, :, :], obs.radii, moving)
        if len(sample) == 0:
            continue
        state = sample * t + time
        hit = _ego_hits(projected_x.ravel()[state], projected_y.ravel()[state], geometry, state, boxes, time + future,
                        track, sample)
        ev_sample.append(sample[hit])
        ev_time.append(time[hit])
        ev_order.append(time[hit] * len(futures) + j)
        ev_track.append(track[hit])
    if not ev_sample or sum(len(e) for e in ev_sample) == 0:
        return scores, steps, tracks
    sample = np.concatenate(ev_sample)
    time = np.concatenate(ev_time)
    order = np.concatenate(ev_order)
    track = np.concatenate(ev_track)
    # As for NC, the earliest event of each (sample, track) pair decides (non-failing tracks are skipped after).
    first = _first_per_pair(sample, track, order)
    sample, time, order, track = sample[first], time[first], order[first], track[first]
    future_time = time + futures[order % len(futures)]
    pose = states.poses[sample, time]
    bearing = _bearing_deg(pose, _track_xy(obs, sample, future_time, track))
    ahead = bearing < config.ahead_angle_deg
    behind = bearing > config.behind_angle_deg
    exposed = (areas.multiple_lanes[sample, time] | areas.non_drivable[sample, time]
               | areas.rear_axle_in_intersection[sample, time])
    fails = np.flatnonzero(ahead | (exposed & ~behind))
    failed, e = _first_event_per_sample(sample, fails[np.argsort(order[fails], kind="stable")])
    scores[failed] = 0.0
    steps[failed] = time[e]
    tracks[failed] = np.array(obs.track_tokens, dtype=object)[track[e]]
    return scores, steps, tracks


def _driving_direction(states: EgoStates, areas: EgoAreas, config: MetricsConfig, geometry: _EgoGeometry
                       ) -> tuple[np.ndarray, np.ndarray]:
    centers = geometry.centers
    m, t = centers.shape[:2]
    progress = np.zeros((m, t))
    progress[:, 1:] = np.linalg.norm(np.diff(centers, axis=1), axis=-1)
    progress[~areas.oncoming] = 0.0
    horizon = int(config.ddc_horizon_s / float(states.times_s[1]))
    cumulative = np.concatenate([np.zeros((m, 1)), np.cumsum(progress, axis=1)], axis=1)
    end = np.arange(t) + 1
    start = np.maximum(0, np.arange(t) - horizon)
    if config.ddc_variant == DDC_FIXED:
        windows = cumulative[:, end] - cumulative[:, start]  # (M, T): sum over steps t-horizon .. t
    else:
        # GoalFlow / NAVSIM v1.0: the window slices the candidate axis, row i sums candidates i-horizon .. i.
        per_candidate = np.concatenate([np.zeros((1, t)), np.cumsum(progress, axis=0)], axis=0)
        rows = np.arange(m)
        windows = per_candidate[rows + 1] - per_candidate[np.maximum(0, rows - horizon)]
    worst = windows.max(axis=1)
    worst_step = windows.argmax(axis=1)
    scores = np.where(worst < config.ddc_compliance_threshold, 1.0,
                      np.where(worst < config.ddc_violation_threshold, 0.5, 0.0))
    return scores, np.where(scores < 1.0, worst_step, -1)


def aggregate_pdms(multiplier: np.ndarray, ep: np.ndarray, ttc: np.ndarray, comfort: np.ndarray,
                   config: MetricsConfig) -> np.ndarray:
    """PDMS (M,) = multipliers x the weighted mean of EP, TTC and comfort, summed in PDMScorer's metric order."""
    weight_sum = config.progress_weight + config.ttc_weight + config.comfort_weight
    return multiplier * ((config.progress_weight * ep + config.ttc_weight * ttc + config.comfort_weight * comfort)
                         / weight_sum)


def normalised_progress(weighted_progress: np.ndarray, multiplier: np.ndarray, reference_progress_m: float,
                        threshold_m: float) -> np.ndarray:
    """EP (M,) of trajectories each scored beside one reference (PDMScorer._aggregate_scores on the pair).

    weighted_progress: (M,) raw progress x multipliers; reference_progress_m: the reference's raw progress x its
    multipliers (0 without a reference). Each row is normalised by max(reference, own); when that is at most
    `threshold_m`, EP is 1 where the multiplier is non-zero and 0 elsewhere.
    """
    best = np.maximum(weighted_progress, float(reference_progress_m))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(best > 0, weighted_progress / np.where(best > 0, best, 1.0), 0.0)
    return np.where(best > threshold_m, ratio, np.where(multiplier == 0.0, 0.0, 1.0))


@dataclass(frozen=True)
class PreviousPlan:
    """The previous frame's plan as v2.2's extended comfort reads it (one trajectory).

    Attributes:
        headings: (T,) rear-axle headings rad of its 41 simulated states (any fixed frame).
        acceleration: (T, 2) rear-axle (longitudinal, lateral) m/s^2 of those states.
        interval_s: this frame's start time minus the previous one's (0.5 s in a 2 Hz log; < 0.55 s).
    """

    headings: np.ndarray
    acceleration: np.ndarray
    interval_s: float

    @staticmethod
    def of(states: EgoStates, row: int, interval_s: float) -> PreviousPlan:
        """Row `row` of the previous frame's scored states."""
        return PreviousPlan(np.asarray(states.poses[row, :, 2], dtype=np.float64),
                            np.asarray(states.acceleration[row], dtype=np.float64), float(interval_s))


def _traffic_light_compliance(geometry: _EgoGeometry, red_lights: tuple[tuple[tuple[str, BaseGeometry], ...], ...]
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TLC (M,), its first step (M,) and the red connector met there (M,): v2.2's
    `_calculate_traffic_light_compliance`, the ego polygon of each step (t = 0 included) intersecting (touching
    counts) a red on-route connector polygon of that step."""
    m, t = geometry.centers.shape[:2]
    scores = np.ones(m)
    steps = np.full(m, -1, dtype=np.int64)
    connectors = np.full(m, "", dtype=object)
    polygons = None
    for step in range(min(t, len(red_lights))):
        if not red_lights[step]:
            continue
        if polygons is None:
            polygons = shapely.polygons(geometry.corners)  # (M, T)
        open_rows = scores == 1.0
        for connector_id, polygon in red_lights[step]:
            if not open_rows.any():
                break
            hit = open_rows & shapely.intersects(polygons[:, step], polygon)
            scores[hit] = 0.0
            steps[hit] = step
            connectors[hit] = connector_id
            open_rows &= ~hit
    return scores, steps, connectors


_V2_COLUMNS = dict(zip(SUB_METRIC_COLUMNS, ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc"), strict=True))


def _collisions_and_drivable_area(states: EgoStates, context: SceneContext, config: MetricsConfig) -> tuple:
    """What every version scores first: the ego geometry and areas, the track boxes and those overlapping the ego
    now, NC (value,
    step, track, collision type) and DAC (value, step, last-state value)."""
    geometry = _EgoGeometry.of(states)
    areas = compute_ego_areas(states, context, geometry)
    boxes = _TrackBoxes.of(context.observation)
    overlaps = _overlaps_now(states, context.observation, geometry, boxes)
    nc = _no_at_fault_collisions(states, areas, context.observation, config, overlaps, geometry)
    off_road = areas.non_drivable
    dac = (np.where(off_road.any(axis=1), 0.0, 1.0), np.where(off_road.any(axis=1), off_road.argmax(axis=1), -1),
           np.where(off_road[:, -1], 0.0, 1.0))
    return geometry, areas, boxes, overlaps, nc, dac


def _reference_masked_progress(reference: EgoStates, context: SceneContext, config: MetricsConfig) -> np.ndarray:
    """(M,) PDM-Closed's raw progress x NC x DAC x DDC x TLC with its NC against each candidate's own (per-sample)
    observation: pdm_score scores the pair (PDM-Closed, candidate) against the candidate's traffic rollout."""
    obs = context.observation
    m = obs.num_samples
    dt = float(reference.times_s[1])
    one = _EgoGeometry.of(reference)
    areas_one = compute_ego_areas(reference, context, one)
    dac = 0.0 if areas_one.non_drivable.any() else 1.0
    inside = in_intersections(one.centers, context.intersection_polygons)
    ddc = driving_direction_v2(one.centers, areas_one.oncoming, inside, config.ddc_horizon_s, dt,
                               config.ddc_compliance_threshold, config.ddc_violation_threshold)[0]
    tlc = _traffic_light_compliance(one, context.red_lights)[0]
    raw = progress_along(context.centerline.line, one.centers[:, 0], one.centers[:, -1])
    repeated = dataclasses.replace(
        reference, poses=np.repeat(reference.poses, m, axis=0), velocity=np.repeat(reference.velocity, m, axis=0),
        acceleration=np.repeat(reference.acceleration, m, axis=0),
        steering_angle=np.repeat(reference.steering_angle, m, axis=0))
    geometry = _EgoGeometry.of(repeated)
    areas = EgoAreas(*(np.repeat(a, m, axis=0) for a in (areas_one.multiple_lanes, areas_one.non_drivable,
                                                          areas_one.oncoming, areas_one.rear_axle_in_intersection)))
    boxes = _TrackBoxes.of(obs)
    overlaps = _overlaps_now(repeated, obs, geometry, boxes)
    nc = _no_at_fault_collisions(repeated, areas, obs, config, overlaps, geometry)[0]
    return float(raw[0]) * nc * dac * float(ddc[0]) * float(tlc[0])


def reactive_reference_progress(states: EgoStates, context: SceneContext, config: MetricsConfig) -> np.ndarray | None:
    """(M,) the EP reference of each candidate under reactive traffic (PDM-Closed's raw progress x NC x DAC x DDC x
    TLC, its NC against the candidate's own rollout), None without reactive inputs or reference states."""
    traffic = context.reactive
    if traffic is None or traffic.reference_states is None:
        return None
    context = dataclasses.replace(context, observation=reactive_observation(traffic, states.poses, states.speed))
    return _reference_masked_progress(traffic.reference_states, context, config)


def _score_states_v22(states: EgoStates, context: SceneContext, config: MetricsConfig,
                      reference_progress_m: float | None, reference_name: str, human_rows: ScorerRows | None,
                      previous_plan: PreviousPlan | None) -> TrajectoryMetrics:
    """NAVSIM v2.2's PDMScorer rows (+ the human filter and compute_final_scores) of precomputed states; the
    context carries v2.2's observation, red lights and history (metrics.scoring builds them)."""
    m, t = states.poses.shape[:2]
    dt = float(states.times_s[1])
    reference_masked = None
    if config.traffic == TRAFFIC_REACTIVE:
        traffic = context.reactive
        if traffic is None:
            raise InvalidParameter("reactive traffic needs the scene's reactive inputs: build the context with "
                                   "metrics.scoring.build_scoring_context(scene, config)")
        context = dataclasses.replace(context, observation=reactive_observation(traffic, states.poses, states.speed))
        if reference_progress_m is not None and traffic.reference_states is not None:
            reference_masked = _reference_masked_progress(traffic.reference_states, context, config)
    geometry, areas, boxes, overlaps, (nc, nc_step, nc_track, nc_type), (dac, dac_step, dac_last) = \
        _collisions_and_drivable_area(states, context, config)
    centers = geometry.centers
    centre_in_intersection = in_intersections(centers, context.intersection_polygons)
    ddc, ddc_step, _ = driving_direction_v2(centers, areas.oncoming, centre_in_intersection, config.ddc_horizon_s,
                                            dt, config.ddc_compliance_threshold, config.ddc_violation_threshold)
    tlc, tlc_step, tlc_connector = _traffic_light_compliance(geometry, context.red_lights)
    ttc_all, ttc_step_all, ttc_track = _time_to_collision(states, areas, context.observation, config, overlaps,
                                                          geometry, boxes)
    ttc, ttc_step = ttc_within_horizon(ttc_all, ttc_step_all, (t - 1) - int(max(config.ttc_future_steps)))
    ttc_track = np.where(ttc_step < 0, "", ttc_track).astype(object)

    ep_raw = progress_along(context.centerline.line, centers[:, 0], centers[:, -1])
    multiplier = nc * dac * ddc * tlc
    reference = 0.0 if reference_progress_m is None else float(reference_progress_m)
    if reference_masked is None:
        ep = pairwise_progress_v2(ep_raw, multiplier, reference, config.progress_distance_threshold)
    else:  # reactive: PDM-Closed's NC under each candidate's own traffic
        ep = np.empty(m)
        for value in np.unique(reference_masked):
            rows = reference_masked == value
            ep[rows] = pairwise_progress_v2(ep_raw[rows], multiplier[rows], float(value),
                                            config.progress_distance_threshold)
    lk, lk_step = lane_keeping(centers, context.centerline.line, context.intersection_polygons, interval_s=dt,
                               in_intersection=centre_in_intersection)

    yaw_rate, yaw_acceleration = bicycle_yaw_rates(states.velocity[..., 0], states.steering_angle, dt)
    hc_checks, hc_first = history_comfort_checks(context.history, states.poses[..., 2], states.acceleration,
                                                 yaw_rate, yaw_acceleration, dt)
    hc = hc_checks.all(axis=1).astype(np.float64)
    past = 0 if context.history is None else len(context.history)
    first_any = np.where(hc_first < 0, np.iinfo(np.int64).max, hc_first).min(axis=1)
    hc_step = np.where(hc < 1.0, np.maximum(first_any - past, 0), -1)
    if previous_plan is None:
        ec = np.full(m, np.nan)
    else:
        ec = extended_comfort(states.poses[..., 2], states.acceleration, previous_plan.headings,
                              previous_plan.acceleration, previous_plan.interval_s, dt)

    weights = EPDMSWeights(config.progress_weight, config.ttc_weight, config.lane_keeping_weight,
                           config.history_comfort_weight, config.extended_comfort_weight)
    raw_rows = scorer_rows(nc, dac, ddc, tlc, ep, ttc, lk, hc, weights)
    rows = raw_rows if human_rows is None else apply_human_filter(raw_rows, human_rows, config.human_filter)
    epdms = final_scores(rows, ec)
    rescued = np.empty(m, dtype=object)
    for i in range(m):
        rescued[i] = tuple(_V2_COLUMNS[name] for name in SUB_METRIC_COLUMNS
                           if getattr(rows, name)[i] != getattr(raw_rows, name)[i])
    shown = {_V2_COLUMNS[name]: np.asarray(getattr(rows, name), dtype=np.float64) for name in SUB_METRIC_COLUMNS}

    # v1.1's comfort is not a v2.2 metric (HC replaces it): not computed, NaN, no check failed
    comfort, comfort_step = np.full(m, np.nan), np.full(m, -1, dtype=np.int64)
    checks = np.ones((m, len(COMFORT_CHECK_NAMES)), dtype=bool)

    other = ((shown["ttc"] < 1.0) | (shown["ddc"] < 1.0) | (shown["tlc"] < 1.0) | (shown["lk"] < 1.0)
             | (shown["hc"] < 1.0) | (ec < 1.0))
    outcome = np.select([shown["nc"] < 1.0, shown["dac"] < 1.0, other],
                        [OUTCOME_COLLISION, OUTCOME_OFF_ROAD, OUTCOME_OTHER], default=OUTCOME_SAFE).astype(object)
    threshold = config.progress_distance_threshold
    if reference_progress_m is None:
        ep_reference = (f"own raw progress / (raw x NC*DAC*DDC*TLC), clipped to 1 (no reference trajectory; "
                        f"<= {threshold:g} m -> 1)")
    elif reference_masked is not None:
        ep_reference = (f"raw progress / max(own, {reference_name}'s) of raw progress x NC*DAC*DDC*TLC, clipped to "
                        f"1, {reference_name}'s NC under each candidate's reactive traffic ({reference_name} "
                        f"{float(reference_masked.min()):.2f} .. {float(reference_masked.max()):.2f} m; "
                        f"<= {threshold:g} m -> 1)")
    else:
        ep_reference = (f"raw progress / max(own, {reference_name} = {reference:.2f} m) of raw progress x "
                        f"NC*DAC*DDC*TLC, clipped to 1 (NAVSIM v2.2's pairwise normalisation; <= {threshold:g} m "
                        "-> 1)")
    filter_mode = config.human_filter if human_rows is not None else HUMAN_FILTER_OFF
    return TrajectoryMetrics(
        nc=shown["nc"], nc_step=nc_step, nc_track=nc_track, nc_collision_type=nc_type,
        dac=shown["dac"], dac_step=dac_step, dac_last_point=dac_last, ddc=shown["ddc"],
        ddc_step=ddc_step, ttc=shown["ttc"], ttc_step=ttc_step, ttc_track=ttc_track, ep=shown["ep"],
        ep_raw_m=ep_raw, comfort=comfort, comfort_checks=checks, comfort_step=comfort_step,
        pdms=epdms, multiple_lanes=areas.multiple_lanes, non_drivable=areas.non_drivable,
        oncoming=areas.oncoming, outcome=outcome, version=config.version,
        state_mode=states.state_mode, ep_reference=ep_reference, centerline=context.centerline.description,
        states=states, dt=dt, tlc=shown["tlc"], tlc_step=tlc_step, tlc_connector=tlc_connector, lk=shown["lk"],
        lk_step=lk_step, hc=shown["hc"], hc_checks=hc_checks, hc_step=hc_step, ec=ec, epdms=epdms,
        rescued=rescued, human_filter=filter_mode,
    )


def score_states(states: EgoStates, context: SceneContext, config: MetricsConfig | None = None,
                 reference_progress_m: float | None = None, reference_name: str = "PDM-Closed", *,
                 human_rows: ScorerRows | None = None, previous_plan: PreviousPlan | None = None
                 ) -> TrajectoryMetrics:
    """Score precomputed states. Each row is independent of the others: EP pairs it with the reference only.

    v2.2 only: `human_rows` (the human's unfiltered v2.2 rows, metrics.scoring) switches the human filter on
    (config.human_filter), `previous_plan` gives EC (NaN without it)."""
    config = config or MetricsConfig()
    if config.version == VERSION_V2_2:
        return _score_states_v22(states, context, config, reference_progress_m, reference_name, human_rows,
                                 previous_plan)
    m, t = states.poses.shape[:2]
    geometry, areas, boxes, overlaps, (nc, nc_step, nc_track, nc_type), (dac, dac_step, dac_last) = \
        _collisions_and_drivable_area(states, context, config)
    ddc, ddc_step = _driving_direction(states, areas, config, geometry)
    ttc, ttc_step, ttc_track = _time_to_collision(states, areas, context.observation, config, overlaps, geometry,
                                                  boxes)

    centers = geometry.centers
    ep_raw = progress_along(context.centerline.line, centers[:, 0], centers[:, -1])
    multiplier = nc * dac * (ddc if config.version == VERSION_V1_0 else 1.0)
    weighted_progress = ep_raw * multiplier
    reference = 0.0 if reference_progress_m is None else float(reference_progress_m)
    ep = normalised_progress(weighted_progress, multiplier, reference, config.progress_distance_threshold)

    checks, check_steps = comfort_checks(states.acceleration, states.poses[..., 2], float(states.times_s[1]))
    comfort = checks.all(axis=1).astype(np.float64)
    comfort_step = np.where(comfort < 1.0, np.where(check_steps < 0, t, check_steps).min(axis=1), -1)

    pdms = aggregate_pdms(multiplier, ep, ttc, comfort, config)

    other = (ttc < 1.0) | (comfort < 1.0) | ((ddc < 1.0) if config.version == VERSION_V1_0 else False)
    outcome = np.select([nc < 1.0, dac < 1.0, other], [OUTCOME_COLLISION, OUTCOME_OFF_ROAD, OUTCOME_OTHER],
                        default=OUTCOME_SAFE).astype(object)

    multipliers = "NC*DAC*DDC" if config.version == VERSION_V1_0 else "NC*DAC"
    if reference_progress_m is None:
        ep_reference = (f"own raw progress x {multipliers} (no reference trajectory; "
                        f"<= {config.progress_distance_threshold:g} m -> 1)")
    else:
        ep_reference = (f"max(own, {reference_name} = {reference:.2f} m) of raw progress x {multipliers} "
                        f"(NAVSIM's pairwise normalisation; <= {config.progress_distance_threshold:g} m -> 1)")
    return TrajectoryMetrics(
        nc=nc, nc_step=nc_step, nc_track=nc_track, nc_collision_type=nc_type,
        dac=dac, dac_step=dac_step, dac_last_point=dac_last, ddc=ddc,
        ddc_step=ddc_step, ttc=ttc, ttc_step=ttc_step, ttc_track=ttc_track, ep=ep,
        ep_raw_m=ep_raw, comfort=comfort, comfort_checks=checks, comfort_step=comfort_step,
        pdms=pdms, multiple_lanes=areas.multiple_lanes, non_drivable=areas.non_drivable,
        oncoming=areas.oncoming, outcome=outcome, version=config.version,
        state_mode=states.state_mode, ep_reference=ep_reference, centerline=context.centerline.description,
        states=states, dt=float(states.times_s[1]),
    )


def score_trajectories(trajectories: np.ndarray, scene_context: SceneContext, config: MetricsConfig | None = None,
                       reference_progress_m: float | None = None) -> TrajectoryMetrics:
    """PDM sub-metrics of candidate trajectories, each scored on its own beside the EP reference.

    Args:
        trajectories: (M, 8, 3) float rear-axle poses (x, y, heading) at 0.5 s .. 4.0 s in the current ego frame.
        scene_context: from `build_scene_context` / `scene_context_from_scene`.
        config: version ("v1.1" default / "v1.0") and state mode ("lqr_bicycle" default / "interpolated").
        reference_progress_m: the EP reference's raw progress x multipliers (metrics.scoring computes PDM-Closed's
            once per scene); None normalises each trajectory by its own progress.
    Returns:
        TrajectoryMetrics with (M,) arrays.
    """
    config = config or MetricsConfig()
    traj = np.asarray(trajectories, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[-1] != 3:
        raise InvalidParameter(f"trajectories must be (M, N, 3) poses, got shape {traj.shape}")
    states = compute_states(traj, scene_context.ego_velocity, scene_context.ego_acceleration, config.state_mode)
    return score_states(states, scene_context, config, reference_progress_m)
