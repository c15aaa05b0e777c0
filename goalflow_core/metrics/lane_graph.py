"""PDM-Closed's route and centerline over a MapPatch: route correction, starting lane, Dijkstra. Pure, no I/O.

Written from NAVSIM v1.1's definitions (pdm_planner/utils/route_utils.py, graph_search/{bfs_roadblock,dijkstra}.py,
abstract_pdm_planner.py, utils/pdm_path.py); nuPlan's map semantics come from the MapPatch (ego frame):
- a roadblock's interior lanes are the lanes whose `roadblock_id` is it (sorted by fid, numeric first, as the GPKG
  rows are); a lane's outgoing edges are the connectors whose `incoming_lane_id` is the lane, a connector's
  outgoing edge is its `outgoing_lane_id`; roadblock edges come from `MapPatch.roadblock_edges`;
- a lane's discrete path is its baseline's vertices, each with the heading towards the next vertex (the last
  repeats the one before), as nuplan-devkit's `extract_discrete_polyline`.

Everything is in the current ego frame: the ego rear axle is the origin with heading 0.
Known limit: the graph is the patch's. NAVSIM searches the whole city map, so a route piece or a BFS detour that
leaves the patch is not found here (the patch radius bounds the centerline too).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point
from shapely.geometry.base import BaseGeometry
from shapely.ops import substring as shapely_substring

from goalflow_core.data.map_types import LaneElement, MapPatch
from goalflow_core.geometry import wrap_angle

# NAVSIM's constants (route_utils.get_current_roadblock_candidates / route_roadblock_correction /
# remove_route_loops, abstract_pdm_planner._get_discrete_centerline, pdm_path.PDMPath.interpolate).
ROADBLOCK_CANDIDATE_RADIUS_M = 1.0
HEADING_ERROR_THRESHOLD_RAD = np.pi / 4
DISPLACEMENT_ERROR_THRESHOLD_M = 3.0
SEARCH_DEPTH_BACKWARD = 15
SEARCH_DEPTH_FORWARD = 30
DIJKSTRA_SEARCH_DEPTH = 30
ROUTE_LOOP_MIN_OVERLAP_M2 = 1.0
PATH_MIN_DISTANCE_M = 1e-5


def fid_key(fid: str) -> tuple[int, float, str]:
    """Sort key of GPKG fids: numeric ids in numeric order first, then the rest by text."""
    try:
        return (0, float(fid), "")
    except ValueError:
        return (1, 0.0, fid)


# --------------------------------------------------------------------------------------------- discrete paths
def discrete_path_of(line: LineString) -> np.ndarray:
    """(N, 3) x, y, heading of a baseline's vertices; heading towards the next vertex, the last one repeated."""
    coords = np.asarray(line.coords, dtype=np.float64)[:, :2]
    if len(coords) < 2:
        return np.zeros((0, 3))
    d = np.diff(coords, axis=0)
    headings = np.arctan2(d[:, 1], d[:, 0])
    return np.column_stack([coords, np.append(headings, headings[-1])])


