"""Procedural road layouts: lane graph, map polygons and static scenery of one small driving world.

A `Layout` lives in the global map frame (UTM metres of its location, right-hand traffic). It holds what the nuPlan
GPKG stores (lanes, lane connectors, roadblocks, roadblock connectors, intersections, crosswalks, walkways, carparks,
stop lines, boundaries) and what only the sensors see (curbs, sidewalks, buildings, walls, railings, poles, trees,
lane markings). Ids are integers unique across every layer of one map (nuPlan fids, written as strings).

Kinds: "straight" (multi-lane arterial with a carpark), "curve" (left or right, radius 35-75 m), "cross" (4-way
junction, dedicated left-turn lanes on the main road), "tee" (T-junction), "merge" (two lanes narrowing to one).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import Polygon

from goalflow_core.world import polyline as pl

LANE_WIDTH = 3.5
# Paved shoulder between the outermost lane and the curb, inside the roadblock (nuPlan lane groups reach the road
# boundary). It is the room NAVSIM's LQR tracker needs: started with zero steering, it lags a logged drive through a
# turn and then overshoots it by up to ~1 m, which a lane-centred car (0.6 m clear of a bare lane edge) cannot absorb.
SHOULDER_WIDTH = 1.0
SIDEWALK_WIDTH = 3.5
CURB_HEIGHT = 0.18
STOP_LINE_DISTANCE = 6.0  # from the junction boundary, beyond the crosswalk
CROSSWALK_RANGE = (1.5, 4.5)  # along the arm, from the junction boundary
LAYOUT_KINDS: tuple[str, ...] = ("straight", "curve", "cross", "tee", "merge")

RGB = tuple[int, int, int]
COLOR_ASPHALT: RGB = (72, 72, 76)
COLOR_INTERSECTION: RGB = (78, 78, 82)
COLOR_GROUND: RGB = (190, 168, 128)
COLOR_SIDEWALK: RGB = (176, 172, 164)
COLOR_CURB: RGB = (206, 204, 198)
COLOR_WHITE: RGB = (236, 236, 232)
COLOR_YELLOW: RGB = (226, 186, 40)
COLOR_CARPARK: RGB = (96, 96, 100)
COLOR_WALL: RGB = (160, 150, 138)
COLOR_RAILING: RGB = (88, 92, 98)
COLOR_POLE: RGB = (120, 120, 126)
COLOR_TRUNK: RGB = (96, 72, 48)
COLOR_CROWN: RGB = (68, 118, 56)
BUILDING_COLOURS: tuple[RGB, ...] = (
    (205, 186, 156), (172, 162, 150), (150, 162, 178), (214, 204, 188), (186, 140, 110), (140, 146, 140),
)


@dataclass
class Lane:
    """A lane (`lanes_polygons`) or lane connector (`lane_connectors`) of the lane graph.

    Attributes:
        id: fid, unique in the map.
        roadblock_id: fid of its roadblock (lanes) or roadblock connector (connectors).
        centerline: (N, 2) float64 global metres, in driving direction (the `baseline_paths` geometry).
        width: metres.
        lane_index: 0 = leftmost lane of its roadblock.
        is_connector: True inside junctions.
        turn: "left" / "straight" / "right" for connectors, "" for lanes.
        entry_lane_id / exit_lane_id: the lanes a connector joins (None for lanes).
        successors / predecessors: ids of the next / previous lane-graph edges.
        left_neighbor / right_neighbor: same-direction lane of the same roadblock, or None.
        speed_limit_mps: metres per second.
        stop_line_s: arc length of the stop line on a lane that ends at a signalised junction, else None.
    """

    id: int
    roadblock_id: int
    centerline: np.ndarray
    width: float
    lane_index: int
    is_connector: bool = False
    turn: str = ""
    entry_lane_id: int | None = None
    exit_lane_id: int | None = None
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    left_neighbor: int | None = None
    right_neighbor: int | None = None
    speed_limit_mps: float = 13.4
    stop_line_s: float | None = None

    @cached_property
    def cum(self) -> np.ndarray:
        """(N,) arc length at each centerline vertex."""
        return pl.cumulative_length(self.centerline)

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    @cached_property
    def polygon(self) -> Polygon:
        """The lane area: the centerline band of +-width/2 (connectors: `gen_lane_connectors_scaled_width_polygons`)."""
        ring = pl.strip_polygon(self.centerline, self.width / 2, -self.width / 2)
        return shapely.make_valid(Polygon(ring)).buffer(0)


@dataclass
class Roadblock:
    """A lane group (`lane_groups_polygons`) or lane-group connector (`lane_group_connectors`).

    Attributes:
        id: fid. lane_ids: its lanes, left to right (connectors: in creation order).
        polygon: (K, 2) ring, global metres. is_connector: True for roadblock connectors.
        from_ids / to_ids: roadblocks before / after it. intersection_id: the junction a connector lies in.
    """

    id: int
    lane_ids: list[int]
    polygon: np.ndarray
    is_connector: bool = False
    from_ids: list[int] = field(default_factory=list)
    to_ids: list[int] = field(default_factory=list)
    intersection_id: int | None = None


@dataclass(frozen=True)
class Prism:
    """A convex vertical prism: footprint (K, 2) CCW ring in global metres, z from z_min to z_max (m above ground).

    `kind` is one of sidewalk, building, wall, railing, pole, trunk, crown, vehicle_body, vehicle_cabin, ...;
    `color` is RGB 0..255.
    """

    footprint: np.ndarray
    z_min: float
    z_max: float
    color: RGB
    kind: str


@dataclass(frozen=True)
class FlatPolygon:
    """A painted or paved ground polygon: ring (K, 2) global metres at height z, drawn in `layer` order."""

    ring: np.ndarray
    color: RGB
    layer: int  # 0 asphalt, 1 carpark / intersection, 2 markings
    z: float = 0.0


@dataclass
class Layout:
    """One procedural world. Every array is in the global map frame (metres).

    Attributes:
        name / kind: identifiers. origin: (2,) where the layout was placed. heading: its main road direction.
        lanes / roadblocks: the lane graph (see Lane, Roadblock).
        intersections / crosswalks / walkways / road_segments / generic_drivable: fid -> (K, 2) ring.
        carparks: fid -> ((K, 2) ring, heading). stop_lines: fid -> ((K, 2) ring, lane id).
        boundaries: fid -> (N, 2) polyline (road edges and lane dividers).
        signal_phases: lane-connector ids that are green together, one list per phase (empty: no signals).
        flats / prisms: what the sensors see (ground paint, raised scenery).
        ped_crossings: (N, 2) walking paths across crosswalks; sidewalk_paths: paths along sidewalks.
        parking_spots: (x, y, yaw) of parked cars in carparks.
        curbs: (N, 2) curb lines (the road-side edge of each sidewalk), sidewalk on their left.
    """

    name: str
    kind: str
    origin: np.ndarray
    heading: float
    lanes: dict[int, Lane] = field(default_factory=dict)
    roadblocks: dict[int, Roadblock] = field(default_factory=dict)
    intersections: dict[int, np.ndarray] = field(default_factory=dict)
    crosswalks: dict[int, np.ndarray] = field(default_factory=dict)
    walkways: dict[int, np.ndarray] = field(default_factory=dict)
    road_segments: dict[int, np.ndarray] = field(default_factory=dict)
    generic_drivable: dict[int, np.ndarray] = field(default_factory=dict)
    carparks: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)
    stop_lines: dict[int, tuple[np.ndarray, int]] = field(default_factory=dict)
    boundaries: dict[int, np.ndarray] = field(default_factory=dict)
    signal_phases: list[list[int]] = field(default_factory=list)
    flats: list[FlatPolygon] = field(default_factory=list)
    prisms: list[Prism] = field(default_factory=list)
    ped_crossings: list[np.ndarray] = field(default_factory=list)
    sidewalk_paths: list[np.ndarray] = field(default_factory=list)
    parking_spots: list[tuple[float, float, float]] = field(default_factory=list)
    curbs: list[np.ndarray] = field(default_factory=list)

    @cached_property
    def drivable_area(self) -> shapely.Geometry:
        """PDM's drivable area: union of roadblocks, intersections and carparks (navsim_format.md §4.3)."""
        polys = [Polygon(rb.polygon) for rb in self.roadblocks.values() if not rb.is_connector]
        polys += [Polygon(r) for r in self.intersections.values()]
        polys += [Polygon(r) for r, _ in self.carparks.values()]
        return shapely.union_all([shapely.make_valid(p).buffer(0.01) for p in polys])

    def lanes_of(self, roadblock_id: int) -> list[Lane]:
        return [self.lanes[i] for i in self.roadblocks[roadblock_id].lane_ids]

    def entry_lanes(self) -> list[Lane]:
        """Lanes without predecessors (where traffic enters the layout)."""
        return [lane for lane in self.lanes.values() if not lane.is_connector and not lane.predecessors]


