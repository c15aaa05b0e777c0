"""GeoPackage (OGC 12-128r18) reading and writing with sqlite3 + shapely: no GDAL, pyogrio or geopandas.

Geometry blobs (spec §2.1.3): magic b"GP", version 0, a flags byte (bit 0 byte order of the header, bits 1-3 envelope
indicator 0..4 -> 0/32/48/48/64 bytes of doubles, bit 4 empty, bit 5 extended), int32 srs_id, the envelope, then
ISO WKB. nuPlan maps store their layers in a geographic or pixel CRS and name the metric CRS in the non-spatial `meta`
table (key `projectedCoordSystem`); nuplan_map.py reprojects every layer to it, as nuPlan's GPKGMapsDB does.
"""

from __future__ import annotations

import math
import sqlite3
import struct
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from goalflow_core.data.fileio import temp_path_for
from goalflow_core.errors import MapError, MissingFileError

GPKG_APPLICATION_ID = 0x47504B47  # "GPKG"
GPKG_USER_VERSION = 10200
_ENVELOPE_DOUBLES = {0: 0, 1: 4, 2: 6, 3: 6, 4: 8}

Feature = tuple[BaseGeometry, Mapping[str, Any]]


# --------------------------------------------------------------------------------------------------- geometry blobs
def encode_gpkg_blob(geometry: BaseGeometry, srs_id: int) -> bytes:
    """A GeoPackage geometry blob: little-endian header, xy envelope (none when empty), ISO WKB."""
    empty = geometry.is_empty
    envelope_indicator = 0 if empty else 1
    flags = 0x01 | (envelope_indicator << 1) | (0x10 if empty else 0)
    header = b"GP" + bytes([0, flags]) + struct.pack("<i", int(srs_id))
    if not empty:
        minx, miny, maxx, maxy = geometry.bounds
        header += struct.pack("<4d", minx, maxx, miny, maxy)
    return header + shapely.to_wkb(geometry, byte_order=1, flavor="iso")


def gpkg_blob_wkb_offset(blob: bytes, source: str = "<blob>") -> tuple[int, int]:
    """(offset of the WKB inside `blob`, srs_id), parsed from the GP header. Raises MapError on a bad header."""
    if len(blob) < 8 or blob[:2] != b"GP":
        raise MapError(f"{source}: geometry blob does not start with the GeoPackage magic 'GP'")
    flags = blob[3]
    if flags & 0x20:
        raise MapError(f"{source}: extended GeoPackage geometry blobs are not supported")
    envelope_indicator = (flags >> 1) & 0x07
    if envelope_indicator not in _ENVELOPE_DOUBLES:
        raise MapError(f"{source}: invalid GeoPackage envelope indicator {envelope_indicator}")
    srs_id = struct.unpack("<i" if flags & 0x01 else ">i", blob[4:8])[0]
    return 8 + 8 * _ENVELOPE_DOUBLES[envelope_indicator], srs_id


def decode_gpkg_blob(blob: bytes, source: str = "<blob>") -> tuple[BaseGeometry, int]:
    """(shapely geometry, srs_id) of one GeoPackage geometry blob."""
    offset, srs_id = gpkg_blob_wkb_offset(blob, source)
    try:
        return shapely.from_wkb(bytes(blob[offset:])), srs_id
    except shapely.errors.GEOSException as exc:
        raise MapError(f"{source}: unreadable WKB in a geometry blob ({exc})") from exc


# --------------------------------------------------------------------------------------------------- writing
def _column_type(values: Sequence[Any]) -> str:
    present = [v for v in values if v is not None]
    if not present:
        return "TEXT"
    if all(isinstance(v, bool | np.bool_) for v in present):
        return "BOOLEAN"
    if all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in present):
        return "INTEGER"
    if all(isinstance(v, int | float | np.integer | np.floating) for v in present):
        return "REAL"
    return "TEXT"


def _sql_value(value: Any) -> Any:
    if value is None:
        return None
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None  # OGR reads NULL REAL back as NaN, which is how nuPlan's baseline_paths fids look in pandas
    if isinstance(value, int | float | str | bytes):
        return value
    return str(value)


def _geometry_type_name(geometries: Sequence[BaseGeometry]) -> str:
    kinds = {g.geom_type.upper() for g in geometries if not g.is_empty}
    return kinds.pop() if len(kinds) == 1 else "GEOMETRY"


