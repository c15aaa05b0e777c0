"""nuPlan map semantics as nuplan-devkit 1.2 and NAVSIM's PDM code read them, one test per rule.

Part 1 uses a hand-built GPKG with a known lane graph (metres, local to ORIGIN):

    roadblock 1 (lanes 11 left, 12 right, eastbound, x -100..0)
      -> roadblock connector 31 (lane connectors 311: 11 -> 21, 312: 12 -> 22) -> roadblock 2 (lanes 21, 22)
      -> roadblock connector 32 (lane connector 321: 12 -> 41, a right turn)   -> roadblock 3 (lane 41, southbound)
    intersection 50 around the junction, carpark 60, generic drivable area 70, road segment 80 (no roadblock).

The connectors are written in nuPlan's convention: exit_lane_fid = the lane driven from, entry_lane_fid = the lane
driven into. Part 2 writes a demo map through the world code and checks every column devkit reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely import affinity
from shapely.geometry import LineString, Point, box

from goalflow_core.data.gpkg import open_gpkg, read_gpkg_attribute_table, read_gpkg_layer
from goalflow_core.data.map_types import (
    LAYER_BASELINE_PATHS,
    LAYER_BOUNDARIES,
    LAYER_CARPARKS,
    LAYER_INTERSECTIONS,
    LAYER_LANE_CONNECTOR_POLYGONS,
    LAYER_LANE_CONNECTORS,
    LAYER_LANES,
    LAYER_ROADBLOCK_CONNECTORS,
    LAYER_ROADBLOCKS,
    LAYER_STOP_POLYGONS,
)
from goalflow_core.data.nuplan_map import CityMap, MapRepository
from goalflow_core.data.writer import NUPLAN_MAP_VERSIONS, NUPLAN_PROJECTED_CRS, write_gpkg_map
from goalflow_core.metrics.route import build_route_centerline
from goalflow_core.world.layouts import LAYOUT_KINDS, Layout, build_layout
from goalflow_core.world.map_export import max_id

LOCATION = "us-nv-las-vegas-strip"
ORIGIN = np.array([664_000.0, 3_997_000.0])


def _box(x0: float, x1: float, y0: float, y1: float) -> shapely.Polygon:
    return affinity.translate(box(x0, y0, x1, y1), *ORIGIN)


def _line(*points: tuple[float, float]) -> LineString:
    return LineString(np.asarray(points, dtype=np.float64) + ORIGIN)


def _pose(x: float, y: float, heading: float = 0.0) -> np.ndarray:
    return np.array([ORIGIN[0] + x, ORIGIN[1] + y, heading])


def _hand_built_layers() -> dict[str, list]:
    lanes = []
    for fid, group, index, (y0, y1) in ((11, 1, 0, (-3.5, 0.0)), (12, 1, 1, (-7.0, -3.5)),
                                         (21, 2, 0, (-3.5, 0.0)), (22, 2, 1, (-7.0, -3.5))):
        x0, x1 = (-100.0, 0.0) if group == 1 else (20.0, 120.0)
        lanes.append((_box(x0, x1, y0, y1), {"fid": fid, "lane_fid": fid, "lane_group_fid": group,
                                              "lane_index": index, "speed_limit_mps": 13.4}))
    lanes.append((_box(13.5, 17.0, -120.0, -20.0), {"fid": 41, "lane_fid": 41, "lane_group_fid": 3,
                                                    "lane_index": 0, "speed_limit_mps": 11.0}))
    # Baseline fids deliberately differ from the lane fids: the join is on baseline_paths.lane_fid (a float).
    baselines = [
        (_line((-100, -1.75), (0, -1.75)), {"fid": 901, "lane_fid": 11.0, "lane_connector_fid": None}),
        (_line((-100, -5.25), (0, -5.25)), {"fid": 902, "lane_fid": 12.0, "lane_connector_fid": None}),
        (_line((20, -1.75), (120, -1.75)), {"fid": 903, "lane_fid": 21.0, "lane_connector_fid": None}),
        (_line((20, -5.25), (120, -5.25)), {"fid": 904, "lane_fid": 22.0, "lane_connector_fid": None}),
        (_line((15.25, -20), (15.25, -120)), {"fid": 905, "lane_fid": 41.0, "lane_connector_fid": None}),
        (_line((0, -1.75), (20, -1.75)), {"fid": 906, "lane_fid": None, "lane_connector_fid": 311.0}),
        (_line((0, -5.25), (20, -5.25)), {"fid": 907, "lane_fid": None, "lane_connector_fid": 312.0}),
        (_line((0, -5.25), (10, -8), (15.25, -20)), {"fid": 908, "lane_fid": None, "lane_connector_fid": 321.0}),
    ]
    connectors = [(LineString(), {"fid": cid, "exit_lane_fid": source, "entry_lane_fid": target,
                                  "lane_group_connector_fid": group, "intersection_fid": 50, "speed_limit_mps": 8.0,
                                  "traffic_light_stop_line_fids": ""})
                  for cid, source, target, group in ((311, 11, 21, 31), (312, 12, 22, 31), (321, 12, 41, 32))]
    connector_polygons = [
        (_box(0, 20, -3.5, 0), {"fid": 1, "lane_connector_fid": 311}),
        (_box(0, 20, -7, -3.5), {"fid": 2, "lane_connector_fid": 312}),
        (_box(-2, 17, -20, -3.5), {"fid": 3, "lane_connector_fid": 321}),  # overhangs its roadblock connector
    ]
    return {
        LAYER_ROADBLOCKS: [(_box(-100, 0, -7, 0), {"fid": 1}), (_box(20, 120, -7, 0), {"fid": 2}),
                           (_box(10, 17, -120, -20), {"fid": 3})],
        LAYER_ROADBLOCK_CONNECTORS: [
            (_box(0, 20, -7, 0), {"fid": 31, "from_lane_group_fid": 1, "to_lane_group_fid": 2, "intersection_fid": 50}),
            (_box(0, 17, -20, -3.5), {"fid": 32, "from_lane_group_fid": 1, "to_lane_group_fid": 3,
                                      "intersection_fid": 50}),
        ],
        LAYER_LANES: lanes,
        LAYER_BASELINE_PATHS: baselines,
        LAYER_LANE_CONNECTORS: connectors,
        LAYER_LANE_CONNECTOR_POLYGONS: connector_polygons,
        LAYER_INTERSECTIONS: [(_box(0, 20, -15, 15), {"fid": 50, "intersection_type_fid": 1})],
        LAYER_CARPARKS: [(_box(-100, -60, 10, 30), {"fid": 60, "heading": 0.0})],
        "generic_drivable_areas": [(_box(-60, -40, 10, 30), {"fid": 70})],
        "road_segments": [(_box(-100, 0, 0, 7), {"fid": 80})],
    }


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> CityMap:
    root = tmp_path_factory.mktemp("semantics_map")
    path = write_gpkg_map(root, LOCATION, "test", _hand_built_layers(), projected_crs=NUPLAN_PROJECTED_CRS[LOCATION],
                          stored_srs=4326)
    return CityMap(path, LOCATION)


def _lanes(patch) -> dict:  # noqa: ANN001
    return {lane.id: lane for lane in patch.lanes}


# ---------------------------------------------------------------------------------------------- part 1: rules
def test_connector_incoming_lane_is_exit_lane_fid_and_outgoing_is_entry_lane_fid(city: CityMap) -> None:
    lanes = _lanes(city.query(_pose(10, -5), radius=30.0))
    got = {cid: (lanes[cid].incoming_lane_id, lanes[cid].outgoing_lane_id) for cid in ("311", "312", "321")}
    assert got == {"311": ("11", "21"), "312": ("12", "22"), "321": ("12", "41")}


def test_lane_outgoing_edges_are_the_connectors_whose_exit_lane_fid_is_it(city: CityMap) -> None:
    patch = city.query(_pose(10, -5), radius=30.0)
    assert sorted(c.id for c in patch.outgoing_edges("12")) == ["312", "321"]
    assert [c.id for c in patch.outgoing_edges("11")] == ["311"]
    assert [lane.id for lane in patch.outgoing_edges("321")] == ["41"]  # a connector leads into entry_lane_fid
    assert [c.id for c in patch.incoming_edges("22")] == ["312"]
    assert [lane.id for lane in patch.incoming_edges("321")] == ["12"]
    assert patch.outgoing_edges("21") == [] and patch.incoming_edges("11") == []


def test_roadblock_edges_follow_the_lane_group_connectors(city: CityMap) -> None:
    patch = city.query(_pose(10, -5), radius=30.0)
    assert patch.roadblock_edges == {
        "1": ((), ("31", "32")),  # outgoing: connectors whose from_lane_group_fid is 1
        "2": (("31",), ()),  # incoming: connectors whose to_lane_group_fid is 2
        "3": (("32",), ()),
        "31": (("1",), ("2",)),  # a connector: (from_lane_group_fid,), (to_lane_group_fid,)
        "32": (("1",), ("3",)),
    }


def test_roadblock_edges_name_neighbours_outside_the_patch(city: CityMap) -> None:
    patch = city.query(_pose(-80, -3), radius=5.0)  # only roadblock 1
    assert set(patch.roadblocks) == {"1"} and not patch.roadblock_connectors
    assert patch.roadblock_edges == {"1": ((), ("31", "32"))}


def test_lanes_are_the_interior_edges_of_the_patch_roadblocks(city: CityMap) -> None:
    # The box touches roadblock 1 and its lane 11 only (y >= -0.05), yet lane 12 belongs to roadblock 1.
    patch = city.query(_pose(-50, 3.4), radius=3.45)
    assert set(patch.roadblocks) == {"1"}
    assert sorted(_lanes(patch)) == ["11", "12"]
    # Lane connector 321's own polygon overhangs into this box, its roadblock connector does not: not in the patch.
    patch = city.query(_pose(-3, -10), radius=1.5)
    assert not patch.roadblocks and not patch.roadblock_connectors and patch.lanes == ()
    # A roadblock connector brings all of its lane connectors.
    patch = city.query(_pose(15, -18), radius=1.0)
    assert set(patch.roadblock_connectors) == {"32"} and sorted(_lanes(patch)) == ["321"]


def test_baselines_and_lane_ids_join_on_lane_fid(city: CityMap) -> None:
    patch = city.query(_pose(-50, -3), radius=10.0)
    lanes = _lanes(patch)
    assert {lane.roadblock_id for lane in lanes.values()} == {"1"}
    np.testing.assert_allclose(np.asarray(lanes["11"].baseline.coords), [[-50, 1.25], [50, 1.25]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(lanes["12"].baseline.coords), [[-50, -2.25], [50, -2.25]], atol=1e-6)
    assert lanes["11"].speed_limit_mps == pytest.approx(13.4)
    connector = _lanes(city.query(_pose(10, -5), radius=30.0))["321"]
    assert connector.roadblock_id == "32" and len(connector.baseline.coords) == 3
    assert connector.polygon.area == pytest.approx(19 * 16.5, rel=1e-6)  # via lane_connector_fid


def test_drivable_area_is_roadblocks_intersections_and_carparks_only(city: CityMap) -> None:
    patch = city.query(_pose(-20, 0), radius=120.0)  # heading 0: ego frame = map frame shifted by (-20, 0)
    points = {"roadblock": (-50, -3), "intersection": (10, 10), "carpark": (-80, 20),
              "roadblock connector only": (8, -18), "generic drivable only": (-50, 20), "road segment only": (-50, 3.5)}
    inside = {name: bool(patch.drivable_area.contains(Point(x + 20, y))) for name, (x, y) in points.items()}
    assert inside == {"roadblock": True, "intersection": True, "carpark": True, "roadblock connector only": False,
                      "generic drivable only": False, "road segment only": False}


def test_route_centerline_chains_lanes_through_connectors_in_driving_direction(city: CityMap) -> None:
    patch = city.query(_pose(-30, -1.75), radius=100.0, route_roadblock_ids=["1", "31", "2"])
    assert build_route_centerline(patch).lane_ids == ("11", "311", "21")
    patch = city.query(_pose(-30, -5.25), radius=100.0, route_roadblock_ids=["1", "32", "3"])
    assert build_route_centerline(patch).lane_ids == ("12", "321", "41")


# ---------------------------------------------------------------------------------------------- part 2: demo map
# Columns nuplan-devkit 1.2's map API and GPKGMapsDB read (nuplan/common/maps/nuplan_map/*.py, nuplan_db_orm).
DEVKIT_COLUMNS = {
    LAYER_LANES: {"lane_fid", "lane_group_fid", "lane_index", "left_boundary_fid", "right_boundary_fid",
                  "speed_limit_mps"},
    LAYER_LANE_CONNECTORS: {"exit_lane_fid", "entry_lane_fid", "lane_group_connector_fid", "speed_limit_mps",
                            "traffic_light_stop_line_fids", "intersection_fid"},
    LAYER_LANE_CONNECTOR_POLYGONS: {"lane_connector_fid", "left_boundary_fid", "right_boundary_fid"},
    LAYER_BASELINE_PATHS: {"lane_fid", "lane_connector_fid"},
    LAYER_ROADBLOCKS: {"left_boundary_fid", "right_boundary_fid", "from_edge_fid", "to_edge_fid"},
    LAYER_ROADBLOCK_CONNECTORS: {"from_lane_group_fid", "to_lane_group_fid", "intersection_fid"},
    LAYER_BOUNDARIES: {"boundary_type_fid"},
    LAYER_INTERSECTIONS: {"intersection_type_fid"},
    LAYER_STOP_POLYGONS: {"stop_polygon_type_fid"},
    LAYER_CARPARKS: {"heading"},
}
# Columns devkit turns into ids with str(value): stored INTEGER and never NULL (a NULL makes pyogrio read floats).
JOIN_COLUMNS = {
    LAYER_LANES: ("lane_fid", "lane_group_fid", "lane_index", "left_boundary_fid", "right_boundary_fid"),
    LAYER_LANE_CONNECTORS: ("exit_lane_fid", "entry_lane_fid", "lane_group_connector_fid", "intersection_fid"),
    LAYER_LANE_CONNECTOR_POLYGONS: ("lane_connector_fid", "left_boundary_fid", "right_boundary_fid"),
    LAYER_ROADBLOCKS: ("left_boundary_fid", "right_boundary_fid", "from_edge_fid", "to_edge_fid"),
    LAYER_ROADBLOCK_CONNECTORS: ("from_lane_group_fid", "to_lane_group_fid", "intersection_fid"),
}


@pytest.fixture(scope="module")
def demo_map(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Layout]]:
    """One layout of every kind, written through the world's map export (as `generate` writes the city map)."""
    from goalflow_core.world.generate import write_map

    layouts: list[Layout] = []
    first_id = 1000
    for k, kind in enumerate(LAYOUT_KINDS):
        layout = build_layout(kind, f"{kind}-{k}", ORIGIN + np.array([800.0 * k, 0.0]), 0.4 * k, first_id, seed=k)
        layouts.append(layout)
        first_id = max_id([layout]) + 1000
    root = tmp_path_factory.mktemp("demo_map")
    path = write_map(root, layouts, LOCATION)
    assert path == root / LOCATION / NUPLAN_MAP_VERSIONS[LOCATION] / "map.gpkg"
    return root, layouts


