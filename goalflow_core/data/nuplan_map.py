"""nuPlan GPKG maps without nuplan-devkit: sqlite3 + shapely + pyproj (navsim_format.md §4).

Layers are read from `<maps_root>/<location>/<version>/map.gpkg` (version from nuplan-maps-v1.0.json), reprojected
from each layer's stored srs to `meta.projectedCoordSystem` (what GPKGMapsDB's `to_crs` does), and indexed with one
STRtree per layer, loaded once per city on first use. Ids are fids as strings; baseline_paths' lane / connector fids
are floats in the file and are matched by their integer value.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from goalflow_core.data import map_types as mt
from goalflow_core.data.gpkg import (
    gpkg_feature_tables,
    map_database_errors,
    missing_feature_tables,
    open_gpkg,
    read_gpkg_attribute_table,
    read_gpkg_layer,
    read_gpkg_meta,
    srs_definition,
)
from goalflow_core.data.map_types import canonical_map_location
from goalflow_core.errors import GoalflowError, MapError, MissingFileError
from goalflow_core.geometry import points_global_to_local

MAPS_JSON_NAME = "nuplan-maps-v1.0.json"
Edges = tuple[tuple[str, ...], tuple[str, ...]]  # (incoming ids, outgoing ids) of a roadblock-graph node
_EMPTY_LINE = LineString()


def normalize_fid(value: Any) -> str | None:
    """A GPKG id as nuPlan's string fid: 12, 12.0 and "12" -> "12"; None / NaN / "" -> None."""
    if value is None:
        return None
    if isinstance(value, float | np.floating):
        if math.isnan(value):
            return None
        return str(int(value)) if float(value).is_integer() else str(value)
    if isinstance(value, int | np.integer):
        return str(int(value))
    text = str(value).strip()
    if not text or text.lower() == "nan":
        return None
    try:
        as_float = float(text)
    except ValueError:
        return text
    return str(int(as_float)) if as_float.is_integer() and "." in text else text


def _fid_key(fid: str) -> tuple[int, float, str]:
    """Sort key for fids: numeric ones in numeric order first, then the rest as text."""
    try:
        return (0, float(fid), fid)
    except ValueError:
        return (1, 0.0, fid)


def _float_or_nan(value: Any) -> float:
    try:
        return float(value) if value is not None else float("nan")
    except (TypeError, ValueError):
        return float("nan")


@dataclass(frozen=True)
class MapLayer:
    """One GPKG layer in the projected CRS.

    Attributes:
        name: GPKG table name.
        fids: N string fids.
        geometries: (N,) object array of shapely geometries, metres in the map's projected CRS.
        attributes: column -> N values.
        tree: STRtree over `geometries`.
    """

    name: str
    fids: list[str]
    geometries: np.ndarray
    attributes: dict[str, list[Any]]
    tree: shapely.STRtree

    def __post_init__(self) -> None:
        object.__setattr__(self, "_row_of", {fid: i for i, fid in enumerate(self.fids)})

    def __len__(self) -> int:
        return len(self.fids)

    def row(self, fid: str) -> int | None:
        return self._row_of.get(fid)  # type: ignore[attr-defined]

    def value(self, column: str, row: int) -> Any:
        values = self.attributes.get(column)
        return None if values is None else values[row]

    def query_box(self, box: Polygon) -> np.ndarray:
        """Sorted row indices of geometries intersecting `box`."""
        return np.sort(self.tree.query(box, predicate="intersects"))


def _empty_layer(name: str) -> MapLayer:
    geoms = np.empty(0, dtype=object)
    return MapLayer(name, [], geoms, {}, shapely.STRtree(geoms))