def write_gpkg(
    path: Path,
    layers: Mapping[str, Sequence[Feature]],
    srs_id: int,
    srs_definition: str,
    srs_name: str = "",
    attribute_tables: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
) -> Path:
    """Write a GeoPackage atomically.

    Args:
        path: the .gpkg file to create (replaced if it exists).
        layers: table name -> features (geometry in the srs `srs_id`, attributes). An attribute "fid" (int) becomes
            the feature's primary key; otherwise fids are 1..N. Columns are the union of the attribute keys.
        srs_id: srs of every geometry (e.g. 4326, or 32611 for UTM 11N).
        srs_definition: WKT of that srs (gpkg_spatial_ref_sys.definition).
        attribute_tables: non-spatial tables (data_type 'attributes'), e.g. nuPlan's `meta` (key, value rows).
    """
    path = Path(path)
    tmp = temp_path_for(path)
    conn = sqlite3.connect(tmp)
    try:
        _write_gpkg_tables(conn, layers, srs_id, srs_definition, srs_name, attribute_tables or {})
        conn.commit()
    finally:
        conn.close()
    tmp.replace(path)
    return path


def _write_gpkg_tables(
    conn: sqlite3.Connection,
    layers: Mapping[str, Sequence[Feature]],
    srs_id: int,
    srs_definition: str,
    srs_name: str,
    attribute_tables: Mapping[str, Sequence[Mapping[str, Any]]],
) -> None:
    conn.execute(f"PRAGMA application_id = {GPKG_APPLICATION_ID}")
    conn.execute(f"PRAGMA user_version = {GPKG_USER_VERSION}")
    conn.execute(
        "CREATE TABLE gpkg_spatial_ref_sys (srs_name TEXT NOT NULL, srs_id INTEGER PRIMARY KEY, "
        "organization TEXT NOT NULL, organization_coordsys_id INTEGER NOT NULL, definition TEXT NOT NULL, "
        "description TEXT)"
    )
    srs_rows = [
        ("Undefined cartesian SRS", -1, "NONE", -1, "undefined", "undefined cartesian coordinate reference system"),
        ("Undefined geographic SRS", 0, "NONE", 0, "undefined", "undefined geographic coordinate reference system"),
    ]
    if srs_id != 4326:
        import pyproj

        srs_rows.append(("WGS 84 geodetic", 4326, "EPSG", 4326, pyproj.CRS.from_epsg(4326).to_wkt(), "WGS 84"))
    srs_rows.append((srs_name or f"EPSG:{srs_id}", srs_id, "EPSG", srs_id, srs_definition, ""))
    conn.executemany("INSERT INTO gpkg_spatial_ref_sys VALUES (?, ?, ?, ?, ?, ?)", srs_rows)
    conn.execute(
        "CREATE TABLE gpkg_contents (table_name TEXT NOT NULL PRIMARY KEY, data_type TEXT NOT NULL, "
        "identifier TEXT UNIQUE, description TEXT DEFAULT '', last_change DATETIME NOT NULL, min_x DOUBLE, "
        "min_y DOUBLE, max_x DOUBLE, max_y DOUBLE, srs_id INTEGER REFERENCES gpkg_spatial_ref_sys(srs_id))"
    )
    conn.execute(
        "CREATE TABLE gpkg_geometry_columns (table_name TEXT NOT NULL, column_name TEXT NOT NULL, "
        "geometry_type_name TEXT NOT NULL, srs_id INTEGER NOT NULL, z TINYINT NOT NULL, m TINYINT NOT NULL, "
        "CONSTRAINT pk_geom_cols PRIMARY KEY (table_name, column_name))"
    )
    now = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.000Z")
    for table, features in layers.items():
        geometries = [geom for geom, _ in features]
        columns: list[str] = []
        for _, attrs in features:
            columns.extend(k for k in attrs if k != "fid" and k not in columns)
        col_types = {c: _column_type([attrs.get(c) for _, attrs in features]) for c in columns}
        col_sql = "".join(f', "{c}" {col_types[c]}' for c in columns)
        geometry_type = _geometry_type_name(geometries)
        conn.execute(
            f'CREATE TABLE "{table}" (fid INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, geom {geometry_type}{col_sql})'
        )
        rows = []
        for i, (geom, attrs) in enumerate(features):
            fid = int(attrs["fid"]) if "fid" in attrs else i + 1
            rows.append([fid, encode_gpkg_blob(geom, srs_id)] + [_sql_value(attrs.get(c)) for c in columns])
        placeholders = ", ".join("?" for _ in range(len(columns) + 2))
        quoted = ", ".join(["fid", "geom"] + [f'"{c}"' for c in columns])
        conn.executemany(f'INSERT INTO "{table}" ({quoted}) VALUES ({placeholders})', rows)
        non_empty = [g for g in geometries if not g.is_empty]
        bounds = shapely.total_bounds(non_empty) if non_empty else [None] * 4
        conn.execute(
            "INSERT INTO gpkg_contents VALUES (?, 'features', ?, '', ?, ?, ?, ?, ?, ?)",
            (table, table, now, *[None if b is None else float(b) for b in bounds], srs_id),
        )
        conn.execute(
            "INSERT INTO gpkg_geometry_columns VALUES (?, 'geom', ?, ?, 0, 0)",
            (table, geometry_type, srs_id),
        )
    for table, rows_in in attribute_tables.items():
        columns = []
        for row in rows_in:
            columns.extend(k for k in row if k != "fid" and k not in columns)
        col_sql = ", ".join(f'"{c}" {_column_type([r.get(c) for r in rows_in])}' for c in columns)
        conn.execute(f'CREATE TABLE "{table}" (fid INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, {col_sql})')
        quoted = ", ".join(f'"{c}"' for c in columns)
        conn.executemany(
            f'INSERT INTO "{table}" ({quoted}) VALUES ({", ".join("?" for _ in columns)})',
            [[_sql_value(r.get(c)) for c in columns] for r in rows_in],
        )
        conn.execute(
            "INSERT INTO gpkg_contents (table_name, data_type, identifier, last_change) VALUES (?, 'attributes', ?, ?)",
            (table, table, now),
        )