def _tables(path: Path) -> tuple[dict[str, dict[str, list]], dict[str, dict[str, str]], dict[str, list]]:
    """(layer -> fid -> geometry-less rows as column -> value, layer -> column -> SQL type, layer -> fids)."""
    conn = open_gpkg(path)
    try:
        rows = {name: read_gpkg_attribute_table(conn, name) for name in DEVKIT_COLUMNS}
        types = {name: {r[1]: r[2] for r in conn.execute(f'PRAGMA table_info("{name}")')} for name in DEVKIT_COLUMNS}
        fids = {name: read_gpkg_layer(conn, name).fids for name in DEVKIT_COLUMNS}
    finally:
        conn.close()
    return {name: {str(r["fid"]): r for r in table} for name, table in rows.items()}, types, fids


def test_demo_map_writes_every_column_devkit_reads(demo_map: tuple[Path, list[Layout]]) -> None:
    root, _ = demo_map
    rows, types, _ = _tables(root / LOCATION / NUPLAN_MAP_VERSIONS[LOCATION] / "map.gpkg")
    for layer, columns in DEVKIT_COLUMNS.items():
        assert rows[layer], layer
        assert columns <= set(types[layer]), (layer, columns - set(types[layer]))
    for layer, columns in JOIN_COLUMNS.items():
        for column in columns:
            assert types[layer][column] == "INTEGER", (layer, column)
            assert all(isinstance(r[column], int) for r in rows[layer].values()), (layer, column)


