"""Procedural scenes -> real OpenScene/NAVSIM logs and a nuPlan GPKG map, written through `data.writer`.

One dataset = one city map (a real NAVSIM location, layers stored in EPSG:4326 with `meta.projectedCoordSystem`)
holding several layouts placed at plausible UTM coordinates, and one log per scenario. Logs are 2 Hz, simulated at
10 Hz, and deterministic in the seed (tokens are hashes of seed, log and frame).

Scenarios cycle through: junction left / straight / right turns (the same junction approached with different
commands), a parked car blocking the ego lane and a slow truck ahead (lane changes to either side), left and right
curves (one with a nudge around a van sticking into the lane), and a two-to-one lane merge. Then the scenarios in
which the logged drive itself breaks a NAVSIM v2.2 rule (appended to the cycle, so the first ten logs are unchanged):
a red-light run (the light turns red when the ego can no longer stop comfortably, and it goes on: TLC), a slow
lane change (90 m of blend: LK), a wrong-way pass of a broken-down truck in the oncoming lane (DDC, LK) and hard
braking behind a leader that brakes hard twice (HC).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import shapely

from goalflow_core.data.types import CAMERA_NAMES, NAVSIM_INTERVAL_US
from goalflow_core.data.writer import (
    NUPLAN_MAP_VERSIONS,
    NUPLAN_PROJECTED_CRS,
    FrameRecord,
    LogWriter,
    deterministic_token,
    write_gpkg_map,
    write_maps_json,
)
from goalflow_core.geometry import EGO_FRONT_LENGTH, EGO_WIDTH, global_to_local
from goalflow_core.world import polyline as pl
from goalflow_core.world.expert import EGO_TOKEN, EgoRoute, ExpertDriver, driving_command, plan_route
from goalflow_core.world.layouts import Lane, Layout, build_layout
from goalflow_core.world.lidar import cast_lidar
from goalflow_core.world.map_export import map_layers, max_id
from goalflow_core.world.render import render_camera
from goalflow_core.world.rig import LidarConfig, camera_rig, image_size_for_width
from goalflow_core.world.scene import StaticScenery, frame_geometry
from goalflow_core.world.traffic import (
    VEHICLE_TYPES,
    Agent,
    SignalPlan,
    make_static,
    make_vehicle,
    obstacles_of,
    spawn_traffic,
    step_traffic,
)

SIM_DT = 0.1
STEPS_PER_FRAME = 5  # 10 Hz simulation, 2 Hz frames
WARMUP_S = 1.0
ANNOTATION_RANGE = 80.0
FOCUS_RADIUS = 150.0  # traffic spawns this close to the ego's start (farther agents never come into range)
DEFAULT_LOCATION = "us-nv-las-vegas-strip"
# Around the Las Vegas Strip in UTM 11N (EPSG:32611): 36.10 N, 115.17 W.
LOCATION_ANCHORS: dict[str, tuple[float, float]] = {
    "us-nv-las-vegas-strip": (664_200.0, 3_996_400.0),
    "us-pa-pittsburgh-hazelwood": (587_400.0, 4_474_600.0),
    "us-ma-boston": (330_000.0, 4_691_500.0),
    "sg-one-north": (364_500.0, 143_500.0),
}
LAYOUT_SPACING = 900.0

# (layout slot, scenario, turn) cycled over logs. Slots: cross, straight, curve_left, curve_right, tee, merge.
SCENARIO_CYCLE: tuple[tuple[str, str, str | None], ...] = (
    ("cross", "junction", "left"),
    ("straight", "blocked_lane", None),
    ("curve_left", "curve", None),
    ("tee", "junction", "right"),
    ("merge", "merge", None),
    ("cross", "junction", "straight"),
    ("straight", "slow_leader", None),
    ("curve_right", "nudge", None),
    ("cross", "junction", "right"),
    ("tee", "junction", "left"),
)
# (layout slot, scenario, turn) of the `rule_logs` appended after the cycled ones: the logged drive breaks a NAVSIM
# v2.2 rule. Appended, never cycled in, so a config without them writes exactly the logs it wrote before they existed.
RULE_SCENARIO_CYCLE: tuple[tuple[str, str, str | None], ...] = (
    ("cross", "red_light_run", "straight"),
    ("straight", "wrong_way", None),
    ("straight", "slow_lane_change", None),
    ("straight", "hard_brake", None),
    ("tee", "red_light_run", "left"),
)
# Scenarios whose logged ego drive breaks a NAVSIM v2.2 rule, and the rule (scored human, filter off).
RULE_SCENARIOS: dict[str, str] = {"red_light_run": "tlc", "slow_lane_change": "lk", "wrong_way": "ddc",
                                  "hard_brake": "hc"}
LAYOUT_SLOTS: tuple[str, ...] = ("cross", "straight", "curve_left", "curve_right", "tee", "merge")


@dataclass(frozen=True)
class LayoutSpec:
    """Everything `build_layout` needs to rebuild one layout identically (in any process)."""

    kind: str
    name: str
    origin: tuple[float, float]
    heading: float
    first_id: int
    seed: int
    turn_side: str = "left"

    def build(self) -> Layout:
        return build_layout(self.kind, self.name, np.array(self.origin), self.heading, self.first_id, self.seed,
                            self.turn_side)


@dataclass(frozen=True)
class LogSpec:
    """One log: which layout, which scenario, its name and seed."""

    index: int
    log_name: str
    layout: LayoutSpec
    scenario: str
    turn: str | None
    seed: int


@dataclass(frozen=True)
class GenerationConfig:
    """How much to generate.

    Attributes:
        split: the split folder (navsim_logs/<split>, sensor_blobs/<split>).
        n_logs: number of logs cycling SCENARIO_CYCLE. frames_per_log: 2 Hz frames per log.
        rule_logs: logs appended after them, cycling RULE_SCENARIO_CYCLE (drives that break a v2.2 rule) over the
            first layouts; 0: none (what every config wrote before they existed).
        image_width: camera width in pixels (16:9). seed: master seed. location: NAVSIM map location.
        lidar: the LiDAR. jpeg_quality: 0..100. workers: processes (0 = min(2, cpu count)).
    """

    split: str = "demo"
    n_logs: int = 10
    rule_logs: int = 0
    frames_per_log: int = 20
    image_width: int = 800
    seed: int = 0
    location: str = DEFAULT_LOCATION
    lidar: LidarConfig = field(default_factory=lambda: LidarConfig(beams=32, azimuth_steps=720))
    jpeg_quality: int = 85
    workers: int = 0


def _log_name(seed: int, index: int) -> str:
    """A nuPlan-style log name (date_vehicle_start_end), deterministic in (seed, index)."""
    rng = np.random.default_rng([seed, index, 7])
    month, day = int(rng.integers(5, 11)), int(rng.integers(1, 29))
    hh, mm, ss = int(rng.integers(10, 23)), int(rng.integers(0, 60)), int(rng.integers(0, 60))
    start = int(rng.integers(100, 2000))
    return f"2021.{month:02d}.{day:02d}.{hh:02d}.{mm:02d}.{ss:02d}_veh-{int(rng.integers(10, 60)):02d}_" \
           f"{start:05d}_{start + int(rng.integers(300, 600)):05d}"


def log_start_us(log_name: str) -> int:
    """Unix microseconds of the date/time in a nuPlan-style log name (2021.05.12.22.00.38_...), read as UTC."""
    from datetime import UTC, datetime

    stamp = datetime.strptime(log_name[:19], "%Y.%m.%d.%H.%M.%S").replace(tzinfo=UTC)
    return int(stamp.timestamp()) * 1_000_000


def plan_dataset(config: GenerationConfig) -> tuple[list[LayoutSpec], list[LogSpec]]:
    """The layouts (each built once, ids unique across the map) and the logs that drive through them."""
    anchor = np.array(LOCATION_ANCHORS.get(config.location, LOCATION_ANCHORS[DEFAULT_LOCATION]))
    layouts: list[LayoutSpec] = []
    slot_of: dict[tuple[int, str], LayoutSpec] = {}
    logs: list[LogSpec] = []
    next_id = 1000
    for i in range(config.n_logs + config.rule_logs):
        if i < config.n_logs:
            cycle, (slot, scenario, turn) = i // len(SCENARIO_CYCLE), SCENARIO_CYCLE[i % len(SCENARIO_CYCLE)]
        else:  # over the first cycle's layouts, built here if the cycled logs did not reach that slot
            cycle, (slot, scenario, turn) = 0, RULE_SCENARIO_CYCLE[(i - config.n_logs) % len(RULE_SCENARIO_CYCLE)]
        key = (cycle, slot)
        if key not in slot_of:
            k = len(layouts)
            rng = np.random.default_rng([config.seed, k, 11])
            kind = "curve" if slot.startswith("curve") else slot
            origin = anchor + LAYOUT_SPACING * np.array([k % 5, k // 5], dtype=np.float64)
            spec = LayoutSpec(kind, f"{slot}-{k}", (float(origin[0]), float(origin[1])),
                              float(rng.uniform(-np.pi, np.pi)), next_id, int(rng.integers(1 << 31)),
                              "right" if slot == "curve_right" else "left")
            next_id = max_layout_id(spec.build()) + 1000
            layouts.append(spec)
            slot_of[key] = spec
        logs.append(LogSpec(i, _log_name(config.seed, i), slot_of[key], scenario, turn,
                            int(np.random.default_rng([config.seed, i, 13]).integers(1 << 31))))
    return layouts, logs


def max_layout_id(layout: Layout) -> int:
    return max_id([layout])


# ---------------------------------------------------------------------------------------------- scenario setup
@dataclass
class ScenarioState:
    """A ready-to-run scenario: the ego driver, traffic, signals and the route."""

    driver: ExpertDriver
    agents: list[Agent]
    signals: SignalPlan
    route_roadblock_ids: list[int]
    hooks: list[Callable[[float, float], None]] = field(default_factory=list)  # (t, dt) after each traffic step


def _approach_lanes(layout: Layout, turn: str) -> list[int]:
    return sorted(lane.id for lane in layout.lanes.values() if not lane.is_connector
                  and any(layout.lanes[c].turn == turn for c in lane.successors))


def setup_scenario(layout: Layout, spec: LogSpec) -> ScenarioState:
    """Place the ego, its route, the blockage (if any) and the traffic for `spec` (deterministic in spec.seed)."""
    if spec.scenario in RULE_SCENARIOS:
        return setup_rule_scenario(layout, spec)
    rng = np.random.default_rng(spec.seed)
    token = lambda i: deterministic_token(f"{spec.seed}/{spec.log_name}/track/{i}")  # noqa: E731
    statics: list[Agent] = []
    keep_clear: list[tuple[np.ndarray, float]] = []
    lane_change, nudges, turn = None, (), spec.turn
    green_phase_start = None
    if spec.scenario == "junction":
        lanes = _approach_lanes(layout, turn or "straight")
        start = layout.lanes[lanes[int(rng.integers(len(lanes)))]]
        s0 = start.length - float(rng.uniform(26.0, 42.0))
        speed0 = float(rng.uniform(6.5, 9.5))
        green_phase_start = bool(rng.random() < 0.65)
    elif spec.scenario == "merge":
        lanes = sorted(lane.id for lane in layout.lanes.values() if not lane.is_connector and lane.successors)
        merging = [i for i in lanes if _ends_in_single_lane(layout, i)]
        start = layout.lanes[merging[int(rng.integers(len(merging)))]]
        s0 = start.length - float(rng.uniform(45.0, 65.0))
        speed0 = float(rng.uniform(9.0, 12.0))
    else:
        entries = [lane for lane in layout.entry_lanes() if lane.successors or lane.length > 300]
        if spec.scenario in ("curve", "nudge"):  # drive the bend in the layout's own direction (left or right)
            first_block = min(lane.roadblock_id for lane in entries)
            entries = [lane for lane in entries if lane.roadblock_id == first_block]
        if spec.scenario == "nudge":
            entries = [lane for lane in entries if lane.right_neighbor is None and lane.left_neighbor is not None]
        start = entries[int(rng.integers(len(entries)))]
        s0 = float(rng.uniform(85.0, 100.0)) if spec.scenario == "curve" else \
            float(rng.uniform(60.0, 70.0)) if spec.scenario == "nudge" else float(rng.uniform(15.0, 30.0))
        speed0 = float(rng.uniform(9.0, 12.0))
        if spec.scenario in ("blocked_lane", "slow_leader"):
            sides = [side for side, n in (("left", start.left_neighbor), ("right", start.right_neighbor)) if n]
            lane_change = sides[int(rng.integers(len(sides)))]
            s_block = s0 + (float(rng.uniform(70.0, 85.0)) if spec.scenario == "blocked_lane" else 35.0)
            lane_change_s = s0 + (float(rng.uniform(12.0, 24.0)) if spec.scenario == "blocked_lane" else 12.0)
            x, y, h = pl.interpolate_pose(start.centerline, start.cum, s_block)
            if spec.scenario == "blocked_lane":
                statics.append(make_static(token(900), "parked", np.array([x, y, h]), rng))
                for k, back in enumerate((4.0, 6.5)):
                    cx, cy, _ = pl.interpolate_pose(start.centerline, start.cum, s_block - back)
                    statics.append(make_static(token(901 + k), "cone", np.array([cx, cy, h]), rng))
            else:
                truck = make_vehicle(token(900), layout, [start.id, *start.successors[:1]], s_block, rng, "truck",
                                     speed_factor=0.4)
                truck.speed = truck.desired_speed = 5.0
                statics.append(truck)
            target = layout.lanes[start.left_neighbor if lane_change == "left" else start.right_neighbor]
            mid = pl.interpolate_pose(target.centerline, target.cum, lane_change_s + 25.0)[:2]
            keep_clear.append((mid, 35.0))
        if spec.scenario == "nudge":
            s_obs = s0 + float(rng.uniform(38.0, 45.0))
            van_width = 2.05
            van_offset = -(start.width / 2 - van_width / 2 - 0.1)  # 0.1 m inside the lane's right edge
            x, y, h = pl.interpolate_pose(pl.offset(start.centerline, van_offset), start.cum, s_obs)
            van = make_static(token(900), "parked", np.array([x, y, h]), rng)
            van.kind, van.size = "van", np.array([5.4, van_width, 2.2])
            statics.append(van)
            # Pass with the ego's right side 0.55 m clear of the van's left side.
            clearance = van_offset + van_width / 2 + EGO_WIDTH / 2 + 0.55
            nudges = ((s_obs - 5.0, s_obs + 5.0, clearance),)
            keep_clear.append((np.array([x, y]), 40.0))
    route = plan_route(layout, start.id, turn, lane_change, lane_change_s if lane_change else 30.0, nudges)
    driver = ExpertDriver(layout, route, s0, speed0)
    keep_clear.append((driver.pose()[:2], 18.0))
    agents = spawn_traffic(layout, rng, token, keep_clear, focus=(driver.pose()[:2], FOCUS_RADIUS))
    agents = [a for a in agents if all(np.hypot(*(a.pose[:2] - s.pose[:2])) > 8.0 for s in statics)]
    agents.extend(statics)
    signals = SignalPlan([])
    if layout.signal_phases:
        ego_connector = next(i for i in route.lane_ids if layout.lanes[i].is_connector)
        k = next(j for j, phase in enumerate(layout.signal_phases) if ego_connector in phase)
        plan = SignalPlan(layout.signal_phases)
        period = plan.green_s + plan.clearance_s
        # Start 1 s into the ego's green, or ~4 s before it (the ego stops, then goes).
        offset = k * period + (1.0 if green_phase_start else -float(rng.uniform(3.0, 5.0)))
        signals = SignalPlan(layout.signal_phases, offset_s=offset + WARMUP_S)
    return ScenarioState(driver, agents, signals, route.roadblock_ids)


# ---------------------------------------------------------------------------------------------- rule scenarios
# The logged drive breaks one NAVSIM v2.2 rule in the first scene of its log (4 history frames: the ego's future
# that is scored starts at t = 1.5 s); each is timed for it from the start (t = -WARMUP_S).
DILEMMA_DECEL = 5.5  # the light turns red once stopping would take more than this (m/s^2; the expert stops up to 4.5)
SLOW_LANE_CHANGE_LENGTH = 90.0  # metres of blend (the default lane change takes 38)
WRONG_WAY_RAMP = 30.0  # metres to swing over into the oncoming lane and back
HARD_BRAKE_TIMES = (1.0, 9.5)  # s, the leader's emergency stops (the first one makes the ego brake at ~6 m/s^2)
HARD_BRAKE_DECEL = 7.0
HARD_BRAKE_JERK = 15.0  # m/s^3, how fast the ego's braking builds up
HARD_BRAKE_TIME_GAP = 0.6  # s, the ego's (tailgating) headway


@dataclass
class HardBrakes:
    """Scripted emergency stops of one vehicle: from each of `times` it brakes at `decel` to a standstill and waits
    `hold_s`, overriding its IDM step (a hook of `simulate`, run after each traffic step); then it drives on at
    `resume_speed` (IDM's desired speed; None: unchanged)."""

    agent: Agent
    times: tuple[float, ...]
    decel: float
    hold_s: float = 0.5
    resume_speed: float | None = None
    _prev: tuple[float, float] | None = None
    _until: float | None = None

    def __call__(self, t: float, dt: float) -> None:
        a = self._prev
        if self._until is not None and t >= self._until:
            self._until = None
            if self.resume_speed is not None:
                self.agent.desired_speed = self.resume_speed
        if self._until is None and a is not None and any(abs(t - t0) < dt / 2 for t0 in self.times):
            self._until = t + a[1] / self.decel + self.hold_s
        if self._until is not None and a is not None:
            s, v = a
            new_speed = max(0.0, v - self.decel * dt)
            agent = self.agent
            agent.s, agent.speed, agent.accel = s + 0.5 * (v + new_speed) * dt, new_speed, (new_speed - v) / dt
            agent.update_pose()
        self._prev = (self.agent.s, self.agent.speed)


def _dilemma_time(layout: Layout, route: EgoRoute, s0: float, speed0: float) -> float:
    """When the free-driving ego (no traffic, no lights) gets too close to its first stop line to stop there at
    DILEMMA_DECEL: the moment its light turns red in a red-light run (inf if it never does)."""
    driver = ExpertDriver(layout, route, s0, speed0)
    s_stop = driver.stops[0][0]
    t = -WARMUP_S
    while t < 30.0:
        gap = s_stop - (driver.state.s + EGO_FRONT_LENGTH)
        if gap < 0.0:
            break
        if driver.state.speed ** 2 / (2.0 * max(gap, 0.1)) > DILEMMA_DECEL:
            return round(t, 6)
        driver.step([], SignalPlan([]), t, SIM_DT)
        t += SIM_DT
    return float("inf")


def _lane_containing(layout: Layout, xy: np.ndarray, exclude_roadblock: int) -> Lane | None:
    point = shapely.Point(float(xy[0]), float(xy[1]))
    for lane in sorted(layout.lanes.values(), key=lambda lane: lane.id):
        if not lane.is_connector and lane.roadblock_id != exclude_roadblock and lane.polygon.contains(point):
            return lane
    return None


def setup_rule_scenario(layout: Layout, spec: LogSpec) -> ScenarioState:
    """The RULE_SCENARIOS: ego, route, props and traffic, deterministic in spec.seed (see the module docstring)."""
    rng = np.random.default_rng(spec.seed)
    token = lambda i: deterministic_token(f"{spec.seed}/{spec.log_name}/track/{i}")  # noqa: E731
    statics: list[Agent] = []
    keep_clear: list[tuple[np.ndarray, float]] = []
    hooks: list[Callable[[float, float], None]] = []
    drop_lanes: set[int] = set()
    signals = SignalPlan([])
    emergency_jerk, time_gap = None, 1.5
    if spec.scenario == "red_light_run":
        turn = spec.turn or "straight"
        lanes = _approach_lanes(layout, turn)
        start = layout.lanes[lanes[int(rng.integers(len(lanes)))]]
        assert start.stop_line_s is not None
        if turn == "straight":
            speed0, back = float(rng.uniform(9.5, 11.0)), float(rng.uniform(36.0, 42.0))
        else:
            speed0, back = float(rng.uniform(8.0, 9.0)), float(rng.uniform(30.0, 34.0))
        s0 = start.stop_line_s - EGO_FRONT_LENGTH - back
        route = plan_route(layout, start.id, turn)
        t_red = _dilemma_time(layout, route, s0, speed0)
        ego_connector = next(i for i in route.lane_ids if layout.lanes[i].is_connector)
        k = next(j for j, phase in enumerate(layout.signal_phases) if ego_connector in phase)
        plan = SignalPlan(layout.signal_phases)
        # The ego's green ends (all-red clearance, then the next approach) at t_red.
        signals = SignalPlan(layout.signal_phases, offset_s=k * (plan.green_s + plan.clearance_s) + plan.green_s
                             - t_red)
        stop_xy = pl.interpolate_pose(start.centerline, start.cum, start.stop_line_s)[:2]
        keep_clear.append((stop_xy, 40.0))  # nobody queues ahead of the ego at the light
    else:
        entries = [lane for lane in layout.entry_lanes() if lane.length > 300]
        if spec.scenario == "wrong_way":
            entries = [lane for lane in entries if lane.left_neighbor is None]
        elif spec.scenario == "slow_lane_change":
            entries = [lane for lane in entries if lane.left_neighbor or lane.right_neighbor]
        start = entries[int(rng.integers(len(entries)))]
        s0 = float(rng.uniform(15.0, 30.0))
        speed0 = float(rng.uniform(9.0, 10.5))
        route = None
        if spec.scenario == "wrong_way":
            # A broken-down truck (and two cones) in the leftmost lane: the ego passes in the oncoming lane.
            s_block = s0 + float(rng.uniform(62.0, 68.0))
            x, y, h = pl.interpolate_pose(start.centerline, start.cum, s_block)
            truck = make_static(token(900), "parked", np.array([x, y, h]), rng)
            truck.kind, truck.size, truck.color = "truck", np.array(VEHICLE_TYPES["truck"]), (236, 236, 230)
            statics.append(truck)
            for j, back in enumerate((6.0, 8.5)):
                cx, cy, _ = pl.interpolate_pose(start.centerline, start.cum, s_block - back)
                statics.append(make_static(token(901 + j), "cone", np.array([cx, cy, h]), rng))
            left = np.array([x - start.width * np.sin(h), y + start.width * np.cos(h)])
            oncoming = _lane_containing(layout, left, start.roadblock_id)
            assert oncoming is not None, "the leftmost lane has no oncoming lane beside it"
            drop_lanes.add(oncoming.id)
            nudge = (s_block - 9.0, s_block + 8.0, start.width, WRONG_WAY_RAMP)
            route = plan_route(layout, start.id, None, nudges=(nudge,))
            keep_clear.append((np.array([x, y]), 70.0))
        elif spec.scenario == "slow_lane_change":
            sides = [side for side, n in (("left", start.left_neighbor), ("right", start.right_neighbor)) if n]
            side = sides[int(rng.integers(len(sides)))]
            truck = make_vehicle(token(900), layout, [start.id], s0 + 75.0, rng, "truck", speed_factor=0.4)
            truck.speed = truck.desired_speed = 5.0
            statics.append(truck)
            target = layout.lanes[start.left_neighbor if side == "left" else start.right_neighbor]
            route = plan_route(layout, start.id, None, side, s0 + 8.0, lane_change_length=SLOW_LANE_CHANGE_LENGTH)
            mid = pl.interpolate_pose(target.centerline, target.cum, s0 + 60.0)[:2]
            keep_clear.append((mid, 60.0))
        else:  # hard_brake
            gap0 = 3.0 + HARD_BRAKE_TIME_GAP * speed0  # about the tailgating ego's IDM gap at that speed
            leader = make_vehicle(token(900), layout, [start.id], s0 + EGO_FRONT_LENGTH + gap0 + 2.3, rng, "car")
            leader.speed = leader.desired_speed = speed0
            statics.append(leader)
            # It drives on slower, so the ego (free speed: the lane's limit) closes up to its headway again.
            hooks.append(HardBrakes(leader, HARD_BRAKE_TIMES, HARD_BRAKE_DECEL, resume_speed=0.6 * speed0))
            emergency_jerk, time_gap = HARD_BRAKE_JERK, HARD_BRAKE_TIME_GAP
            route = plan_route(layout, start.id, None)
            ahead = pl.interpolate_pose(start.centerline, start.cum, s0 + 70.0)[:2]
            keep_clear.append((ahead, 55.0))
    driver = ExpertDriver(layout, route, s0, speed0, emergency_jerk=emergency_jerk, time_gap=time_gap)
    keep_clear.append((driver.pose()[:2], 18.0))
    agents = spawn_traffic(layout, rng, token, keep_clear, focus=(driver.pose()[:2], FOCUS_RADIUS))
    agents = [a for a in agents if all(np.hypot(*(a.pose[:2] - s.pose[:2])) > 8.0 for s in statics)
              and not (a.path is not None and a.path.lane_spans[0][0] in drop_lanes)]
    agents.extend(statics)
    return ScenarioState(driver, agents, signals, route.roadblock_ids, hooks)


def _ends_in_single_lane(layout: Layout, lane_id: int) -> bool:
    lane = layout.lanes[lane_id]
    for c in lane.successors:
        exit_lane = layout.lanes[layout.lanes[c].exit_lane_id]
        if exit_lane.left_neighbor is None and exit_lane.right_neighbor is None:
            return lane.left_neighbor is not None or lane.right_neighbor is not None
    return False


# ---------------------------------------------------------------------------------------------- simulation
@dataclass
class FrameSnapshot:
    """The world at one recorded instant (global frame), before sensors are rendered."""

    t: float
    ego_pose: np.ndarray
    ego_speed: float
    ego_accel: float
    ego_curvature: float
    agents: list[Agent]
    traffic_lights: list[tuple[int, bool]]


def _copy_agents(agents: list[Agent]) -> list[Agent]:
    return [replace(a, pose=a.pose.copy()) for a in agents]


def simulate(state: ScenarioState, n_frames: int) -> list[FrameSnapshot]:
    """Run the scenario: WARMUP_S seconds unrecorded, then `n_frames` snapshots 0.5 s apart."""
    layout = state.driver.layout
    snapshots: list[FrameSnapshot] = []
    t = -WARMUP_S
    total_steps = int(round(WARMUP_S / SIM_DT)) + n_frames * STEPS_PER_FRAME
    for step in range(total_steps + 1):
        record_step = step - int(round(WARMUP_S / SIM_DT))
        if record_step >= 0 and record_step % STEPS_PER_FRAME == 0 and len(snapshots) < n_frames:
            d = state.driver
            snapshots.append(FrameSnapshot(round(t, 6), d.pose(), d.state.speed, d.state.accel, d.curvature(),
                                           _copy_agents(state.agents), state.signals.states(t)))
        if len(snapshots) >= n_frames:
            break
        state.driver.step(obstacles_of(state.agents), state.signals, t, SIM_DT)
        step_traffic(state.agents, state.driver.obstacle(), layout, state.signals, t, SIM_DT, step)
        for hook in state.hooks:
            hook(t, SIM_DT)
        t += SIM_DT
    return snapshots


def frame_annotations(snapshot: FrameSnapshot) -> tuple[np.ndarray, list[str], np.ndarray, list[str]]:
    """(boxes (N, 7) ego frame, names, velocities (N, 3) ego frame, track tokens) of agents within range."""
    pose = snapshot.ego_pose
    boxes, names, vels, tokens = [], [], [], []
    for agent in snapshot.agents:
        if not agent.active or agent.token == EGO_TOKEN:
            continue
        if np.hypot(*(agent.pose[:2] - pose[:2])) > ANNOTATION_RANGE:
            continue
        box = agent.box()
        local = global_to_local(np.array([box[0], box[1], box[6]]), pose)
        boxes.append([local[0], local[1], box[2], box[3], box[4], box[5], local[2]])
        v = agent.velocity()
        c, s = np.cos(pose[2]), np.sin(pose[2])
        vels.append([c * v[0] + s * v[1], -s * v[0] + c * v[1], 0.0])
        names.append(agent.name)
        tokens.append(agent.token)
    return (np.array(boxes, dtype=np.float64).reshape(-1, 7), names, np.array(vels, dtype=np.float64).reshape(-1, 3),
            tokens)


def render_frame(scenery: StaticScenery, snapshot: FrameSnapshot, width: int, lidar: LidarConfig,
                 rng: np.random.Generator) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The 8 camera images (RGB) and the LiDAR sweep (N, 6) of one snapshot."""
    geometry = frame_geometry(scenery, snapshot.agents, snapshot.ego_pose)
    w, h = image_size_for_width(width)
    rig = camera_rig(width)
    images = {name: render_camera(geometry, rig[name], w, h) for name in CAMERA_NAMES}
    return images, cast_lidar(geometry, lidar, rng)


def generate_log(data_root: Path, spec: LogSpec, config: GenerationConfig) -> Path:
    """Simulate, render and write one log (pickle + sensor blobs). Returns the pickle path."""
    layout = spec.layout.build()
    state = setup_scenario(layout, spec)
    snapshots = simulate(state, config.frames_per_log)
    scenery = StaticScenery.of(layout)
    rng = np.random.default_rng([spec.seed, 17])
    route_ids = [str(r) for r in state.route_roadblock_ids]
    scene_token = deterministic_token(f"{spec.seed}/{spec.log_name}/scene")
    scene_name = f"log-{spec.index:04d}-{layout.kind}-{spec.scenario}" + (f"-{spec.turn}" if spec.turn else "")
    with LogWriter(data_root, config.split, spec.log_name, camera_rig=camera_rig(config.image_width),
                   jpeg_quality=config.jpeg_quality) as writer:
        for i, snap in enumerate(snapshots):
            images, points = render_frame(scenery, snap, config.image_width, config.lidar, rng)
            boxes, names, vels, tokens = frame_annotations(snap)
            writer.add_frame(FrameRecord(
                token=deterministic_token(f"{config.seed}/{spec.log_name}/frame/{i}"),
                timestamp_us=log_start_us(spec.log_name) + i * NAVSIM_INTERVAL_US,
                ego_pose=snap.ego_pose,
                velocity_ego=np.array([snap.ego_speed, 0.0]),
                acceleration_ego=np.array([snap.ego_accel, snap.ego_speed ** 2 * snap.ego_curvature]),
                yaw_rate=snap.ego_speed * snap.ego_curvature,
                driving_command=driving_command(layout, snap.ego_pose, state.route_roadblock_ids),
                roadblock_ids=route_ids,
                traffic_lights=snap.traffic_lights,
                boxes_ego=boxes, names=names, velocities_ego=vels, track_tokens=tokens,
                images=images, lidar_points=points,
                scene_token=scene_token,
                scene_name=scene_name,
                map_location=config.location,
            ))
    return writer.pickle_path


def write_map(maps_root: Path, layouts: list[Layout], location: str) -> Path:
    """The city GPKG (every nuPlan layer, stored in EPSG:4326) and nuplan-maps-v1.0.json."""
    version = NUPLAN_MAP_VERSIONS[location]
    path = write_gpkg_map(maps_root, location, version, map_layers(layouts),
                          projected_crs=NUPLAN_PROJECTED_CRS[location], stored_srs=4326)
    write_maps_json(maps_root, {location: version})
    return path


WORLD_CONFIG_FILE = "world_generation.json"


def write_world_config(data_root: Path, config: GenerationConfig) -> Path:
    """`<data_root>/world_generation.json`: the config the logs were generated with, so that a what-if edit can
    simulate a log again and re-render an edited frame (`goalflow_core.edits.demo_world`)."""
    import json
    from dataclasses import asdict

    path = Path(data_root) / WORLD_CONFIG_FILE
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(json.dumps(asdict(config), indent=2))
    tmp.replace(path)
    return path


def _worker(args: tuple[Path, LogSpec, GenerationConfig]) -> str:
    data_root, spec, config = args
    return str(generate_log(data_root, spec, config))


def generate_dataset(data_root: Path, config: GenerationConfig,
                     progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Write the maps (<data_root>/maps) and `config.n_logs + config.rule_logs` logs into <data_root>. Returns the
    pickle paths.

    `progress(done, total)` is called after the map and after each log.
    """
    if config.location not in NUPLAN_MAP_VERSIONS:
        raise ValueError(f"unknown NAVSIM location {config.location!r}; use one of {sorted(NUPLAN_MAP_VERSIONS)}")
    data_root = Path(data_root)
    layout_specs, logs = plan_dataset(config)
    total = len(logs) + 1
    write_map(data_root / "maps", [s.build() for s in layout_specs], config.location)
    write_world_config(data_root, config)
    if progress:
        progress(1, total)
    workers = config.workers or min(2, os.cpu_count() or 1)
    jobs = [(data_root, spec, config) for spec in logs]
    paths: list[Path] = []
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            paths.append(Path(_worker(job)))
            if progress:
                progress(len(paths) + 1, total)
    else:
        ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
        with ctx.Pool(min(workers, len(jobs))) as pool:
            for path in pool.imap(_worker, jobs):
                paths.append(Path(path))
                if progress:
                    progress(len(paths) + 1, total)
    return paths