@dataclass(frozen=True)
class DiscretePath:
    """A PDMPath: discrete poses, interpolated by arc length.

    Attributes:
        states: (N, 3) float64 x, y, heading of the vertices as given (heading wrapped; joints between lanes
            appear twice, as NAVSIM concatenates the lanes' discrete paths).
        progress: (N,) float64 cumulative arc length of the vertices (0 first; repeated at duplicate joints).
        headings_unwrapped: (N,) float64 the headings unwrapped along the path (what is interpolated).
        line: the vertices as a LineString (projection, corridor).
    """

    states: np.ndarray
    progress: np.ndarray
    headings_unwrapped: np.ndarray
    line: LineString

    @staticmethod
    def from_states(states: np.ndarray) -> DiscretePath:
        states = np.asarray(states, dtype=np.float64).reshape(-1, 3)
        steps = np.hypot(*np.diff(states[:, :2], axis=0).T) if len(states) > 1 else np.zeros(0)
        progress = np.concatenate([[0.0], np.cumsum(steps)])
        return DiscretePath(states, progress, np.unwrap(states[:, 2]), LineString(states[:, :2]))

    @property
    def length(self) -> float:
        return float(self.progress[-1])

    def interpolate(self, distances: np.ndarray | Sequence[float]) -> np.ndarray:
        """(..., 3) poses at arc lengths clipped to [1e-5, length]: x, y and the unwrapped heading interpolated
        linearly, the heading then wrapped (PDMPath.interpolate)."""
        d = np.clip(np.asarray(distances, dtype=np.float64), PATH_MIN_DISTANCE_M, self.length)
        out = np.stack([np.interp(d, self.progress, self.states[:, 0]),
                        np.interp(d, self.progress, self.states[:, 1]),
                        np.interp(d, self.progress, self.headings_unwrapped)], axis=-1)
        out[..., 2] = np.arctan2(np.sin(out[..., 2]), np.cos(out[..., 2]))
        return out

    def project(self, points_xy: np.ndarray) -> np.ndarray:
        """(M,) arc length of the nearest point on the line to each of points_xy (M, 2)."""
        pts = shapely.points(np.asarray(points_xy, dtype=np.float64).reshape(-1, 2))
        return np.asarray(shapely.line_locate_point(self.line, pts), dtype=np.float64)

    def substring(self, start: float, end: float) -> LineString:
        """The vertices whose progress lies in [start, end] (if two or more), else shapely's exact substring
        (PDMPath.substring's fast path and fallback)."""
        start = float(np.clip(start, 0.0, self.length))
        end = float(np.clip(end, 0.0, self.length))
        inside = (start <= self.progress) & (self.progress <= end)
        if inside.sum() > 1:
            return LineString(self.states[inside, :2])
        return shapely_substring(self.line, start, end)

    def parallel(self, offset: float) -> DiscretePath:
        """The path moved `offset` metres to the left of each vertex's heading (parallel_discrete_path)."""
        h = self.states[:, 2] + np.pi / 2
        moved = self.states.copy()
        moved[:, 0] += np.cos(h) * offset
        moved[:, 1] += np.sin(h) * offset
        return DiscretePath.from_states(moved)


# --------------------------------------------------------------------------------------------- the lane graph
@dataclass(frozen=True)
class LaneGraph:
    """Lookup tables over a MapPatch's lanes and roadblocks (build once with `lane_graph_of`).

    Attributes:
        lanes: lane / connector id -> LaneElement.
        interior: roadblock (or roadblock connector) id -> its lanes, sorted by fid.
        lane_successors: lane / connector id -> outgoing lane-graph edges (ids), sorted by fid.
        roadblock_edges: roadblock or connector id -> (incoming ids, outgoing ids) (MapPatch.roadblock_edges).
        roadblock_polygons: roadblock and roadblock-connector id -> polygon.
        connector_ids: ids of the roadblock connectors.
    """

    lanes: dict[str, LaneElement]
    interior: dict[str, tuple[LaneElement, ...]]
    lane_successors: dict[str, tuple[str, ...]]
    roadblock_edges: dict[str, tuple[tuple[str, ...], tuple[str, ...]]]
    roadblock_polygons: dict[str, BaseGeometry]
    connector_ids: frozenset[str]


def lane_graph_of(map_patch: MapPatch) -> LaneGraph:
    """Index a patch's lanes (interior lanes per roadblock, successors) and roadblocks."""
    lanes = sorted(map_patch.lanes, key=lambda lane: fid_key(lane.id))
    by_id = {lane.id: lane for lane in lanes}
    interior: dict[str, list[LaneElement]] = {}
    for lane in lanes:
        interior.setdefault(lane.roadblock_id, []).append(lane)
    successors = {lane_id: tuple(sorted(ids, key=fid_key)) for lane_id, ids in map_patch.lane_successors().items()}
    polygons: dict[str, BaseGeometry] = {**map_patch.roadblocks, **map_patch.roadblock_connectors}
    return LaneGraph(by_id, {k: tuple(v) for k, v in interior.items()}, successors,
                     dict(map_patch.roadblock_edges), polygons, frozenset(map_patch.roadblock_connectors))