# --------------------------------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class GpkgLayer:
    """One feature table as stored (no reprojection).

    Attributes:
        name: table name.
        fids: N fids as strings (nuPlan's convention).
        geometries: (N,) object array of shapely geometries, in the srs `srs_id`.
        attributes: column -> N values (sqlite types; NULL -> None).
        srs_id: the table's srs from gpkg_geometry_columns.
    """

    name: str
    fids: list[str]
    geometries: np.ndarray
    attributes: dict[str, list[Any]]
    srs_id: int

    def __len__(self) -> int:
        return len(self.fids)


@contextmanager
def map_database_errors(source: str) -> Iterator[None]:
    """Turn any sqlite3 error raised inside into a MapError naming `source` (a damaged or truncated map file can
    fail at any query, not only when it is opened)."""
    try:
        yield
    except sqlite3.Error as exc:
        raise MapError(f"map file {source} is damaged ({type(exc).__name__}: {exc}); re-download the nuPlan "
                       "maps") from exc


def missing_feature_tables(conn: sqlite3.Connection, source: str = "<gpkg>") -> list[str]:
    """Layers listed in gpkg_geometry_columns whose table is absent (a GeoPackage edited without its metadata)."""
    with map_database_errors(source):
        present = {str(r[0]) for r in conn.execute("SELECT name FROM sqlite_master WHERE type IN ('table', 'view')")}
        return sorted(t for t in gpkg_feature_tables(conn) if t not in present)


