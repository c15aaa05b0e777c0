"""CityMap queries on the small split's map (stored in EPSG:4326, queried in UTM metres) and MapRepository."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import shapely

from goalflow_core.data.nuplan_map import MapRepository
from goalflow_core.data.writer import write_maps_json
from goalflow_core.errors import MapError, MissingFileError
from goalflow_core.geometry import local_to_global
from tests.data_fixtures import (
    LANE_WIDTH,
    LOCATION,
    NUM_ROADBLOCKS,
    ROAD_HEADING,
    ROAD_ORIGIN,
    ROADBLOCK_LENGTH,
    SmallSplit,
    map_layers,
)


def _road_pose(s: float, lateral: float) -> np.ndarray:
    return local_to_global(np.array([s, lateral, 0.0]), np.array([*ROAD_ORIGIN, ROAD_HEADING]))


@pytest.fixture(scope="module")
def repository(small_split_info: SmallSplit) -> MapRepository:
    return MapRepository(small_split_info.maps_root)


def test_query_returns_ego_frame_geometry(repository: MapRepository) -> None:
    city = repository.get(LOCATION)
    pose = _road_pose(9.5, -LANE_WIDTH / 2)
    patch = city.query(pose, radius=64.0, route_roadblock_ids=[str(k) for k in range(NUM_ROADBLOCKS, 0, -1)])
    # Independent expectation: the projected fixture polygons intersecting the axis-aligned box.
    query_box = shapely.box(pose[0] - 64, pose[1] - 64, pose[0] + 64, pose[1] + 64)
    expected = {str(a["fid"]) for g, a in map_layers()["lane_groups_polygons"] if g.intersects(query_box)}
    assert set(patch.roadblocks) == expected and "1" in expected and str(NUM_ROADBLOCKS) not in expected
    np.testing.assert_allclose(patch.roadblocks["1"].bounds, (-9.5, -LANE_WIDTH / 2, 10.5, 1.5 * LANE_WIDTH),
                               atol=1e-6)
    # Route order is kept, ids outside the patch are dropped.
    assert patch.route_roadblock_ids == tuple(sorted(expected, key=int, reverse=True))
    lanes = {lane.id: lane for lane in patch.lanes if not lane.is_connector}
    right, left = lanes["100"], lanes["101"]
    assert right.roadblock_id == "1" and right.speed_limit_mps == pytest.approx(13.4)
    np.testing.assert_allclose(np.asarray(right.baseline.coords), [[-9.5, 0.0], [10.5, 0.0]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(left.baseline.coords)[:, 1], [LANE_WIDTH, LANE_WIDTH], atol=1e-6)
    assert right.polygon.area == pytest.approx(ROADBLOCK_LENGTH * LANE_WIDTH, rel=1e-6)
    assert {lane.roadblock_id for lane in patch.route_lanes()} == expected
    # Drivable area = union(roadblocks, intersections, carparks): here roadblocks + the 20 x 10 m carpark.
    rb_area = sum(p.area for p in patch.roadblocks.values())
    assert set(patch.carparks) == {"1"} and patch.intersections == {}
    assert patch.drivable_area.area == pytest.approx(rb_area + 200.0, rel=1e-6)
    assert set(patch.walkways) == {"1"} and patch.location == LOCATION and patch.radius == 64.0


def test_lane_connectors_join_attributes_polygons_and_baselines(repository: MapRepository) -> None:
    end = NUM_ROADBLOCKS * ROADBLOCK_LENGTH
    patch = repository.get(LOCATION).query(_road_pose(end + 5.0, -LANE_WIDTH / 2), radius=20.0)
    connectors = [lane for lane in patch.lanes if lane.is_connector]
    assert len(connectors) == 1
    conn = connectors[0]
    assert (conn.id, conn.roadblock_id, conn.incoming_lane_id, conn.outgoing_lane_id) == ("500", "900", "122", "")
    assert conn.speed_limit_mps == pytest.approx(8.0)
    assert conn.polygon.area == pytest.approx(15.0 * LANE_WIDTH, rel=1e-6)
    np.testing.assert_allclose(np.asarray(conn.baseline.coords), [[-5.0, 0.0], [10.0, 0.0]], atol=1e-6)
    assert set(patch.intersections) == {"1"} and set(patch.roadblock_connectors) == {"900"}
    assert patch.drivable_area.contains(shapely.Point(5.0, 0.0))


def test_far_query_is_empty_and_layers_load_once(repository: MapRepository) -> None:
    city = repository.get(LOCATION)
    patch = city.query(np.array([ROAD_ORIGIN[0] + 5000, ROAD_ORIGIN[1], 0.0]), radius=30.0, route_roadblock_ids=["1"])
    assert patch.roadblocks == {} and patch.lanes == () and patch.drivable_area is None
    assert patch.route_roadblock_ids == ()
    assert city.layer("lanes_polygons") is city.layer("lanes_polygons")
    assert repository.get("las_vegas") is city
    assert len(city.layer("dubins_nodes")) == 0  # absent layers are empty, not errors


def test_repository_errors_say_what_is_missing(small_split_info: SmallSplit, tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="maps root .* does not exist"):
        MapRepository(tmp_path / "nothing").locate(LOCATION)
    maps = tmp_path / "maps"
    shutil.copytree(small_split_info.maps_root, maps)
    (maps / "nuplan-maps-v1.0.json").unlink()
    with pytest.raises(MissingFileError, match="nuplan-maps-v1.0.json does not exist"):
        MapRepository(maps).locate(LOCATION)
    write_maps_json(maps, {"sg-one-north": "9.17.1964"})
    with pytest.raises(MapError, match="no entry for 'us-nv-las-vegas-strip'.*sg-one-north"):
        MapRepository(maps).locate(LOCATION)
    present, reason = MapRepository(maps).status("sg-one-north")
    assert not present and "sg-one-north/9.17.1964/map.gpkg does not exist" in reason
    write_maps_json(maps, {LOCATION: "9.15.1915"})
    assert json.loads((maps / "nuplan-maps-v1.0.json").read_text()) == {
        "sg-one-north": {"version": "9.17.1964"}, LOCATION: {"version": "9.15.1915"}}
    city, reason = MapRepository(maps).try_get(LOCATION)
    assert city is not None and reason is None