def _nearest_vertex(path: np.ndarray, xy: np.ndarray) -> tuple[float, float]:
    """(displacement, heading) of the discrete-path vertex nearest to xy."""
    dist = np.hypot(path[:, 0] - xy[0], path[:, 1] - xy[1])
    i = int(np.argmin(dist))
    return float(dist[i]), float(path[i, 2])


# --------------------------------------------------------------------------------------------- route correction
def roadblock_candidates(graph: LaneGraph, route_ids: Sequence[str], ego_pose: np.ndarray | None = None,
                         radius: float = ROADBLOCK_CANDIDATE_RADIUS_M,
                         heading_threshold: float = HEADING_ERROR_THRESHOLD_RAD,
                         displacement_threshold: float = DISPLACEMENT_ERROR_THRESHOLD_M) -> tuple[str, list[str]]:
    """The roadblock the ego is in, and the candidates (route_utils.get_current_roadblock_candidates).

    Candidates are the roadblocks, then roadblock connectors, meeting the box ego ± `radius` (else the nearest of
    each kind). A candidate qualifies per interior lane whose nearest baseline vertex is within the heading and
    displacement thresholds (listed once per such lane, as NAVSIM appends it per lane); qualifying on-route ones
    win, then other qualifying ones, each by least displacement; else the candidate with the nearest vertex.
    """
    ego_pose = np.zeros(3) if ego_pose is None else np.asarray(ego_pose, dtype=np.float64)
    xy = ego_pose[:2]
    heading = float(ego_pose[2])
    box = shapely.box(xy[0] - radius, xy[1] - radius, xy[0] + radius, xy[1] + radius)
    kinds = [[i for i in graph.roadblock_polygons if i not in graph.connector_ids],
             [i for i in graph.roadblock_polygons if i in graph.connector_ids]]
    candidates = [i for ids in kinds for i in ids if graph.roadblock_polygons[i].intersects(box)]
    if not candidates:
        point = Point(*xy)
        for ids in kinds:
            if ids:
                candidates.append(min(ids, key=lambda i: graph.roadblock_polygons[i].distance(point)))
    if not candidates:
        raise ValueError("no roadblock or roadblock connector in the map patch")
    route = set(route_ids)
    on_route: list[tuple[str, float]] = []
    others: list[tuple[str, float]] = []
    nearest: list[float] = []
    for rid in candidates:
        best = np.inf
        for lane in graph.interior.get(rid, ()):
            path = discrete_path_of(lane.baseline)
            if not len(path):
                continue
            displacement, lane_heading = _nearest_vertex(path, xy)
            best = min(best, displacement)
            if (abs(float(wrap_angle(lane_heading - heading))) < heading_threshold
                    and displacement < displacement_threshold):
                (on_route if rid in route else others).append((rid, displacement))
        nearest.append(best)
    for found in (on_route, others):
        if found:
            return min(found, key=lambda item: item[1])[0], [rid for rid, _ in found]
    return candidates[int(np.argmin(nearest))], candidates


def bfs_roadblocks(edges: dict[str, tuple[tuple[str, ...], tuple[str, ...]]], start: str,
                   targets: Iterable[str], max_depth: int, forward: bool = True) -> tuple[list[str], bool]:
    """NAVSIM's BreadthFirstSearchRoadBlock: the roadblock path from `start` to the first target met.

    The reference expands every walk (no visited set) and keeps one parent per (id, depth), the last written; the
    first target popped at the smallest depth (1 = the start itself, up to `max_depth`) wins. Walks that reach the
    same id at the same depth are merged here, keeping both orders that decide the result (first occurrence for
    the goal test, last occurrence for the parent), so the answer is the reference's without its exponential
    queue. The path runs start -> target for a forward search and target -> start for a backward one (the
    reference reverses only forward paths), i.e. in driving order either way. Not found: ([], False).
    """
    side = 1 if forward else 0
    wanted = set(targets)
    first = [start]  # distinct ids of this depth in order of first occurrence
    last = [start]  # ... in order of last occurrence
    parents: list[dict[str, str]] = [{}]
    for depth in range(1, max_depth + 1):
        if not first:
            break
        hit = next((node for node in first if node in wanted), None)
        if hit is not None:
            path = [hit]
            for level in range(depth - 1, 0, -1):
                path.append(parents[level][path[-1]])
            if forward:
                path.reverse()
            return path, True
        next_first: list[str] = []
        seen: set[str] = set()
        for node in first:
            for nxt in edges.get(node, ((), ()))[side]:
                if nxt not in seen:
                    seen.add(nxt)
                    next_first.append(nxt)
        next_last_reversed: list[str] = []
        parent: dict[str, str] = {}
        for node in reversed(last):
            for nxt in reversed(edges.get(node, ((), ()))[side]):
                if nxt not in parent:
                    parent[nxt] = node
                    next_last_reversed.append(nxt)
        parents.append(parent)
        first, last = next_first, next_last_reversed[::-1]
    return [], False