def open_gpkg(path: Path) -> sqlite3.Connection:
    """A read-only sqlite3 connection to a GeoPackage; MissingFileError / MapError on a bad file."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"map file {path} does not exist; check NUPLAN_MAPS_ROOT / --maps-root")
    try:
        conn = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        conn.execute("SELECT count(*) FROM gpkg_contents").fetchone()
    except sqlite3.DatabaseError as exc:
        raise MapError(f"map file {path} is not a GeoPackage ({exc}); re-download the nuPlan maps") from exc
    return conn


def gpkg_feature_tables(conn: sqlite3.Connection, source: str = "<gpkg>") -> dict[str, int]:
    """Feature table name -> srs_id, from gpkg_geometry_columns."""
    with map_database_errors(source):
        rows = conn.execute("SELECT table_name, srs_id FROM gpkg_geometry_columns").fetchall()
    try:
        return {str(t): int(s) for t, s in rows}
    except (TypeError, ValueError) as exc:
        raise MapError(f"map file {source}: gpkg_geometry_columns holds a bad srs_id ({exc}); re-download the "
                       "nuPlan maps") from exc


def read_gpkg_layer(conn: sqlite3.Connection, table: str, source: str = "<gpkg>") -> GpkgLayer:
    """Read every row of feature table `table`: fids as strings, geometries decoded, attributes column-wise."""
    with map_database_errors(source):
        tables = gpkg_feature_tables(conn)
        if table not in tables:
            raise MapError(f"{source}: layer {table!r} is missing; present layers: {sorted(tables)}")
        geom_col = conn.execute(
            "SELECT column_name FROM gpkg_geometry_columns WHERE table_name = ?", (table,)
        ).fetchone()[0]
        columns = [row[1] for row in conn.execute(f'PRAGMA table_info("{table}")')]
        pk = next((row[1] for row in conn.execute(f'PRAGMA table_info("{table}")') if row[5] == 1), "fid")
        attr_cols = [c for c in columns if c not in (geom_col, pk)]
        select = ", ".join([f'"{pk}"', f'"{geom_col}"'] + [f'"{c}"' for c in attr_cols])
        rows = conn.execute(f'SELECT {select} FROM "{table}" ORDER BY "{pk}"').fetchall()
    if not_blobs := [r[0] for r in rows if r[1] is not None and not isinstance(r[1], bytes)]:
        raise MapError(f"{source}: layer {table} fid {not_blobs[0]} has a geometry that is not a blob; "
                       "re-download the nuPlan maps")
    fids = [str(r[0]) for r in rows]
    wkbs = []
    for fid, blob, *_ in rows:
        if blob is None:
            wkbs.append(None)
            continue
        offset, _ = gpkg_blob_wkb_offset(blob, f"{source} layer {table} fid {fid}")
        wkbs.append(bytes(blob[offset:]))
    try:
        geometries = shapely.from_wkb(np.array(wkbs, dtype=object)) if wkbs else np.empty(0, dtype=object)
    except shapely.errors.GEOSException as exc:
        raise MapError(f"{source}: unreadable WKB in layer {table} ({exc})") from exc
    attributes = {c: [r[i + 2] for r in rows] for i, c in enumerate(attr_cols)}
    return GpkgLayer(table, fids, np.asarray(geometries, dtype=object), attributes, tables[table])


def read_gpkg_attribute_table(conn: sqlite3.Connection, table: str, source: str = "<gpkg>") -> list[dict[str, Any]]:
    """All rows of a (non-spatial) table as dicts."""
    with map_database_errors(source):
        cursor = conn.execute(f'SELECT * FROM "{table}"')
        names = [d[0] for d in cursor.description]
        return [dict(zip(names, row, strict=True)) for row in cursor.fetchall()]


def read_gpkg_meta(conn: sqlite3.Connection, source: str = "<gpkg>") -> dict[str, str]:
    """nuPlan's `meta` table as key -> value."""
    try:
        rows = conn.execute('SELECT "key", "value" FROM meta').fetchall()
    except sqlite3.OperationalError as exc:
        raise MapError(f"{source}: no `meta` table with key/value; not a nuPlan map ({exc})") from exc
    except sqlite3.Error as exc:
        raise MapError(f"map file {source} is damaged ({type(exc).__name__}: {exc}); re-download the nuPlan "
                       "maps") from exc
    return {str(k): str(v) for k, v in rows}


def srs_definition(conn: sqlite3.Connection, srs_id: int, source: str = "<gpkg>") -> str | None:
    """gpkg_spatial_ref_sys.definition of `srs_id` (None when absent or 'undefined')."""
    with map_database_errors(source):
        row = conn.execute("SELECT definition, organization, organization_coordsys_id FROM gpkg_spatial_ref_sys "
                           "WHERE srs_id = ?", (srs_id,)).fetchone()
    if row is None:
        return None
    definition, org, org_id = row
    if definition and definition != "undefined":
        return str(definition)
    if org and str(org).upper() == "EPSG" and int(org_id) > 0:
        return f"EPSG:{int(org_id)}"
    return None
