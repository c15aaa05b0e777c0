"""The geometry and signals behind NAVSIM v2.2's sub-metrics for one scored trajectory, for a viewer to draw
(issue 25). Pure functions over what scoring exposes (metrics.pdm.SceneContext, TrajectoryMetrics); no I/O, no
viewer calls. Everything is in the current ego frame (rear axle, x forward, y left, metres), steps index the 41
simulated states at `scores.dt` (0.1 s).

A sub-metric "fires" for a row when its own rule failed there, i.e. its first-failure step is >= 0 (before the
human filter: a filtered column that was set back to 1 still fires, and `rescued` says so). What `explain` returns
for each, and when (None / empty otherwise):
- TLC: fires -> the red on-route lane connector (id, polygon) the ego box first touches, the step it does and the
  ego box there, and every other red connector it meets later (first step each);
- LK: fires -> the 0.5 m corridor around the PDM-Closed centerline (the part within 15 m of the trajectory's
  centres) and the 20 counted steps of the run that failed (in-intersection steps neither count nor reset);
- DDC: fires -> every off-route travel segment (c_{t-1} -> c_t of a step whose centre is in no on-route lane and
  in no intersection: what DDC sums) and the worst 1-s window [max(0, s - 10), s] with its sum;
- intersections: the intersection polygons the centre enters, when LK or DDC fires or when a step they exempt
  (centre in an intersection) would have counted for either (> 0.5 m off the centerline, or off every on-route
  lane): where DDC and LK are off;
- TTC: fires -> the ego box and the agent's box at the first failing step, and the first of the projections 0, 0.3,
  0.6, 0.9 s ahead whose pushed ego box meets the agent's box then (NAVSIM's `_calculate_ttc`), None if the
  exact box test finds none;
- HC: fires -> the six comfort signals over the logged history + the 41 states (times < 0: the history), their
  bounds and first violating steps;
- EC: defined (the previous frame's plan given) and EC = 0 -> the two overlapping plans: this plan's first 41 - k
  poses and the previous plan's last 41 - k (k = round(interval / dt)), both in the current ego frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from goalflow_core.geometry import ego_corners, local_to_global
from goalflow_core.metrics.comfort import COMFORT_BOUNDS, COMFORT_CHECK_NAMES, bound_checks
from goalflow_core.metrics.states import compute_states
from goalflow_core.metrics.v2.extended_comfort import overlap_offset
from goalflow_core.metrics.v2.history_comfort import HistoryStates, comfort_signals_v2, padded_comfort_inputs
from goalflow_core.metrics.v2.lane import (
    DDC_HORIZON_S,
    LANE_KEEPING_DEVIATION_LIMIT_M,
    centerline_deviation,
    in_intersections,
    lane_keeping_steps_required,
)
from goalflow_core.metrics.v2.signals import bicycle_yaw_rates
from goalflow_core.metrics.v2.ttc import TTC_FUTURE_STEPS

if TYPE_CHECKING:
    from goalflow_core.metrics.observation import AgentObservation
    from goalflow_core.metrics.pdm import SceneContext, TrajectoryMetrics
    from goalflow_core.metrics.previous_frame import PreviousFrame

CORRIDOR_MARGIN_M = 15.0  # how far around the trajectory's centres the LK corridor is kept


@dataclass(frozen=True)
class TlcGeometry:
    """The red connector TLC failed on: its id, polygon, the step (0.1 s) and the ego corners (4, 2) there; `later`:
    the other red connectors the ego box meets, (first step, id, polygon) each, in step order."""

    step: int
    connector_id: str
    polygon: BaseGeometry
    ego_corners: np.ndarray
    shown: float  # the shown TLC (1.0 where the human filter rescued it)
    later: tuple[tuple[int, str, BaseGeometry], ...] = ()


@dataclass(frozen=True)
class LkGeometry:
    """LK's corridor (a polygon), the failing run's counted steps (k,) and centres (k, 2), the step it failed."""

    corridor: BaseGeometry
    run_steps: np.ndarray
    run_centres: np.ndarray
    step: int
    shown: float


@dataclass(frozen=True)
class DdcGeometry:
    """DDC's off-route travel: segments (n, 2, 2) ending at steps (n,), the worst window [start, end] and its
    segments (w, 2, 2) and sum (m)."""

    segments: np.ndarray
    segment_steps: np.ndarray
    window: tuple[int, int]
    window_segments: np.ndarray
    window_m: float
    shown: float


@dataclass(frozen=True)
class TtcGeometry:
    """TTC's first failure: the step, the track, the ego (4, 2) and agent (4, 2) corners there; the projection
    (future steps ahead, -1 if none met) with the pushed ego and the agent's corners at step + future."""

    step: int
    track: str
    ego_corners: np.ndarray
    agent_corners: np.ndarray | None
    future: int
    projected_ego_corners: np.ndarray | None
    projected_agent_corners: np.ndarray | None
    shown: float = 0.0  # the shown TTC (1.0 where the human filter rescued it)