@dataclass
class _Road:
    ref: np.ndarray
    fwd: list[int]
    bwd: list[int]
    fwd_rb: int | None
    bwd_rb: int | None
    left_edge: float
    right_edge: float


class _Builder:
    """Accumulates one layout; every `add_*` keeps the lane graph and map layers consistent."""

    def __init__(self, name: str, kind: str, origin: np.ndarray, heading: float, first_id: int,
                 rng: np.random.Generator) -> None:
        self.layout = Layout(name=name, kind=kind, origin=np.asarray(origin, dtype=np.float64), heading=heading)
        self.next_id = first_id
        self.rng = rng
        self.building_sides: list[tuple[np.ndarray, float, float, float]] = []  # (ref, edge, sign, s_margin)

    def new_id(self) -> int:
        self.next_id += 1
        return self.next_id - 1

    def to_global(self, local_xy: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.layout.heading), np.sin(self.layout.heading)
        local_xy = np.asarray(local_xy, dtype=np.float64)
        rot = np.array([[c, -s], [s, c]])
        return local_xy @ rot.T + self.layout.origin

    # ------------------------------------------------------------------ roads
    def add_road(self, ref: np.ndarray, n_fwd: int, n_bwd: int, speed: float, *, crosswalk_at_start: bool = False,
                 signal_at_start: bool = False, scenery: tuple[bool, bool] = (True, True),
                 railing: tuple[bool, bool] = (False, False), s_margin_start: float = 0.0) -> _Road:
        """A straight or curved two-way road along `ref` (global, resampled): n_fwd lanes right of it, n_bwd left."""
        lay, w = self.layout, LANE_WIDTH
        ref = pl.resample(ref, 2.0)
        road = _Road(ref, [], [], None, None, n_bwd * w + (SHOULDER_WIDTH if n_bwd else 0.0),
                     -n_fwd * w - (SHOULDER_WIDTH if n_fwd else 0.0))
        seg_id = self.new_id()
        lay.road_segments[seg_id] = pl.strip_polygon(ref, road.left_edge, road.right_edge)
        for direction, n in (("fwd", n_fwd), ("bwd", n_bwd)):
            if n == 0:
                continue
            rb_id = self.new_id()
            sign = -1.0 if direction == "fwd" else 1.0
            ids = []
            for i in range(n):
                centre = pl.offset(ref, sign * (i + 0.5) * w)
                if direction == "bwd":
                    centre = centre[::-1].copy()
                lane = Lane(self.new_id(), rb_id, centre, w, i, speed_limit_mps=speed)
                ids.append(lane.id)
                lay.lanes[lane.id] = lane
            for a, b in zip(ids[:-1], ids[1:], strict=True):
                lay.lanes[a].right_neighbor, lay.lanes[b].left_neighbor = b, a
            # The roadblock spans its lanes and the shoulder up to the curb.
            ring = pl.strip_polygon(ref, 0.0, road.right_edge) if direction == "fwd" else \
                pl.strip_polygon(ref, road.left_edge, 0.0)
            lay.roadblocks[rb_id] = Roadblock(rb_id, ids, ring)
            lay.flats.append(FlatPolygon(ring, COLOR_ASPHALT, 0))
            if direction == "fwd":
                road.fwd, road.fwd_rb = ids, rb_id
            else:
                road.bwd, road.bwd_rb = ids, rb_id
        if signal_at_start:
            for lane_id in road.bwd:
                lane = lay.lanes[lane_id]
                lane.stop_line_s = lane.length - STOP_LINE_DISTANCE
                ring = _slice_strip(lane.centerline, lane.cum, lane.stop_line_s - 0.5, lane.stop_line_s,
                                    w / 2 - 0.1, -w / 2 + 0.1)
                lay.stop_lines[self.new_id()] = (ring, lane_id)
                lay.flats.append(FlatPolygon(ring, COLOR_WHITE, 2, 0.01))
        self._road_markings(road, n_fwd, n_bwd, crosswalk_at_start)
        self._road_boundaries(road, n_fwd, n_bwd)
        self._road_sidewalks(road, crosswalk_at_start, scenery, railing, s_margin_start)
        return road

    def _road_markings(self, road: _Road, n_fwd: int, n_bwd: int, crosswalk_at_start: bool) -> None:
        ref, cum = road.ref, pl.cumulative_length(road.ref)
        total = float(cum[-1])
        s_start = CROSSWALK_RANGE[1] + 2.5 if crosswalk_at_start else 0.0
        flats = self.layout.flats

        def solid(offset_m: float, color: RGB, half: float = 0.075) -> None:
            flats.append(FlatPolygon(_slice_strip(ref, cum, s_start, total, offset_m + half, offset_m - half), color,
                                     2, 0.01))

        def dashed(offset_m: float) -> None:
            for s0 in np.arange(s_start + 1.0, total - 3.0, 12.0):
                flats.append(FlatPolygon(_slice_strip(ref, cum, s0, s0 + 3.0, offset_m + 0.075, offset_m - 0.075),
                                         COLOR_WHITE, 2, 0.01))

        if n_fwd and n_bwd:
            solid(0.18, COLOR_YELLOW, 0.06)
            solid(-0.18, COLOR_YELLOW, 0.06)
        for i in range(1, n_fwd):
            dashed(-i * LANE_WIDTH)
        for i in range(1, n_bwd):
            dashed(i * LANE_WIDTH)
        solid(-n_fwd * LANE_WIDTH - 0.15, COLOR_WHITE)  # edge lines just outside the outer lanes
        solid(n_bwd * LANE_WIDTH + 0.15, COLOR_WHITE)
        if crosswalk_at_start:
            lay = self.layout
            s0, s1 = CROSSWALK_RANGE
            lay.crosswalks[self.new_id()] = _slice_strip(ref, cum, s0, s1, road.left_edge, road.right_edge)
            for y in np.arange(road.right_edge + 0.4, road.left_edge - 0.4, 1.1):
                flats.append(FlatPolygon(_slice_strip(ref, cum, s0, s1, y + 0.55, y), COLOR_WHITE, 2, 0.01))
            sw = SIDEWALK_WIDTH / 2
            p_right = pl.interpolate_pose(pl.offset(ref, road.right_edge - sw), cum, 0.5 * (s0 + s1))[:2]
            p_left = pl.interpolate_pose(pl.offset(ref, road.left_edge + sw), cum, 0.5 * (s0 + s1))[:2]
            crossing = np.stack([p_right, p_left])
            lay.ped_crossings.append(pl.resample(crossing, 1.0))

    def _road_boundaries(self, road: _Road, n_fwd: int, n_bwd: int) -> None:
        for off in [road.right_edge, road.left_edge] + [-i * LANE_WIDTH for i in range(0, n_fwd)] + \
                [i * LANE_WIDTH for i in range(1, n_bwd)]:
            self.layout.boundaries[self.new_id()] = pl.offset(road.ref, off)

    def _road_sidewalks(self, road: _Road, crosswalk_at_start: bool, scenery: tuple[bool, bool],
                        railing: tuple[bool, bool], s_margin_start: float) -> None:
        lay, ref = self.layout, road.ref
        cum = pl.cumulative_length(ref)
        for side, (edge, sign) in enumerate(((road.right_edge, -1.0), (road.left_edge, 1.0))):
            inner, outer = edge, edge + sign * SIDEWALK_WIDTH
            lo, hi = (outer, inner) if sign < 0 else (inner, outer)
            lay.walkways[self.new_id()] = pl.strip_polygon(ref, hi, lo)
            sidewalk_centre = pl.offset(ref, edge + sign * SIDEWALK_WIDTH * 0.6)
            lay.sidewalk_paths.append(sidewalk_centre if side == 0 else sidewalk_centre[::-1].copy())
            lay.curbs.append(pl.offset(ref, inner) if sign > 0 else pl.offset(ref, inner)[::-1].copy())
            coarse = pl.resample(ref, 4.0)
            a, b = pl.offset(coarse, inner), pl.offset(coarse, outer)
            for i in range(len(coarse) - 1):
                quad = np.array([a[i], a[i + 1], b[i + 1], b[i]])
                lay.prisms.append(Prism(_ccw(quad), 0.0, CURB_HEIGHT, COLOR_SIDEWALK, "sidewalk"))
            side_has_scenery = scenery[side]
            # Railings or bollards along the curb: the road edge stands out above the 0.2 m LiDAR split.
            s_lo = CROSSWALK_RANGE[1] + 4.0 if crosswalk_at_start else 2.0
            if railing[side]:
                self._thin_wall(ref, cum, edge + sign * 0.35, s_lo, float(cum[-1]) - 2.0, 0.08, 1.0, COLOR_RAILING,
                                "railing", segment=3.0)
            else:
                for s in np.arange(s_lo, float(cum[-1]) - 2.0, 2.5):
                    x, y, _ = pl.interpolate_pose(pl.offset(ref, edge + sign * 0.4), cum, s)
                    lay.prisms.append(Prism(_square(np.array([x, y]), 0.2), 0.0, 0.9, COLOR_RAILING, "railing"))
            total = float(cum[-1])
            for s in np.arange(8.0 + s_margin_start, total - 4.0, 28.0):
                x, y, _ = pl.interpolate_pose(pl.offset(ref, edge + sign * 0.7), cum, s)
                lay.prisms.append(Prism(_square(np.array([x, y]), 0.22), 0.0, 7.5, COLOR_POLE, "pole"))
            if side_has_scenery and self.rng.random() < 0.7:
                for s in np.arange(15.0 + s_margin_start, total - 6.0, 14.0):
                    x, y, _ = pl.interpolate_pose(pl.offset(ref, edge + sign * 2.3), cum, s)
                    c = np.array([x, y])
                    lay.prisms.append(Prism(_square(c, 0.3), 0.0, 2.4, COLOR_TRUNK, "trunk"))
                    size = 2.2 + self.rng.random()
                    lay.prisms.append(Prism(_square(c, size), 2.4, 4.8 + self.rng.random(), COLOR_CROWN, "crown"))
            if side_has_scenery:
                self.building_sides.append((ref, edge + sign * SIDEWALK_WIDTH, sign, s_margin_start))

    def _thin_wall(self, ref: np.ndarray, cum: np.ndarray, off: float, s0: float, s1: float, thickness: float,
                   height: float, color: RGB, kind: str, segment: float = 4.0) -> None:
        if s1 <= s0:
            return
        for a in np.arange(s0, s1, segment):
            b = min(a + segment, s1)
            ring = _slice_strip(ref, cum, a, b, off + thickness / 2, off - thickness / 2)
            if len(ring) >= 4:
                self.layout.prisms.append(Prism(_ccw(_convex(ring)), 0.0, height, color, kind))

    # ------------------------------------------------------------------ junctions
    def add_junction(self, center_local: np.ndarray, arms: list[tuple[float, int, int, float]], arm_length: float,
                     speed: float, signalised: bool, crosswalks: bool) -> list[_Road]:
        """A junction: arms (angle, n_out, n_in, r) = outward direction (local rad), lane counts, start distance.

        Arm roads run outward from the junction boundary: their fwd lanes leave it, their bwd lanes enter it.
        """
        lay = self.layout
        center = self.to_global(center_local)
        roads: list[_Road] = []
        for angle, n_out, n_in, r in arms:
            ga = angle + lay.heading
            u = np.array([np.cos(ga), np.sin(ga)])
            ref = pl.straight(center + r * u, ga, arm_length)
            road = self.add_road(ref, n_out, n_in, speed, crosswalk_at_start=crosswalks,
                                 signal_at_start=signalised, railing=(bool(self.rng.random() < 0.5),
                                                                      bool(self.rng.random() < 0.5)),
                                 s_margin_start=4.0)
            roads.append(road)
        inter_id = self.new_id()
        phases: list[list[int]] = []
        connector_groups: dict[tuple[int, int], list[int]] = {}
        for road_in in roads:
            phase: list[int] = []
            n_in = len(road_in.bwd)
            for road_out in roads:
                if road_out is road_in or not road_out.fwd or not n_in:
                    continue
                h_in = pl.vertex_headings(lay.lanes[road_in.bwd[0]].centerline)[-1]
                h_out = pl.vertex_headings(lay.lanes[road_out.fwd[0]].centerline)[0]
                turn_angle = pl.heading_difference(h_in, h_out)
                if abs(turn_angle) > np.deg2rad(150):
                    continue
                turn = ("left" if turn_angle > np.deg2rad(40) else
                        "right" if turn_angle < -np.deg2rad(40) else "straight")
                for i_in, i_out in _lane_pairs(turn, n_in, len(road_out.fwd)):
                    entry, exit_ = lay.lanes[road_in.bwd[i_in]], lay.lanes[road_out.fwd[i_out]]
                    cid = self._connect(entry, exit_, turn, speed)
                    connector_groups.setdefault((road_in.bwd_rb, road_out.fwd_rb), []).append(cid)
                    phase.append(cid)
            if phase:
                phases.append(phase)
        for (rb_from, rb_to), lane_ids in connector_groups.items():
            rb_id = self.new_id()
            union = shapely.union_all([lay.lanes[i].polygon for i in lane_ids]).convex_hull
            ring = np.asarray(union.exterior.coords)[:-1]
            lay.roadblocks[rb_id] = Roadblock(rb_id, lane_ids, ring, True, [rb_from], [rb_to], inter_id)
            lay.roadblocks[rb_from].to_ids.append(rb_id)
            lay.roadblocks[rb_to].from_ids.append(rb_id)
            for lane_id in lane_ids:
                lay.lanes[lane_id].roadblock_id = rb_id
        # The junction boundary: each arm's right then left curb corner, arms in angular order.
        corners = []
        order = np.argsort([(a + 2 * np.pi) % (2 * np.pi) for a, *_ in arms])
        for k in order:
            road = roads[k]
            corners.append(pl.offset(road.ref[:2], road.right_edge)[0])
            corners.append(pl.offset(road.ref[:2], road.left_edge)[0])
        # Grown to the connectors' hull so that every turn stays inside the drivable area.
        connector_hull = shapely.union_all([lay.lanes[c].polygon for ids in connector_groups.values() for c in ids])
        grown = Polygon(np.array(corners)).buffer(0).union(connector_hull.convex_hull)
        inter_ring = _ccw(np.asarray(grown.convex_hull.exterior.coords)[:-1]) if connector_groups else \
            _ccw(np.array(corners))
        lay.intersections[inter_id] = inter_ring
        lay.flats.append(FlatPolygon(inter_ring, COLOR_INTERSECTION, 1))
        for j, k in enumerate(order):
            k_next = order[(j + 1) % len(order)]
            self._corner_sidewalk(roads[k], roads[k_next])
        if signalised:
            lay.signal_phases.extend(phases)
        return roads

    def _connect(self, entry: Lane, exit_: Lane, turn: str, speed: float) -> int:
        lay = self.layout
        h0 = pl.vertex_headings(entry.centerline)[-1]
        h1 = pl.vertex_headings(exit_.centerline)[0]
        chord = float(np.linalg.norm(exit_.centerline[0] - entry.centerline[-1]))
        centre = pl.hermite(entry.centerline[-1], h0, exit_.centerline[0], h1, n=max(int(chord / 0.5), 8),
                            tangent_scale=1.0 if turn == "straight" else 0.9)
        cid = self.new_id()
        limit = speed if turn == "straight" else min(speed, 8.0)
        lane = Lane(cid, -1, centre, LANE_WIDTH, 0, True, turn, entry.id, exit_.id, [exit_.id], [entry.id],
                    speed_limit_mps=limit)
        lay.lanes[cid] = lane
        entry.successors.append(cid)
        exit_.predecessors.append(cid)
        return cid

    def _corner_sidewalk(self, road_a: _Road, road_b: _Road) -> None:
        """Sidewalk between arm a's left side and arm b's right side (b follows a counter-clockwise)."""
        lay = self.layout
        a_curb = pl.offset(road_a.ref[:2], road_a.left_edge)[0]
        a_out = pl.offset(road_a.ref[:2], road_a.left_edge + SIDEWALK_WIDTH)[0]
        b_curb = pl.offset(road_b.ref[:2], road_b.right_edge)[0]
        b_out = pl.offset(road_b.ref[:2], road_b.right_edge - SIDEWALK_WIDTH)[0]
        ua = road_a.ref[1] - road_a.ref[0]
        ub = road_b.ref[1] - road_b.ref[0]
        cos_ab = float(np.dot(ua, ub) / (np.linalg.norm(ua) * np.linalg.norm(ub)))
        pts = [a_curb, a_out]
        if cos_ab > -0.85:  # not (anti)parallel arms: close the corner where the two outer lines meet
            x = _line_intersection(a_out, ua, b_out, ub)
            if x is not None:
                pts.append(x)
        pts += [b_out, b_curb]
        ring = np.array(pts)
        if Polygon(ring).area < 0.5:
            return
        hull = _ccw(_convex(ring))
        lay.curbs.append(np.array([b_curb, a_curb]))
        lay.walkways[self.new_id()] = hull
        lay.prisms.append(Prism(hull, 0.0, CURB_HEIGHT, COLOR_SIDEWALK, "sidewalk"))

    # ------------------------------------------------------------------ carpark and buildings
    def add_carpark(self, road: _Road, s0: float, length: float, depth: float, right_side: bool = True) -> None:
        lay = self.layout
        cum = pl.cumulative_length(road.ref)
        edge = road.right_edge - SIDEWALK_WIDTH if right_side else road.left_edge + SIDEWALK_WIDTH
        sign = -1.0 if right_side else 1.0
        ring = _slice_strip(road.ref, cum, s0, s0 + length, edge, edge + sign * depth)
        ring = _ccw(ring)
        heading = float(pl.interpolate_pose(road.ref, cum, s0)[2])
        lay.carparks[self.new_id()] = (ring, heading)
        lay.flats.append(FlatPolygon(ring, COLOR_CARPARK, 1))
        drive = _slice_strip(road.ref, cum, s0 + 2.0, s0 + 9.0, edge - sign * SIDEWALK_WIDTH, edge)
        lay.generic_drivable[self.new_id()] = _ccw(drive)
        for row_off in (3.0, depth - 3.0):
            for s in np.arange(s0 + 12.0, s0 + length - 2.0, 2.8):
                if self.rng.random() < 0.35:
                    continue
                x, y, h = pl.interpolate_pose(pl.offset(road.ref, edge + sign * row_off), cum, s)
                yaw = float(h + np.pi / 2 * (1 if self.rng.random() < 0.5 else -1))
                lay.parking_spots.append((float(x), float(y), yaw))
        for s in np.arange(s0 + 11.0, s0 + length, 2.8):
            lay.flats.append(FlatPolygon(_slice_strip(road.ref, cum, s, s + 0.12, edge + sign * 0.2,
                                                      edge + sign * 5.5), COLOR_WHITE, 2, 0.01))

    def place_buildings(self) -> None:
        """Buildings (or a wall) behind each sidewalk, dropped where they would touch roads, walkways or carparks."""
        lay = self.layout
        keep_out = [Polygon(r) for r in lay.intersections.values()] + [Polygon(r) for r in lay.walkways.values()]
        keep_out += [Polygon(rb.polygon) for rb in lay.roadblocks.values()]
        keep_out += [Polygon(r) for r, _ in lay.carparks.values()]
        keep_out += [Polygon(r) for r in lay.generic_drivable.values()]
        blocked = shapely.union_all([shapely.make_valid(p).buffer(0.4) for p in keep_out])
        shapely.prepare(blocked)
        for ref, edge, sign, margin in self.building_sides:
            cum = pl.cumulative_length(ref)
            total = float(cum[-1])
            curvy = np.abs(pl.curvature(ref)).max() > 1 / 200
            if self.rng.random() < 0.25:
                off = edge + sign * 0.9  # clear of the 0.4 m keep-out around the sidewalk
                self._thin_wall(ref, cum, off, margin + 2.0, total - 1.0, 0.3, 1.6 + self.rng.random(), COLOR_WALL,
                                "wall")
                continue
            s = margin + self.rng.uniform(0.0, 6.0)
            previous = Polygon()
            while s < total - 6.0:
                length = self.rng.uniform(9.0, 16.0 if curvy else 26.0)
                depth = self.rng.uniform(9.0, 18.0)
                setback = self.rng.uniform(0.6, 3.0)
                mid = min(s + length / 2, total)
                x, y, h = pl.interpolate_pose(pl.offset(ref, edge + sign * (setback + depth / 2)), cum, mid)
                ring = _rectangle(np.array([x, y]), float(h), length, depth)
                footprint = Polygon(ring)
                if not blocked.intersects(footprint) and not previous.intersects(footprint):
                    previous = footprint
                    color = BUILDING_COLOURS[int(self.rng.integers(len(BUILDING_COLOURS)))]
                    height = float(self.rng.choice([self.rng.uniform(4.0, 9.0), self.rng.uniform(10.0, 28.0)]))
                    lay.prisms.append(Prism(_ccw(ring), 0.0, height, color, "building"))
                s += length + self.rng.uniform(0.5, 7.0)
        lay.prisms = [p for p in lay.prisms if p.kind != "wall" or not blocked.intersects(Polygon(p.footprint))]
        # Scenery prisms must never stand on the carriageway.
        drivable = shapely.union_all([Polygon(rb.polygon).buffer(0.05) for rb in lay.roadblocks.values()]
                                     + [Polygon(r) for r in lay.intersections.values()])
        shapely.prepare(drivable)
        lay.prisms = [p for p in lay.prisms if p.kind == "sidewalk" or not drivable.intersects(Polygon(p.footprint))]

    def finish(self) -> Layout:
        self.place_buildings()
        return self.layout