class CityMap:
    """One city's map, layers loaded lazily and kept (one STRtree each).

    Args:
        path: the map.gpkg.
        location: nuPlan location name.
    """

    def __init__(self, path: Path, location: str) -> None:
        self.path = Path(path)
        self.location = location
        conn = open_gpkg(self.path)
        source = str(self.path)
        try:
            self.meta = read_gpkg_meta(conn, source)
            self.available_layers = gpkg_feature_tables(conn, source)
            # Layers load lazily; a layer whose table is gone would otherwise fail only at the first map query.
            missing = missing_feature_tables(conn, source)
            if missing:
                raise MapError(f"map file {self.path} lists layer {missing[0]!r} but has no such table"
                               f"{f' ({len(missing)} layers missing)' if len(missing) > 1 else ''}; the file is "
                               "damaged, re-download the nuPlan maps")
            with map_database_errors(source):
                has_connectors = self._table_exists(conn, mt.LAYER_LANE_CONNECTORS)
            self._lane_connector_rows = (
                read_gpkg_attribute_table(conn, mt.LAYER_LANE_CONNECTORS, source) if has_connectors else []
            )
        finally:
            conn.close()
        crs_text = self.meta.get("projectedCoordSystem")
        if not crs_text:
            raise MapError(f"map {self.path}: meta has no projectedCoordSystem; cannot reproject to metres")
        import pyproj

        try:
            self.projected_crs = pyproj.CRS.from_user_input(crs_text)
        except pyproj.exceptions.CRSError as exc:
            raise MapError(f"map {self.path}: projectedCoordSystem {crs_text!r} is not a CRS pyproj knows") from exc
        self._layers: dict[str, MapLayer] = {}
        self._lane_connectors = {
            fid: row for row in self._lane_connector_rows if (fid := normalize_fid(row.get("fid"))) is not None
        }
        self._baselines: tuple[dict[str, int], dict[str, int]] | None = None
        self._connector_polygons: dict[str, int] | None = None
        self._roadblock_graph: tuple[dict[str, Edges], dict[str, Edges]] | None = None
        self._interior: tuple[dict[str, list[int]], dict[str, list[str]]] | None = None

    @staticmethod
    def _table_exists(conn: Any, table: str) -> bool:
        query = "SELECT 1 FROM sqlite_master WHERE type='table' AND name=?"
        return conn.execute(query, (table,)).fetchone() is not None

    def layer(self, name: str) -> MapLayer:
        """The layer `name` in the projected CRS (empty when the file lacks it)."""
        if name in self._layers:
            return self._layers[name]
        if name not in self.available_layers:
            layer = _empty_layer(name)
        else:
            conn = open_gpkg(self.path)
            try:
                raw = read_gpkg_layer(conn, name, str(self.path))
                definition = srs_definition(conn, raw.srs_id, str(self.path))
                geometries = self._reproject(raw.geometries, raw.srs_id, definition)
            finally:
                conn.close()
            layer = MapLayer(name, raw.fids, geometries, raw.attributes, shapely.STRtree(geometries))
        self._layers[name] = layer
        return layer

    def _reproject(self, geometries: np.ndarray, srs_id: int, definition: str | None) -> np.ndarray:
        import pyproj

        if definition is None or srs_id in (-1, 0) or len(geometries) == 0:
            return geometries  # undefined srs: coordinates are taken as already projected
        try:
            source = pyproj.CRS.from_user_input(definition)
        except pyproj.exceptions.CRSError as exc:
            raise MapError(f"map {self.path}: srs {srs_id} definition is not a CRS pyproj knows") from exc
        if source == self.projected_crs:
            return geometries
        transformer = pyproj.Transformer.from_crs(source, self.projected_crs, always_xy=True)

        def move(xy: np.ndarray) -> np.ndarray:
            x, y = transformer.transform(xy[:, 0], xy[:, 1])
            return np.column_stack([x, y])

        return np.asarray(shapely.transform(geometries, move), dtype=object)

    # ------------------------------------------------------------------------------------------------ lookups
    def _baseline_rows(self) -> tuple[dict[str, int], dict[str, int]]:
        if self._baselines is None:
            layer = self.layer(mt.LAYER_BASELINE_PATHS)
            lane_rows: dict[str, int] = {}
            connector_rows: dict[str, int] = {}
            for i, (lane_fid, conn_fid) in enumerate(
                zip(layer.attributes.get("lane_fid", [None] * len(layer)),
                    layer.attributes.get("lane_connector_fid", [None] * len(layer)), strict=True)
            ):
                if (lane := normalize_fid(lane_fid)) is not None:
                    lane_rows.setdefault(lane, i)
                if (connector := normalize_fid(conn_fid)) is not None:
                    connector_rows.setdefault(connector, i)
            self._baselines = (lane_rows, connector_rows)
        return self._baselines

    def _connector_polygon_rows(self) -> dict[str, int]:
        """lane_connector_fid -> row of gen_lane_connectors_scaled_width_polygons (built once)."""
        if self._connector_polygons is None:
            layer = self.layer(mt.LAYER_LANE_CONNECTOR_POLYGONS)
            rows: dict[str, int] = {}
            for i, value in enumerate(layer.attributes.get("lane_connector_fid", [None] * len(layer))):
                if (fid := normalize_fid(value)) is not None:
                    rows.setdefault(fid, i)
            self._connector_polygons = rows
        return self._connector_polygons

    def roadblock_graph(self) -> tuple[dict[str, Edges], dict[str, Edges]]:
        """(roadblock fid -> edges, roadblock-connector fid -> edges) over the whole map, built once.

        Edges are (incoming ids, outgoing ids) as nuplan-devkit reads them: a roadblock's incoming edges are the
        lane_group_connectors with `to_lane_group_fid` == it, its outgoing edges those with `from_lane_group_fid`
        == it; a connector's incoming edge is its `from_lane_group_fid`, its outgoing edge its `to_lane_group_fid`.
        """
        if self._roadblock_graph is None:
            incoming: dict[str, list[str]] = {fid: [] for fid in self.layer(mt.LAYER_ROADBLOCKS).fids}
            outgoing: dict[str, list[str]] = {fid: [] for fid in incoming}
            connector_edges: dict[str, Edges] = {}
            connectors = self.layer(mt.LAYER_ROADBLOCK_CONNECTORS)
            for row, fid in enumerate(connectors.fids):
                source = normalize_fid(connectors.value("from_lane_group_fid", row))
                target = normalize_fid(connectors.value("to_lane_group_fid", row))
                connector_edges[fid] = ((source,) if source else (), (target,) if target else ())
                if target in incoming:
                    incoming[target].append(fid)
                if source in outgoing:
                    outgoing[source].append(fid)
            roadblock_edges = {fid: (tuple(sorted(incoming[fid], key=_fid_key)),
                                     tuple(sorted(outgoing[fid], key=_fid_key))) for fid in incoming}
            self._roadblock_graph = (roadblock_edges, connector_edges)
        return self._roadblock_graph

    # ------------------------------------------------------------------------------------------------ query
    def query(
        self, pose_global: np.ndarray, radius: float = 64.0, route_roadblock_ids: Sequence[str] = ()
    ) -> MapPatch:
        """Map objects intersecting the axis-aligned box pose ± radius, in the ego frame of `pose_global` (3,).

        As nuplan-devkit's get_proximal_map_objects and NAVSIM's PDMDrivableMap.from_simulation: roadblocks,
        roadblock connectors, intersections, car parks, crosswalks and walkways whose geometry intersects the box;
        `lanes` are the interior edges of those roadblocks and roadblock connectors (not the lanes that touch the
        box themselves); the drivable area is union(roadblocks, intersections, car parks). NAVSIM queries around the
        ego *centre* (100 m in the metric cache); the caller picks pose and radius.
        """
        pose = np.asarray(pose_global, dtype=np.float64).reshape(3)
        x, y = float(pose[0]), float(pose[1])
        box = shapely.box(x - radius, y - radius, x + radius, y + radius)

        def to_ego(geom: BaseGeometry) -> BaseGeometry:
            return shapely.transform(geom, lambda xy: points_global_to_local(xy, pose))

        def polygons(layer_name: str) -> dict[str, BaseGeometry]:
            layer = self.layer(layer_name)
            return {layer.fids[i]: to_ego(layer.geometries[i]) for i in layer.query_box(box)}

        roadblocks = polygons(mt.LAYER_ROADBLOCKS)
        roadblock_connectors = polygons(mt.LAYER_ROADBLOCK_CONNECTORS)
        intersections = polygons(mt.LAYER_INTERSECTIONS)
        carparks = polygons(mt.LAYER_CARPARKS)
        drivable_parts = [*roadblocks.values(), *intersections.values(), *carparks.values()]
        drivable = shapely.union_all(drivable_parts) if drivable_parts else None
        present = set(roadblocks) | set(roadblock_connectors)
        route = tuple(str(r) for r in route_roadblock_ids if str(r) in present)
        roadblock_graph, connector_graph = self.roadblock_graph()
        # One dict for both kinds: the two tables' fids are taken to be distinct (on a clash the connector wins).
        edges = {fid: roadblock_graph.get(fid, ((), ())) for fid in sorted(roadblocks, key=_fid_key)}
        edges.update({fid: connector_graph.get(fid, ((), ())) for fid in sorted(roadblock_connectors, key=_fid_key)})
        return mt.MapPatch(
            location=self.location,
            radius=float(radius),
            roadblocks=roadblocks,
            roadblock_connectors=roadblock_connectors,
            intersections=intersections,
            carparks=carparks,
            crosswalks=polygons(mt.LAYER_CROSSWALKS),
            walkways=polygons(mt.LAYER_WALKWAYS),
            lanes=tuple(self._lanes_of(list(roadblocks), list(roadblock_connectors), to_ego)),
            drivable_area=drivable,
            route_roadblock_ids=route,
            roadblock_edges=edges,
        )

    def _interior_edges(self) -> tuple[dict[str, list[int]], dict[str, list[str]]]:
        """(roadblock fid -> lanes_polygons rows, roadblock-connector fid -> lane-connector fids), built once.

        nuplan-devkit: a roadblock's interior edges are the lanes with `lane_group_fid` == it, a roadblock
        connector's those lane connectors with `lane_group_connector_fid` == it (in table order).
        """
        if self._interior is None:
            lanes = self.layer(mt.LAYER_LANES)
            lanes_of: dict[str, list[int]] = {}
            for row, value in enumerate(lanes.attributes.get("lane_group_fid", [None] * len(lanes))):
                if (group := normalize_fid(value)) is not None:
                    lanes_of.setdefault(group, []).append(row)
            connectors_of: dict[str, list[str]] = {}
            for fid in sorted(self._lane_connectors, key=_fid_key):
                group = normalize_fid(self._lane_connectors[fid].get("lane_group_connector_fid"))
                if group is not None:
                    connectors_of.setdefault(group, []).append(fid)
            self._interior = (lanes_of, connectors_of)
        return self._interior

    def _lanes_of(self, roadblock_ids: Sequence[str], connector_ids: Sequence[str],
                  to_ego: Any) -> list[mt.LaneElement]:
        """The interior edges of the given roadblocks and roadblock connectors (PDMDrivableMap.from_simulation)."""
        lanes_layer = self.layer(mt.LAYER_LANES)
        baselines = self.layer(mt.LAYER_BASELINE_PATHS)
        lane_baseline, connector_baseline = self._baseline_rows()
        lanes_of, connectors_of = self._interior_edges()

        def baseline(rows: dict[str, int], fid: str) -> LineString:
            row = rows.get(fid)
            return to_ego(baselines.geometries[row]) if row is not None else _EMPTY_LINE

        out: list[mt.LaneElement] = []
        for roadblock_id in roadblock_ids:
            for i in lanes_of.get(roadblock_id, []):
                lane_id = lanes_layer.fids[i]  # devkit's lane id is the fid (lane_fid only mirrors it)
                out.append(
                    mt.LaneElement(
                        id=lane_id,
                        roadblock_id=roadblock_id,
                        polygon=to_ego(lanes_layer.geometries[i]),
                        baseline=baseline(lane_baseline, lane_id),
                        speed_limit_mps=_float_or_nan(lanes_layer.value("speed_limit_mps", i)),
                    )
                )

        polygons_layer = self.layer(mt.LAYER_LANE_CONNECTOR_POLYGONS)
        connector_polygon = self._connector_polygon_rows()
        for connector_group in connector_ids:
            for fid in connectors_of.get(connector_group, []):
                attrs = self._lane_connectors[fid]
                poly_row = connector_polygon.get(fid)
                out.append(
                    mt.LaneElement(
                        id=fid,
                        roadblock_id=connector_group,
                        polygon=to_ego(polygons_layer.geometries[poly_row]) if poly_row is not None else Polygon(),
                        baseline=baseline(connector_baseline, fid),
                        is_connector=True,
                        # nuPlan's naming is from the lane's side: the incoming lane is the one the connector is
                        # entered from, stored as `exit_lane_fid`; the outgoing one is `entry_lane_fid`.
                        incoming_lane_id=normalize_fid(attrs.get("exit_lane_fid")) or "",
                        outgoing_lane_id=normalize_fid(attrs.get("entry_lane_fid")) or "",
                        speed_limit_mps=_float_or_nan(attrs.get("speed_limit_mps")),
                    )
                )
        return out


