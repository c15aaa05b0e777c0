"""GeoPackage blobs and nuPlan map reprojection, against files built by hand with sqlite3 and pyproj directly."""

from __future__ import annotations

import sqlite3
import struct
from pathlib import Path

import numpy as np
import pyproj
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from goalflow_core.data.gpkg import decode_gpkg_blob, encode_gpkg_blob, open_gpkg, read_gpkg_layer, read_gpkg_meta
from goalflow_core.data.nuplan_map import CityMap, normalize_fid
from goalflow_core.data.writer import write_gpkg_map
from goalflow_core.errors import MapError, MissingFileError

# Known UTM 11N points near the Las Vegas strip (metres).
UTM_POINTS = np.array([[664_000.0, 3_997_000.0], [664_120.5, 3_997_040.25], [663_950.0, 3_997_210.0]])


def _hand_blob(geom: shapely.geometry.base.BaseGeometry, srs_id: int, big_endian: bool, envelope: int) -> bytes:
    """A GP blob assembled field by field (spec §2.1.3), independent of the code under test."""
    order = ">" if big_endian else "<"
    flags = (0 if big_endian else 1) | (envelope << 1)
    minx, miny, maxx, maxy = geom.bounds
    env = {0: b"", 1: struct.pack(order + "4d", minx, maxx, miny, maxy),
           2: struct.pack(order + "6d", minx, maxx, miny, maxy, 0.0, 0.0)}[envelope]
    return b"GP" + bytes([0, flags]) + struct.pack(order + "i", srs_id) + env + shapely.to_wkb(geom, byte_order=0)


@pytest.mark.parametrize(("big_endian", "envelope"), [(False, 0), (True, 1), (False, 2), (True, 2)])
def test_decode_hand_made_blobs(big_endian: bool, envelope: int) -> None:
    line = LineString([(1.5, 2.0), (3.0, -4.25)])
    geom, srs = decode_gpkg_blob(_hand_blob(line, 4326, big_endian, envelope))
    assert srs == 4326
    assert geom.equals(line)


def test_encoded_blob_header_follows_the_spec() -> None:
    poly = Polygon([(0, 0), (2, 0), (2, 3)])
    blob = encode_gpkg_blob(poly, 32611)
    assert blob[:3] == b"GP\x00"
    assert blob[3] == 0b011  # little endian, envelope [minx, maxx, miny, maxy]
    assert struct.unpack("<i", blob[4:8])[0] == 32611
    assert struct.unpack("<4d", blob[8:40]) == (0.0, 2.0, 0.0, 3.0)
    assert decode_gpkg_blob(blob)[0].equals(poly)
    empty = encode_gpkg_blob(Point(), 4326)
    assert empty[3] & 0x10 and decode_gpkg_blob(empty)[0].is_empty


def test_bad_blob_is_a_map_error() -> None:
    with pytest.raises(MapError, match="magic"):
        decode_gpkg_blob(b"XX\x00\x01\x00\x00\x00\x00")


def _hand_built_gpkg(path: Path) -> None:
    """A minimal nuPlan-like GeoPackage stored in EPSG:4326 whose meta names UTM 11N."""
    to_wgs = pyproj.Transformer.from_crs("EPSG:32611", "EPSG:4326", always_xy=True)
    lon, lat = to_wgs.transform(UTM_POINTS[:, 0], UTM_POINTS[:, 1])
    conn = sqlite3.connect(path)
    conn.executescript(
        """
        CREATE TABLE gpkg_spatial_ref_sys (srs_name TEXT, srs_id INTEGER PRIMARY KEY, organization TEXT,
            organization_coordsys_id INTEGER, definition TEXT, description TEXT);
        CREATE TABLE gpkg_contents (table_name TEXT PRIMARY KEY, data_type TEXT, identifier TEXT,
            description TEXT, last_change TEXT, min_x REAL, min_y REAL, max_x REAL, max_y REAL, srs_id INTEGER);
        CREATE TABLE gpkg_geometry_columns (table_name TEXT, column_name TEXT, geometry_type_name TEXT,
            srs_id INTEGER, z INTEGER, m INTEGER);
        CREATE TABLE baseline_paths (fid INTEGER PRIMARY KEY, geom BLOB, lane_fid REAL, lane_connector_fid REAL);
        CREATE TABLE meta (fid INTEGER PRIMARY KEY, key TEXT, value TEXT);
        """
    )
    conn.execute("INSERT INTO gpkg_spatial_ref_sys VALUES ('WGS 84', 4326, 'EPSG', 4326, ?, '')",
                 (pyproj.CRS.from_epsg(4326).to_wkt(),))
    conn.execute("INSERT INTO gpkg_contents (table_name, data_type, srs_id) VALUES ('baseline_paths','features',4326)")
    conn.execute("INSERT INTO gpkg_geometry_columns VALUES ('baseline_paths', 'geom', 'LINESTRING', 4326, 0, 0)")
    line = LineString(np.column_stack([lon, lat]))
    conn.execute("INSERT INTO baseline_paths VALUES (17, ?, 42.0, NULL)", (_hand_blob(line, 4326, True, 1),))
    conn.execute("INSERT INTO meta (key, value) VALUES ('projectedCoordSystem', 'EPSG:32611')")
    conn.commit()
    conn.close()