def remove_route_loops(graph: LaneGraph, route_ids: list[str],
                       min_overlap_m2: float = ROUTE_LOOP_MIN_OVERLAP_M2) -> list[str]:
    """Cut the route at the first roadblock connector overlapping an earlier one by more than 1 m^2 (Fix 3)."""
    seen: list[BaseGeometry] = []
    for idx, rid in enumerate(route_ids):
        if rid not in graph.connector_ids:
            continue
        polygon = graph.roadblock_polygons[rid]
        if seen and any(polygon.intersection(other).area > min_overlap_m2 for other in seen):
            return route_ids[:idx]
        seen.append(polygon)
    return route_ids


def correct_route(graph: LaneGraph, route_ids: Sequence[str], ego_pose: np.ndarray | None = None,
                  search_depth_backward: int = SEARCH_DEPTH_BACKWARD,
                  search_depth_forward: int = SEARCH_DEPTH_FORWARD) -> list[str]:
    """route_utils.route_roadblock_correction on the patch's graph.

    Fix 1 (the ego starts off the route): a backward BFS from the first route roadblock to any starting
    candidate prepends the path found; failing that, a forward BFS from the starting roadblock to one of the
    first three route roadblocks replaces the route up to the one reached. Fix 2: between consecutive route
    roadblocks that are not linked, a forward BFS inserts the roadblocks in between (paths of >= 3). Fix 3: cut
    loops (`remove_route_loops`). An empty route is taken as [starting roadblock] (NAVSIM has no such case).
    """
    route = list(dict.fromkeys(str(r) for r in route_ids))
    start, start_candidates = roadblock_candidates(graph, route, ego_pose)
    if not route:
        route = [start]
    if start not in route:
        path, found = bfs_roadblocks(graph.roadblock_edges, route[0], start_candidates, search_depth_backward,
                                     forward=False)
        if found:
            route = path[:-1] + route
        else:
            path, found = bfs_roadblocks(graph.roadblock_edges, start, route[:3], search_depth_forward)
            if found:
                route = path + route[route.index(path[-1]) + 1:]
    inserts: dict[int, list[str]] = {}
    for i in range(len(route) - 1):
        incoming = graph.roadblock_edges.get(route[i + 1], ((), ()))[0]
        if route[i] in incoming:
            continue
        path, found = bfs_roadblocks(graph.roadblock_edges, route[i], [route[i + 1]], search_depth_forward)
        if found and len(path) >= 3:
            inserts[i] = path[1:-1]
    corrected: list[str] = []
    for i, rid in enumerate(route):
        corrected.append(rid)
        corrected.extend(inserts.get(i, ()))
    return remove_route_loops(graph, corrected)


# --------------------------------------------------------------------------------------------- lanes and centerline
def route_lanes(graph: LaneGraph, route_ids: Sequence[str]) -> list[LaneElement]:
    """The interior lanes of the route roadblocks, in route order (abstract_pdm_planner._load_route_dicts)."""
    out: dict[str, LaneElement] = {}
    for rid in dict.fromkeys(route_ids):
        for lane in graph.interior.get(rid, ()):
            out[lane.id] = lane
    return list(out.values())