def test_demo_map_references_resolve(demo_map: tuple[Path, list[Layout]]) -> None:
    root, _ = demo_map
    rows, _, _ = _tables(root / LOCATION / NUPLAN_MAP_VERSIONS[LOCATION] / "map.gpkg")
    lanes, connectors = rows[LAYER_LANES], rows[LAYER_LANE_CONNECTORS]
    roadblocks, roadblock_connectors = rows[LAYER_ROADBLOCKS], rows[LAYER_ROADBLOCK_CONNECTORS]
    boundaries, intersections = rows[LAYER_BOUNDARIES], rows[LAYER_INTERSECTIONS]

    def exists(table: dict, value: object) -> bool:
        return str(value) in table

    for fid, lane in lanes.items():
        assert str(lane["lane_fid"]) == fid and exists(roadblocks, lane["lane_group_fid"])
        assert exists(boundaries, lane["left_boundary_fid"]) and exists(boundaries, lane["right_boundary_fid"])
        assert np.isfinite(lane["speed_limit_mps"])
    for group in roadblocks:  # lane_index numbers a roadblock's lanes 0..n-1 (adjacent_edges looks up index +-1)
        indices = sorted(lane["lane_index"] for lane in lanes.values() if str(lane["lane_group_fid"]) == group)
        assert indices == list(range(len(indices))) and indices, group
    for connector in connectors.values():
        assert exists(lanes, connector["exit_lane_fid"]) and exists(lanes, connector["entry_lane_fid"])
        assert exists(roadblock_connectors, connector["lane_group_connector_fid"])
        assert exists(intersections, connector["intersection_fid"])
        stops = [s for s in str(connector["traffic_light_stop_line_fids"]).replace(" ", "").split(",") if s]
        assert all(exists(rows[LAYER_STOP_POLYGONS], s) for s in stops)
    assert any(c["traffic_light_stop_line_fids"] for c in connectors.values())  # the signalised junction
    polygon_of = [str(r["lane_connector_fid"]) for r in rows[LAYER_LANE_CONNECTOR_POLYGONS].values()]
    assert sorted(polygon_of) == sorted(connectors)  # exactly one polygon per connector
    for row in rows[LAYER_LANE_CONNECTOR_POLYGONS].values():
        assert exists(boundaries, row["left_boundary_fid"]) and exists(boundaries, row["right_boundary_fid"])
    baselines = rows[LAYER_BASELINE_PATHS].values()
    assert sorted(str(int(b["lane_fid"])) for b in baselines if b["lane_fid"] is not None) == sorted(lanes)
    assert sorted(str(int(b["lane_connector_fid"])) for b in baselines if b["lane_connector_fid"] is not None) \
        == sorted(connectors)
    for roadblock in roadblocks.values():
        for column in JOIN_COLUMNS[LAYER_ROADBLOCKS]:
            assert exists(boundaries, roadblock[column])
    for connector in roadblock_connectors.values():
        assert exists(roadblocks, connector["from_lane_group_fid"])
        assert exists(roadblocks, connector["to_lane_group_fid"])
        assert exists(intersections, connector["intersection_fid"])