@dataclass(frozen=True)
class HcSignals:
    """HC's six signals: times_s (H + T,) (< 0: the logged history), name -> values (H + T,), bounds (low, high),
    name -> first violating index into times_s (-1 if none), H."""

    times_s: np.ndarray
    values: dict[str, np.ndarray]
    bounds: dict[str, tuple[float, float]]
    first_failure: dict[str, int]
    history_length: int

    @property
    def failing(self) -> tuple[str, ...]:
        return tuple(name for name in COMFORT_CHECK_NAMES if self.first_failure[name] >= 0)


@dataclass(frozen=True)
class EcOverlap:
    """EC's overlap: offset k and the current (T - k, 3) / previous (T - k, 3) poses at the same times."""

    offset: int
    current: np.ndarray
    previous: np.ndarray


@dataclass(frozen=True)
class Explanation:
    """What each v2.2 sub-metric looked at for one row (see the module docstring for when each is set)."""

    row: int
    dt: float = 0.1  # the states' step, seconds
    tlc: TlcGeometry | None = None
    lk: LkGeometry | None = None
    ddc: DdcGeometry | None = None
    intersections: tuple[BaseGeometry, ...] = ()
    ttc: TtcGeometry | None = None
    hc: HcSignals | None = None
    ec: EcOverlap | None = None

    @property
    def empty(self) -> bool:
        return not self.intersections and all(
            getattr(self, name) is None for name in ("tlc", "lk", "ddc", "ttc", "hc", "ec"))


def _step(values: np.ndarray | None, row: int) -> int:
    return -1 if values is None else int(values[row])


def tlc_geometry(scores: TrajectoryMetrics, row: int,
                 red_lights: tuple[tuple[tuple[str, BaseGeometry], ...], ...]) -> TlcGeometry | None:
    """The red connector the row's ego box first touches (TLC fires), else None."""
    step = _step(scores.tlc_step, row)
    if step < 0 or step >= len(red_lights):
        return None
    connector = str(scores.tlc_connector[row])
    polygon = next((p for cid, p in red_lights[step] if cid == connector), None)
    if polygon is None:
        return None
    corners = ego_corners(scores.states.poses[row])
    later = tuple(met for met in red_connectors_met(corners, red_lights) if met[1] != connector)
    return TlcGeometry(step, connector, polygon, corners[step], float(scores.tlc[row]), later)


def red_connectors_met(corners: np.ndarray, red_lights: tuple[tuple[tuple[str, BaseGeometry], ...], ...]
                       ) -> list[tuple[int, str, BaseGeometry]]:
    """(first step, id, polygon) of every red connector the ego box (T, 4, 2) touches while it is red, in step order
    (TLC's own test, `intersects`, at every step rather than up to the first hit)."""
    met: dict[str, tuple[int, str, BaseGeometry]] = {}
    for step in range(min(len(corners), len(red_lights))):
        box = None
        for connector, polygon in red_lights[step]:
            if connector in met:
                continue
            box = shapely.Polygon(corners[step]) if box is None else box
            if shapely.intersects(box, polygon):
                met[connector] = (step, connector, polygon)
    return list(met.values())


def lane_keeping_run(deviation: np.ndarray, in_intersection: np.ndarray, step: int, required: int,
                     limit_m: float = LANE_KEEPING_DEVIATION_LIMIT_M) -> np.ndarray:
    """The (k,) counted steps of the LK run that completed at `step`: walking back, the steps outside
    intersections, `required` of them (each > limit_m off); fewer when the data disagree."""
    run: list[int] = []
    for t in range(int(step), -1, -1):
        if in_intersection[t]:
            continue
        if not deviation[t] > limit_m or len(run) == required:
            break
        run.append(t)
    return np.array(run[::-1], dtype=np.int64)


def corridor(centerline: BaseGeometry, centres: np.ndarray, half_width_m: float = LANE_KEEPING_DEVIATION_LIMIT_M,
             margin_m: float = CORRIDOR_MARGIN_M) -> BaseGeometry:
    """The centerline buffered by half_width_m (flat ends), kept within margin_m of the centres' bounding box."""
    low, high = centres.min(axis=0) - margin_m, centres.max(axis=0) + margin_m
    band = shapely.buffer(centerline, half_width_m, cap_style="flat")
    return shapely.intersection(band, shapely.box(low[0], low[1], high[0], high[1]))