def starting_lane(lanes: Sequence[LaneElement], ego_pose: np.ndarray, ego_center: np.ndarray,
                  ego_footprint: BaseGeometry) -> LaneElement | None:
    """abstract_pdm_planner._get_starting_lane over the route lanes.

    The on-route lanes whose polygon meets the rear axle point, by least heading error at their nearest baseline
    vertex; else the first route lane containing the ego centre, else the one nearest to the ego footprint.
    """
    xy = np.asarray(ego_pose, dtype=np.float64)[:2]
    rear_axle = Point(*xy)
    best: tuple[float, LaneElement] | None = None
    for lane in lanes:
        if lane.polygon is None or lane.polygon.is_empty or not lane.polygon.intersects(rear_axle):
            continue
        path = discrete_path_of(lane.baseline)
        if not len(path):
            continue
        error = abs(float(wrap_angle(_nearest_vertex(path, xy)[1] - float(ego_pose[2]))))
        if best is None or error < best[0]:
            best = (error, lane)
    if best is not None:
        return best[1]
    center = Point(*np.asarray(ego_center, dtype=np.float64)[:2])
    chosen, closest = None, np.inf
    for lane in lanes:
        if lane.polygon is None or lane.polygon.is_empty:
            continue
        if lane.polygon.contains(center):
            return lane
        distance = lane.polygon.distance(ego_footprint)
        if distance < closest:
            chosen, closest = lane, distance
    return chosen


def dijkstra_lanes(graph: LaneGraph, start: LaneElement, candidate_ids: Iterable[str],
                   target_roadblock: str) -> tuple[list[LaneElement], bool]:
    """NAVSIM's Dijkstra over the lane graph from `start` to any lane of `target_roadblock`.

    Edge cost = the entered lane's baseline length (the start costs 1); only `candidate_ids` are entered; the
    lowest-cost queued lane is popped (ties: the earliest queued) and the search ends when it lies in the target.
    Unreachable: the path to the expanded lane of greatest depth, cheapest among those.
    """
    candidates = set(candidate_ids)
    queue: list[tuple[str, float, int]] = [(start.id, 1.0, 1)]  # (id, cost, depth), in queued order
    parent: dict[str, str | None] = {start.id: None}
    expanded: dict[str, tuple[float, int]] = {}
    end, found = start.id, False
    while queue:
        idx = min(range(len(queue)), key=lambda i: (queue[i][1], i))
        lane_id, dist, depth = queue.pop(idx)
        if graph.lanes[lane_id].roadblock_id == target_roadblock:
            end, found = lane_id, True
            break
        expanded[lane_id] = (dist, depth)
        for nxt in graph.lane_successors.get(lane_id, ()):
            if nxt not in candidates or nxt not in graph.lanes:
                continue
            alt = dist + float(graph.lanes[nxt].baseline.length)
            queued = next((i for i, item in enumerate(queue) if item[0] == nxt), None)
            if nxt not in expanded and queued is None:
                parent[nxt] = lane_id
                queue.append((nxt, alt, depth + 1))
            elif queued is not None and alt < queue[queued][1]:
                parent[nxt] = lane_id
                queue[queued] = (nxt, alt, depth + 1)
    if not found:
        deepest = max(d for _, d in expanded.values())
        end = min((item for item in expanded.items() if item[1][1] == deepest), key=lambda item: item[1][0])[0]
    path = [end]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])  # type: ignore[arg-type]
    return [graph.lanes[i] for i in reversed(path)], found


def discrete_centerline(graph: LaneGraph, route_ids: Sequence[str], start: LaneElement,
                        search_depth: int = DIJKSTRA_SEARCH_DEPTH) -> tuple[DiscretePath, list[LaneElement], bool]:
    """abstract_pdm_planner._get_discrete_centerline: Dijkstra from the start lane to the last roadblock of the
    route window [start's roadblock, +search_depth), over the route lanes; the lanes' discrete paths chained."""
    route = list(dict.fromkeys(route_ids))
    start_idx = route.index(start.roadblock_id) if start.roadblock_id in route else 0
    window = route[start_idx:start_idx + search_depth]
    plan, found = dijkstra_lanes(graph, start, [lane.id for lane in route_lanes(graph, route)], window[-1])
    parts = [discrete_path_of(lane.baseline) for lane in plan]
    states = np.concatenate([p for p in parts if len(p)], axis=0)
    return DiscretePath.from_states(states), plan, found
