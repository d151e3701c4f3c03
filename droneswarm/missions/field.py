"""The survey field, in lat/lon, from the files people draw fields in.

With real vehicles (`--connect`) the survey area cannot come from a scenario: it is a
polygon drawn in a map tool. `load_field(path)` reads
- GeoJSON (.geojson / .json): a Polygon, a Feature with one, or a FeatureCollection
  holding exactly one Polygon feature (the outer ring; GeoJSON order is [lon, lat]);
- a QGroundControl .plan: its first inclusion geofence polygon, else the polygon of its
  first survey ComplexItem ([lat, lon] order, as QGC writes them).
Anything else is a FieldError naming the file and the part that is wrong.
`Field.to_ned(origin)` gives the (N, 2) north/east polygon the planners use.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.jsonfile import read_json_object
from droneswarm.missions.errors import MissionFormatError
from droneswarm.missions.geometry import polygon_area


class FieldError(MissionFormatError):
    """A field file cannot be read as one polygon; the message names file and part."""


@dataclass(frozen=True)
class Field:
    """A survey field: polygon_deg (N, 2) of (lat, lon), not closed, N >= 3."""

    polygon_deg: np.ndarray
    source: str  # "<file>: <where in it>"

    def to_ned(self, origin: GeoOrigin) -> np.ndarray:
        """(N, 2) (north, east) metres around origin."""
        return np.array(
            [origin.to_ned(lat, lon, origin.alt_m)[:2] for lat, lon in self.polygon_deg]
        )

    def centroid_deg(self) -> tuple[float, float]:
        lat, lon = self.polygon_deg.mean(axis=0)
        return float(lat), float(lon)


def _ring(points: Any, order: str, where: str) -> np.ndarray:
    """A list of 2-number points -> (N, 2) (lat, lon); order "lonlat" or "latlon"."""
    if not isinstance(points, list) or not all(
        isinstance(p, list | tuple)
        and len(p) >= 2
        and all(isinstance(v, int | float) for v in p[:2])
        for p in points
    ):
        raise FieldError(f"{where}: must be a list of [{order[:3]}, {order[3:]}] numbers")
    arr = np.array([[float(p[0]), float(p[1])] for p in points])
    if order == "lonlat":
        arr = arr[:, ::-1]
    if len(arr) > 3 and np.allclose(arr[0], arr[-1], rtol=0.0, atol=1e-9):  # closing point
        arr = arr[:-1]
    if len(arr) < 3:
        raise FieldError(f"{where}: a polygon needs at least 3 distinct points, got {len(arr)}")
    lat_ok = np.abs(arr[:, 0]) <= 90
    if not (np.all(np.isfinite(arr)) and lat_ok.all() and np.all(np.abs(arr[:, 1]) <= 180)):
        raise FieldError(f"{where}: latitude or longitude out of range (is the order swapped?)")
    if abs(polygon_area(arr)) < 1e-14:
        raise FieldError(f"{where}: the polygon has zero area")
    return arr


def _from_geojson(doc: dict[str, Any], name: str) -> Field:
    def polygon_of(geom: Any, where: str) -> np.ndarray:
        if not isinstance(geom, dict) or geom.get("type") not in ("Polygon", "MultiPolygon"):
            got = geom.get("type") if isinstance(geom, dict) else type(geom).__name__
            raise FieldError(f"{name}: {where}: expected a Polygon, got {got!r}")
        coords = geom.get("coordinates")
        if geom["type"] == "MultiPolygon":
            if not isinstance(coords, list) or len(coords) != 1:
                n = len(coords) if isinstance(coords, list) else "no"
                raise FieldError(f"{name}: {where}: a MultiPolygon with {n} polygons (need one)")
            coords = coords[0]
        if not isinstance(coords, list) or not coords:
            raise FieldError(f"{name}: {where}.coordinates: missing")
        return _ring(coords[0], "lonlat", f"{name}: {where}.coordinates[0]")

    kind = doc.get("type")
    if kind == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list):
            raise FieldError(f"{name}: features: missing or not a list")
        polys = [
            (k, f) for k, f in enumerate(feats)
            if isinstance(f, dict) and isinstance(f.get("geometry"), dict)
            and f["geometry"].get("type") in ("Polygon", "MultiPolygon")
        ]  # fmt: skip
        if len(polys) != 1:
            raise FieldError(
                f"{name}: {len(polys)} Polygon features; the field must be exactly one"
            )
        k, f = polys[0]
        return Field(polygon_of(f["geometry"], f"features[{k}].geometry"), f"{name}: features[{k}]")
    if kind == "Feature":
        return Field(polygon_of(doc.get("geometry"), "geometry"), f"{name}: feature")
    if kind in ("Polygon", "MultiPolygon"):
        return Field(polygon_of(doc, "geometry"), f"{name}: polygon")
    raise FieldError(
        f"{name}: type {kind!r} is not a GeoJSON Polygon, Feature or FeatureCollection"
    )


def _from_plan(doc: dict[str, Any], name: str) -> Field:
    fence = doc.get("geoFence") or {}
    for k, poly in enumerate(fence.get("polygons") or []):
        if isinstance(poly, dict) and poly.get("inclusion", True):
            where = f"geoFence.polygons[{k}].polygon"
            return Field(
                _ring(poly.get("polygon"), "latlon", f"{name}: {where}"), f"{name}: {where}"
            )
    items = (doc.get("mission") or {}).get("items") or []
    for k, it in enumerate(items):
        if isinstance(it, dict) and str(it.get("complexItemType", "")).lower() == "survey":
            where = f"mission.items[{k}].polygon"
            return Field(_ring(it.get("polygon"), "latlon", f"{name}: {where}"), f"{name}: {where}")
    raise FieldError(
        f"{name}: no inclusion geofence polygon and no survey item to take the field from"
    )


def load_field(path: str | Path) -> Field:
    """The field polygon of a GeoJSON or QGroundControl .plan file (see the module doc)."""
    p = Path(path)
    doc = read_json_object(p, "field", FieldError)
    if doc.get("fileType") == "Plan":
        return _from_plan(doc, str(p))
    return _from_geojson(doc, str(p))