def test_demo_map_geometry_agrees_with_connector_direction_and_boundaries(demo_map: tuple[Path, list[Layout]]) -> None:
    root, _ = demo_map
    city = MapRepository(root).get(LOCATION)
    baselines = city.layer(LAYER_BASELINE_PATHS)
    lane_line = {str(int(v)): baselines.geometries[i] for i, v in enumerate(baselines.attributes["lane_fid"])
                 if v is not None}
    connector_line = {str(int(v)): baselines.geometries[i]
                      for i, v in enumerate(baselines.attributes["lane_connector_fid"]) if v is not None}
    rows, _, _ = _tables(city.path)
    for fid, connector in rows[LAYER_LANE_CONNECTORS].items():
        line = np.asarray(connector_line[fid].coords)
        incoming = np.asarray(lane_line[str(connector["exit_lane_fid"])].coords)
        outgoing = np.asarray(lane_line[str(connector["entry_lane_fid"])].coords)
        assert np.linalg.norm(incoming[-1] - line[0]) < 1.0, fid  # exit_lane_fid ends where the connector starts
        assert np.linalg.norm(outgoing[0] - line[-1]) < 1.0, fid  # entry_lane_fid starts where it ends
    boundary_layer = city.layer(LAYER_BOUNDARIES)
    lanes_layer = city.layer(LAYER_LANES)
    for i, fid in enumerate(lanes_layer.fids):
        centre = np.asarray(lane_line[fid].coords)
        mid, direction = centre[len(centre) // 2], centre[min(len(centre) // 2 + 1, len(centre) - 1)] - \
            centre[max(len(centre) // 2 - 1, 0)]
        for column, sign in (("left_boundary_fid", 1.0), ("right_boundary_fid", -1.0)):
            line = boundary_layer.geometries[boundary_layer.row(str(lanes_layer.value(column, i)))]
            nearest = np.asarray(line.interpolate(line.project(Point(mid))).coords[0])
            offset = nearest - mid
            side = direction[0] * offset[1] - direction[1] * offset[0]  # > 0: left of the lane
            assert sign * side > 0, (fid, column)
            assert 1.0 < line.distance(Point(mid)) < 3.0, (fid, column)


def test_demo_map_roadblock_graph_reads_back_as_the_world_built_it(demo_map: tuple[Path, list[Layout]]) -> None:
    root, layouts = demo_map
    city = MapRepository(root).get(LOCATION)
    roadblock_edges, connector_edges = city.roadblock_graph()
    for layout in layouts:
        for rb in layout.roadblocks.values():
            if rb.is_connector:
                assert connector_edges[str(rb.id)] == ((str(rb.from_ids[0]),), (str(rb.to_ids[0]),))
            else:
                incoming, outgoing = roadblock_edges[str(rb.id)]
                others = [c for c in layout.roadblocks.values() if c.is_connector]
                expect_in = sorted(str(c.id) for c in others if rb.id in c.to_ids)
                expect_out = sorted(str(c.id) for c in others if rb.id in c.from_ids)
                assert sorted(incoming) == expect_in and sorted(outgoing) == expect_out, rb.id
        for lane in layout.lanes.values():
            if lane.is_connector:
                patch = city.query(np.array([*lane.centerline[len(lane.centerline) // 2], 0.0]), radius=2.0)
                got = next(x for x in patch.lanes if x.id == str(lane.id))
                assert (got.incoming_lane_id, got.outgoing_lane_id) == (str(lane.entry_lane_id), str(lane.exit_lane_id))