MapPatch = mt.MapPatch


class MapRepository:
    """Finds and caches CityMaps under a maps root (NUPLAN_MAPS_ROOT layout, §1.4)."""

    def __init__(self, maps_root: Path) -> None:
        self.maps_root = Path(maps_root)
        self._maps: dict[str, CityMap] = {}

    def versions(self) -> dict[str, str]:
        """location -> version from nuplan-maps-v1.0.json ({} when the file is absent)."""
        path = self.maps_root / MAPS_JSON_NAME
        if not path.is_file():
            return {}
        try:
            content = json.loads(path.read_text(encoding="utf-8"))
            return {str(k): str(v["version"]) for k, v in content.items() if isinstance(v, dict) and "version" in v}
        except (ValueError, AttributeError) as exc:
            raise MapError(f"{path} is not valid nuPlan maps metadata ({exc})") from exc

    def locate(self, location: str) -> Path:
        """<maps_root>/<location>/<version>/map.gpkg; MissingFileError / MapError saying what is absent."""
        location = canonical_map_location(location)
        json_path = self.maps_root / MAPS_JSON_NAME
        if not self.maps_root.is_dir():
            raise MissingFileError(
                f"maps root {self.maps_root} does not exist; pass --maps-root or set NUPLAN_MAPS_ROOT"
            )
        if not json_path.is_file():
            raise MissingFileError(f"{json_path} does not exist; the maps root must hold nuPlan's {MAPS_JSON_NAME}")
        versions = self.versions()
        if location not in versions:
            raise MapError(f"{json_path} has no entry for {location!r} (has: {', '.join(sorted(versions)) or 'none'})")
        path = self.maps_root / location / versions[location] / "map.gpkg"
        if not path.is_file():
            raise MissingFileError(f"map file {path} does not exist")
        return path

    def status(self, location: str) -> tuple[bool, str | None]:
        """(map file present, reason if not), without loading the map."""
        try:
            self.locate(location)
        except GoalflowError as err:
            return False, str(err)
        return True, None

    def get(self, location: str) -> CityMap:
        """The city's map (loaded once per repository)."""
        location = canonical_map_location(location)
        if location not in self._maps:
            self._maps[location] = CityMap(self.locate(location), location)
        return self._maps[location]

    def try_get(self, location: str) -> tuple[CityMap | None, str | None]:
        """(map, None) or (None, why it is missing or unreadable)."""
        try:
            return self.get(location), None
        except GoalflowError as err:
            return None, str(err)