def lk_geometry(scores: TrajectoryMetrics, row: int, context: SceneContext) -> LkGeometry | None:
    """LK's corridor and the failing run of the row (LK fires), else None."""
    step = _step(scores.lk_step, row)
    if step < 0:
        return None
    centres = scores.states.centers()[row]
    line = context.centerline.line
    deviation = centerline_deviation(centres[None], line)[0]
    skip = in_intersections(centres, context.intersection_polygons)
    run = lane_keeping_run(deviation, skip, step, lane_keeping_steps_required(interval_s=scores.dt))
    return LkGeometry(corridor(line, centres), run, centres[run], step, float(scores.lk[row]))


def off_route_steps(oncoming: np.ndarray, in_intersection: np.ndarray) -> np.ndarray:
    """(T,) bool: the steps whose centre travel DDC sums (off every on-route lane, in no intersection; t >= 1)."""
    counted = np.asarray(oncoming, dtype=bool) & ~np.asarray(in_intersection, dtype=bool)
    counted[0] = False
    return counted


def ddc_geometry(scores: TrajectoryMetrics, row: int, context: SceneContext) -> DdcGeometry | None:
    """DDC's off-route segments and worst window of the row (DDC fires), else None."""
    step = _step(scores.ddc_step, row)
    if step < 0:
        return None
    centres = scores.states.centers()[row]
    counted = off_route_steps(scores.oncoming[row], in_intersections(centres, context.intersection_polygons))
    steps = np.flatnonzero(counted)
    segments = np.stack([centres[steps - 1], centres[steps]], axis=1) if len(steps) else np.zeros((0, 2, 2))
    start = max(0, step - int(DDC_HORIZON_S / scores.dt))
    inside = (steps >= start) & (steps <= step)
    lengths = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=-1) if len(steps) else np.zeros(0)
    return DdcGeometry(segments, steps, (start, step), segments[inside], float(lengths[inside].sum()),
                       float(scores.ddc[row]))


def exempting_intersections(scores: TrajectoryMetrics, row: int, context: SceneContext) -> tuple[BaseGeometry, ...]:
    """The intersection polygons the row's centre enters, when LK or DDC fires or a step they exempt would have
    counted for either (see the module docstring); () otherwise."""
    polygons = [p for p in context.intersection_polygons if p is not None and not p.is_empty]
    if not polygons:
        return ()
    centres = scores.states.centers()[row]
    inside = np.stack([in_intersections(centres, [p]) for p in polygons])  # (P, T)
    exempt = inside.any(axis=0)
    if not exempt.any():
        return ()
    deviation = centerline_deviation(centres[None], context.centerline.line)[0]
    would_count = exempt & ((deviation > LANE_KEEPING_DEVIATION_LIMIT_M) | np.asarray(scores.oncoming[row]))
    if not (_step(scores.lk_step, row) >= 0 or _step(scores.ddc_step, row) >= 0 or would_count.any()):
        return ()
    return tuple(p for p, hit in zip(polygons, inside.any(axis=1), strict=True) if hit)


def box_corners(box: np.ndarray) -> np.ndarray:
    """(4, 2) corners FL, RL, RR, FR of an [x, y, z, length, width, height, yaw] box (centre pose)."""
    x, y, length, width, yaw = float(box[0]), float(box[1]), float(box[3]), float(box[4]), float(box[6])
    local = np.array([[length / 2, width / 2], [-length / 2, width / 2], [-length / 2, -width / 2],
                      [length / 2, -width / 2]])
    c, s = np.cos(yaw), np.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def _agent_corners(observation: AgentObservation, time: int, track: int) -> np.ndarray | None:
    if time >= observation.num_times or not observation.valid[time, track]:
        return None
    return box_corners(observation.boxes[time, track])


def ttc_geometry(scores: TrajectoryMetrics, row: int, observation: AgentObservation,
                 future_steps: tuple[int, ...] = TTC_FUTURE_STEPS) -> TtcGeometry | None:
    """The ego and agent boxes of the row's first TTC failure (TTC fires), else None."""
    step = _step(scores.ttc_step, row)
    if step < 0:
        return None
    token = str(scores.ttc_track[row])
    track = observation.track_tokens.index(token) if token in observation.track_tokens else -1
    pose = scores.states.poses[row, step]
    ego = ego_corners(pose)
    agent = None if track < 0 else _agent_corners(observation, step, track)
    speed, shown = float(scores.states.speed[row, step]), float(scores.ttc[row])
    for future in future_steps:
        other = None if track < 0 else _agent_corners(observation, step + int(future), track)
        if other is None:
            continue
        shift = speed * float(future) * scores.dt * np.array([np.cos(pose[2]), np.sin(pose[2])])
        pushed = ego + shift
        if shapely.intersects(shapely.Polygon(pushed), shapely.Polygon(other)):
            return TtcGeometry(step, token, ego, agent, int(future), pushed, other, shown)
    return TtcGeometry(step, token, ego, agent, -1, None, None, shown)