# ---------------------------------------------------------------------------------------------- pure helpers
def _lane_pairs(turn: str, n_in: int, n_out: int) -> list[tuple[int, int]]:
    """Which incoming lane feeds which outgoing lane: left turns from the leftmost lane, right from the rightmost;
    with three or more lanes the leftmost is a dedicated left-turn lane."""
    if turn == "left":
        return [(0, 0)]
    if turn == "right":
        return [(n_in - 1, n_out - 1)]
    straight_lanes = list(range(n_in)) if n_in < 3 else list(range(1, n_in))
    shift = max(n_out - len(straight_lanes), 0)  # through lanes line up with the outgoing lanes on the right
    return [(lane, min(rank + shift, n_out - 1)) for rank, lane in enumerate(straight_lanes)]


def _slice_strip(ref: np.ndarray, cum: np.ndarray, s0: float, s1: float, left: float, right: float) -> np.ndarray:
    """Ring of the band [right, left] of `ref` between arc lengths s0 and s1."""
    s0, s1 = max(s0, 0.0), min(s1, float(cum[-1]))
    inner = cum[(cum > s0) & (cum < s1)]
    s = np.concatenate([[s0], inner, [s1]])
    poses = pl.interpolate_pose(ref, cum, s)
    pts = poses[:, :2]
    normals = np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], axis=1)
    if len(pts) > 2:
        normals[1:-1] = pl.left_normals(pts)[1:-1]
    return np.concatenate([pts + right * normals, (pts + left * normals)[::-1]], axis=0)


