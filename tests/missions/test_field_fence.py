"""Field files (GeoJSON, QGC .plan) and the geofence derived from a field and real homes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.errors import DroneswarmError
from droneswarm.geo import GeoOrigin
from droneswarm.missions.fence import FenceError, fence_from_field
from droneswarm.missions.field import FieldError, load_field
from droneswarm.missions.geometry import contains, distance_to_boundary

ORIGIN = GeoOrigin(-35.363261, 149.165230, 584.0)
SQUARE_NE = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 30.0], [0.0, 30.0]])


def _latlon(ne: np.ndarray) -> list[tuple[float, float]]:
    return [ORIGIN.to_geodetic(np.array([n, e, 0.0]))[:2] for n, e in ne]


def _geojson(tmp_path, doc) -> object:  # type: ignore[no-untyped-def]
    p = tmp_path / "field.geojson"
    p.write_text(json.dumps(doc))
    return p


def test_geojson_polygon_feature_and_collection(tmp_path) -> None:
    ring = [[lon, lat] for lat, lon in _latlon(SQUARE_NE)]
    ring.append(ring[0])  # GeoJSON closes rings
    poly = {"type": "Polygon", "coordinates": [ring]}
    docs = [
        poly,
        {"type": "Feature", "geometry": poly, "properties": {}},
        {"type": "FeatureCollection", "features": [
            {"type": "Feature", "geometry": {"type": "Point", "coordinates": ring[0]}},
            {"type": "Feature", "geometry": poly, "properties": {"name": "field"}},
        ]},
    ]  # fmt: skip
    for doc in docs:
        f = load_field(_geojson(tmp_path, doc))
        assert f.polygon_deg.shape == (4, 2)  # closing point dropped, [lon, lat] -> (lat, lon)
        assert f.to_ned(ORIGIN) == pytest.approx(SQUARE_NE, abs=1e-3)


def test_plan_geofence_then_survey_polygon(tmp_path) -> None:
    latlon = [list(p) for p in _latlon(SQUARE_NE)]
    survey = {"type": "ComplexItem", "complexItemType": "survey", "polygon": latlon}
    plan = {"fileType": "Plan", "version": 1, "mission": {"items": [survey]},
            "geoFence": {"polygons": [], "version": 2}}  # fmt: skip
    p = tmp_path / "f.plan"
    p.write_text(json.dumps(plan))
    f = load_field(p)
    assert "mission.items[0].polygon" in f.source
    assert f.to_ned(ORIGIN) == pytest.approx(SQUARE_NE, abs=1e-3)
    big = [list(q) for q in _latlon(SQUARE_NE * 2)]
    plan["geoFence"]["polygons"] = [{"inclusion": True, "polygon": big, "version": 1}]
    p.write_text(json.dumps(plan))
    f = load_field(p)
    assert "geoFence.polygons[0]" in f.source
    assert f.to_ned(ORIGIN) == pytest.approx(SQUARE_NE * 2, abs=1e-3)


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"type": "Point", "coordinates": [1, 2]}, "not a GeoJSON Polygon"),
        ({"type": "FeatureCollection", "features": []}, "0 Polygon features"),
        ({"type": "Polygon", "coordinates": [[[1, 2], [3, 4]]]}, "at least 3"),
        ({"type": "Polygon", "coordinates": [[[1, 2], [1, 2], [1, 2], [1, 2]]]}, "at least 3|zero"),
        ({"type": "Polygon", "coordinates": [[[149, -35], [149, 95], [150, 95]]]}, "out of range"),
        ({"type": "Polygon", "coordinates": [[["a", 2], [3, 4], [5, 6]]]}, "numbers"),
        ({"type": "MultiPolygon", "coordinates": [[], []]}, "2 polygons"),
        ({"fileType": "Plan", "mission": {"items": []}}, "no inclusion geofence"),
    ],
)
def test_bad_field_files_are_named(tmp_path, doc, match) -> None:
    p = _geojson(tmp_path, doc)
    with pytest.raises(FieldError, match=match) as info:
        load_field(p)
    assert str(p) in str(info.value)
    assert isinstance(info.value, DroneswarmError)


def test_unreadable_field_file(tmp_path) -> None:
    with pytest.raises(FieldError, match="absent.geojson does not exist"):
        load_field(tmp_path / "absent.geojson")
    p = tmp_path / "x.geojson"
    p.write_text("{not json")
    with pytest.raises(FieldError, match=r"not valid JSON \(line 1 col 2\)"):
        load_field(p)


def test_fence_contains_field_with_margin_and_homes() -> None:
    homes = {1: np.array([-5.0, 2.0, 0.0]), 2: np.array([-5.0, 7.0, 0.0])}
    fence = fence_from_field(SQUARE_NE, homes, margin_m=10.0)
    assert contains(fence.polygon_ned_m, SQUARE_NE).all()
    for corner in SQUARE_NE:  # the whole field, plus 10 m, is inside
        assert distance_to_boundary(fence.polygon_ned_m, corner) >= 10.0 - 1e-6
    assert set(fence.home_inside_m) == {1, 2} and min(fence.home_inside_m.values()) >= 2.0
    assert fence.extended_for == ()


def test_home_outside_is_refused_naming_drone_and_distance() -> None:
    homes = {1: np.array([-5.0, 2.0]), 3: np.array([-30.0, 15.0])}  # 30 m south of the field
    with pytest.raises(FenceError, match=r"drone 3 home is 2\d\.\d m outside") as info:
        fence_from_field(SQUARE_NE, homes, margin_m=10.0, home_clearance_m=2.0)
    assert set(info.value.outside) == {3}
    # 30 m from the field edge, fence 10 m out (polygonal circle: a little more), 2 m clearance
    assert 21.0 <= info.value.outside[3] <= 22.0
    grown = fence_from_field(SQUARE_NE, homes, margin_m=10.0, extend_to_homes_m=25.0)
    assert grown.extended_for == (3,)
    assert contains(grown.polygon_ned_m, np.array([[-30.0, 15.0]]))[0]
    assert grown.home_inside_m[3] >= 2.0
    with pytest.raises(FenceError, match="drone 3"):  # too far to extend to
        fence_from_field(SQUARE_NE, homes, margin_m=10.0, extend_to_homes_m=5.0)


_mm = st.integers(-200_000, 200_000).map(lambda v: v / 1000.0)  # field coordinates, mm steps


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    pts=st.lists(st.tuples(_mm, _mm), min_size=3, max_size=10),
    margin=st.integers(0, 50_000).map(lambda v: v / 1000.0),
    home=st.tuples(_mm.map(lambda v: 2 * v), _mm.map(lambda v: 2 * v)),
)
def test_fence_property(pts, margin, home) -> None:
    field = np.array(pts)
    try:
        from scipy.spatial import ConvexHull

        hull = field[ConvexHull(field).vertices]
    except Exception:  # degenerate (collinear) point sets are not fields
        return
    (ax, ay), (bx, by) = hull[1] - hull[0], hull[2] - hull[0]
    if abs(ax * by - ay * bx) < 1.0:
        return
    try:
        fence = fence_from_field(hull, {1: np.array(home)}, margin_m=margin, home_clearance_m=1.0)
    except FenceError as e:
        # refused only if the home is not 1 m inside the field itself (the fence is larger)
        h = np.array(home)
        assert not (contains(hull, h[None, :])[0] and distance_to_boundary(hull, h) >= 1.0 + 1e-6)
        assert e.outside[1] > 0
        return
    poly = fence.polygon_ned_m
    assert contains(poly, np.array([home]))[0]
    assert distance_to_boundary(poly, np.array(home)) >= 1.0 - 1e-6
    for v in hull:  # every field vertex inside, at least margin from the fence line
        assert contains(poly, v[None, :])[0] or distance_to_boundary(poly, v) < 1e-6
        assert distance_to_boundary(poly, v) >= margin - 1e-6
    assert math.isfinite(fence.margin_m)