def test_city_map_reprojects_a_4326_layer_to_the_meta_crs(tmp_path: Path) -> None:
    path = tmp_path / "map.gpkg"
    _hand_built_gpkg(path)
    city = CityMap(path, "us-nv-las-vegas-strip")
    assert city.projected_crs.to_epsg() == 32611
    layer = city.layer("baseline_paths")
    assert layer.fids == ["17"]
    coords = np.asarray(layer.geometries[0].coords)
    np.testing.assert_allclose(coords, UTM_POINTS, atol=1e-6)
    assert normalize_fid(layer.value("lane_fid", 0)) == "42"
    assert layer.value("lane_connector_fid", 0) is None


def test_writer_stores_4326_and_reader_gets_the_metric_coordinates_back(tmp_path: Path) -> None:
    poly = Polygon(UTM_POINTS)
    path = write_gpkg_map(tmp_path, "us-nv-las-vegas-strip", "9.15.1915",
                          {"lane_groups_polygons": [(poly, {"fid": 5, "from_edge_fid": "8"})]},
                          projected_crs="EPSG:32611", stored_srs=4326)
    conn = open_gpkg(path)
    assert conn.execute("PRAGMA application_id").fetchone()[0] == 0x47504B47
    raw = read_gpkg_layer(conn, "lane_groups_polygons")
    assert raw.srs_id == 4326 and raw.attributes["from_edge_fid"] == ["8"]
    lon, lat = pyproj.Transformer.from_crs("EPSG:32611", "EPSG:4326", always_xy=True).transform(
        UTM_POINTS[:, 0], UTM_POINTS[:, 1])
    np.testing.assert_allclose(np.asarray(raw.geometries[0].exterior.coords)[:3], np.column_stack([lon, lat]),
                               atol=1e-12)
    assert read_gpkg_meta(conn)["projectedCoordSystem"] == "EPSG:32611"
    conn.close()
    metric = CityMap(path, "us-nv-las-vegas-strip").layer("lane_groups_polygons").geometries[0]
    np.testing.assert_allclose(np.asarray(metric.exterior.coords)[:3], UTM_POINTS, atol=1e-6)


def test_projected_storage_is_not_reprojected(tmp_path: Path) -> None:
    path = write_gpkg_map(tmp_path, "sg-one-north", "9.17.1964", {"walkways": [(Polygon(UTM_POINTS), {})]},
                          projected_crs="EPSG:32648", stored_srs=None)
    conn = open_gpkg(path)
    assert read_gpkg_layer(conn, "walkways").srs_id == 32648
    conn.close()
    walk = CityMap(path, "sg-one-north").layer("walkways")
    np.testing.assert_allclose(np.asarray(walk.geometries[0].exterior.coords)[:3], UTM_POINTS)
    assert walk.fids == ["1"]


def test_not_a_geopackage_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "map.gpkg"
    bad.write_bytes(b"not sqlite at all" * 10)
    with pytest.raises(MapError, match="not a GeoPackage"):
        open_gpkg(bad)
    with pytest.raises(MissingFileError, match="absent.gpkg"):
        open_gpkg(tmp_path / "absent.gpkg")


@pytest.mark.parametrize(("value", "expected"), [(12, "12"), (12.0, "12"), ("12", "12"), ("12.0", "12"),
                                                 (float("nan"), None), (None, None), ("", None), ("ab", "ab")])
def test_normalize_fid(value: object, expected: str | None) -> None:
    assert normalize_fid(value) == expected