def _ccw(ring: np.ndarray) -> np.ndarray:
    """The ring oriented counter-clockwise (positive shoelace area)."""
    ring = np.asarray(ring, dtype=np.float64)
    x, y = ring[:, 0], ring[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return ring if area >= 0 else ring[::-1].copy()


def _convex(ring: np.ndarray) -> np.ndarray:
    hull = Polygon(ring).convex_hull
    if hull.geom_type != "Polygon":
        return ring
    return np.asarray(hull.exterior.coords)[:-1]


def _square(center: np.ndarray, size: float) -> np.ndarray:
    h = size / 2
    return center + np.array([[-h, -h], [h, -h], [h, h], [-h, h]])


def _rectangle(center: np.ndarray, heading: float, length: float, width: float) -> np.ndarray:
    """CCW corners of a rectangle `length` along `heading` and `width` across."""
    c, s = np.cos(heading), np.sin(heading)
    local = np.array([[-length / 2, -width / 2], [length / 2, -width / 2], [length / 2, width / 2],
                      [-length / 2, width / 2]])
    return center + local @ np.array([[c, s], [-s, c]])


def _line_intersection(p: np.ndarray, u: np.ndarray, q: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """Intersection of the lines p + t u and q + k v, or None when parallel."""
    den = u[0] * v[1] - u[1] * v[0]
    if abs(den) < 1e-9:
        return None
    t = ((q[0] - p[0]) * v[1] - (q[1] - p[1]) * v[0]) / den
    return p + t * u


# ---------------------------------------------------------------------------------------------- layouts
def build_layout(kind: str, name: str, origin: np.ndarray, heading: float, first_id: int, seed: int,
                 turn_side: str = "left") -> Layout:
    """Build one layout of `kind` (LAYOUT_KINDS) placed at `origin` (global (x, y)) with main direction `heading`.

    `first_id` is the first fid to use; ids go up from it (the caller keeps them unique across layouts).
    `turn_side` picks the bend direction of a "curve". Deterministic in `seed`.
    """
    if kind not in LAYOUT_KINDS:
        raise ValueError(f"unknown layout kind {kind!r}; expected one of {LAYOUT_KINDS}")
    rng = np.random.default_rng(seed)
    b = _Builder(name, kind, origin, heading, first_id, rng)
    speed = 13.4
    if kind == "straight":
        ref = b.to_global(pl.straight(np.array([-60.0, 0.0]), 0.0, 420.0))
        road = b.add_road(ref, 3, 2, speed, railing=(False, bool(rng.random() < 0.6)))
        b.add_carpark(road, 170.0 + rng.uniform(0, 40), 52.0, 24.0)
    elif kind == "curve":
        radius = float(rng.uniform(35.0, 75.0))
        angle = float(np.deg2rad(rng.uniform(70.0, 100.0))) * (1 if turn_side == "left" else -1)
        p0 = np.array([-60.0, 0.0])
        first = pl.straight(p0, 0.0, 130.0)
        bend = pl.arc(first[-1], 0.0, radius, angle)
        last = pl.straight(bend[-1], angle, 150.0)
        ref = b.to_global(pl.concat(first, bend, last))
        b.add_road(ref, 2, 2, speed, railing=(bool(rng.random() < 0.5), bool(rng.random() < 0.5)))
    elif kind == "cross":
        skew = float(np.deg2rad(rng.uniform(-8.0, 8.0)))
        arms = [(0.0, 3, 3, 17.0), (np.pi / 2 + skew, 2, 2, 19.5), (np.pi, 3, 3, 17.0),
                (-np.pi / 2 + skew, 2, 2, 19.5)]
        roads = b.add_junction(np.zeros(2), arms, 120.0, 11.2, signalised=True, crosswalks=True)
        b.add_carpark(roads[0], 38.0 + rng.uniform(0, 20), 40.0, 20.0)
    elif kind == "tee":
        arms = [(0.0, 2, 2, 16.5), (np.pi / 2, 2, 2, 16.0), (np.pi, 2, 2, 16.5)]
        roads = b.add_junction(np.zeros(2), arms, 120.0, 11.2, signalised=True, crosswalks=True)
        b.add_carpark(roads[2], 40.0 + rng.uniform(0, 20), 36.0, 20.0, right_side=False)
    else:  # merge
        arms = [(0.0, 1, 2, 22.0), (np.pi, 2, 2, 22.0)]
        b.add_junction(np.zeros(2), arms, 170.0, speed, signalised=False, crosswalks=False)
    return b.finish()