def hc_signals(scores: TrajectoryMetrics, row: int, history: HistoryStates | None) -> HcSignals:
    """The six HC signals of the row over the logged history + its 41 states, as metrics.pdm checks them."""
    states, dt = scores.states, scores.dt
    yaw_rate, yaw_acceleration = bicycle_yaw_rates(states.velocity[row:row + 1, :, 0],
                                                   states.steering_angle[row:row + 1], dt)
    padded = padded_comfort_inputs(history, states.poses[row:row + 1, :, 2], states.acceleration[row:row + 1],
                                   yaw_rate, yaw_acceleration)
    signals = comfort_signals_v2(*padded, interval_s=dt)
    _, first = bound_checks(signals)
    past = 0 if history is None else len(history)
    times = (np.arange(padded[0].shape[1]) - past) * dt
    return HcSignals(times, {name: signals[name][0] for name in COMFORT_CHECK_NAMES}, dict(COMFORT_BOUNDS),
                     {name: int(first[0, k]) for k, name in enumerate(COMFORT_CHECK_NAMES)}, past)


def ec_overlap(current_poses: np.ndarray, previous_poses: np.ndarray, interval_s: float, dt: float = 0.1
               ) -> EcOverlap:
    """The overlap EC compares: current (T, 3) poses [:-k] against previous (T, 3) poses [k:] (both in the current
    ego frame), k = round(interval_s / dt)."""
    k = overlap_offset(interval_s, dt)
    current, previous = np.asarray(current_poses, dtype=np.float64), np.asarray(previous_poses, dtype=np.float64)
    return EcOverlap(k, current[:-k], previous[k:])


def previous_output_poses(previous: PreviousFrame, previous_pose: np.ndarray, state_mode: str) -> np.ndarray:
    """(41, 3) the previous frame's output as EC compares it (simulated from that frame's logged ego state, as
    metrics.previous_frame does), moved into the current ego frame; previous_pose: (3,) that frame's rear-axle
    pose in the current ego frame."""
    poses = np.asarray(previous.trajectories["output"], dtype=np.float64)[None]
    states = compute_states(poses, np.asarray(previous.ego_velocity, dtype=np.float64),
                            np.asarray(previous.ego_acceleration, dtype=np.float64), state_mode)
    return local_to_global(states.poses[0], np.asarray(previous_pose, dtype=np.float64))


def explain(context: SceneContext, scores: TrajectoryMetrics, row: int, previous_poses: np.ndarray | None = None,
            previous_interval_s: float | None = None) -> Explanation:
    """What each v2.2 sub-metric of `row` looked at (module docstring); an empty Explanation for v1.x scores.

    previous_poses: (41, 3) the previous frame's simulated plan in the current ego frame, with
    previous_interval_s (this frame's start minus the previous one's), for EC; None: no EC overlap.
    """
    if scores.tlc is None:
        return Explanation(row, scores.dt)
    hc = hc_signals(scores, row, context.history) if _step(scores.hc_step, row) >= 0 else None
    ec = None
    ec_value = float(scores.ec[row])
    if previous_poses is not None and previous_interval_s is not None and ec_value == 0.0:
        ec = ec_overlap(scores.states.poses[row], previous_poses, previous_interval_s, scores.dt)
    return Explanation(row, scores.dt, tlc=tlc_geometry(scores, row, context.red_lights),
                       lk=lk_geometry(scores, row, context), ddc=ddc_geometry(scores, row, context),
                       intersections=exempting_intersections(scores, row, context),
                       ttc=ttc_geometry(scores, row, context.observation), hc=hc, ec=ec)


__all__ = ["CORRIDOR_MARGIN_M", "DdcGeometry", "EcOverlap", "Explanation", "HcSignals", "LkGeometry",
           "TlcGeometry", "TtcGeometry", "box_corners", "corridor", "ddc_geometry", "ec_overlap",
           "exempting_intersections", "explain", "hc_signals", "lane_keeping_run", "lk_geometry", "off_route_steps",
           "previous_output_poses", "red_connectors_met", "tlc_geometry", "ttc_geometry"]
