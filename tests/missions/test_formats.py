""".plan and WPL write -> read round trips, GeoJSON shape, and clear errors on bad files."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.missions import MissionFormatError, MissionItem, MissionPlan, mission_differences
from droneswarm.missions.formats import (
    export_plans,
    format_wpl,
    parse_wpl,
    plans_to_geojson,
    read_plan,
    read_plan_as_mission,
    read_wpl,
    wpl_rows,
    write_geojson,
    write_plan,
    write_wpl,
)

ORIGIN = GeoOrigin(-35.363261, 149.165230, 584.0)
HOME = np.array([-4.0, 7.0, -0.5])


def _plan(sysid: int = 2) -> MissionPlan:
    items = (
        MissionItem.takeoff([-4.0, 7.0, -25.5]),
        MissionItem.change_speed(5.0),
        MissionItem.waypoint([60.0, 7.0, -25.5], hold_s=1.0, acceptance_radius_m=2.0),
        MissionItem.loiter([60.0, 70.0, -30.5], hold_s=4.0),
        MissionItem.land(),
    )
    return MissionPlan(sysid=sysid, items=items, origin=ORIGIN, home_m=HOME)


def _same_rows(a: list[MissionItemInt], b: list[MissionItemInt]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.same_as(y), f"{x} != {y}"
        assert x.current == y.current


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_plan_file_round_trip(tmp_path, autopilot) -> None:
    plan = _plan()
    path = write_plan(
        tmp_path / "m.plan", plan, autopilot, geofence_ned_m=[[-50, -50], [200, -50], [200, 200]]
    )
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == {"px4": 12, "ardupilot": 3}[autopilot]
    assert {"vehicleType", "cruiseSpeed", "hoverSpeed", "plannedHomePosition"} <= set(m)
    assert len(m["items"]) == len(plan.items)  # ArduPilot's home row is plannedHomePosition
    wp = m["items"][2]
    assert wp["type"] == "SimpleItem" and wp["frame"] == 3 and wp["AltitudeMode"] == 1
    assert wp["params"][3] is None and wp["Altitude"] == pytest.approx(25.0)
    assert {"autoContinue", "command", "doJumpId", "params", "AMSLAltAboveTerrain"} <= set(wp)
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2
    assert len(doc["geoFence"]["polygons"][0]["polygon"]) == 3
    back = read_plan(path)
    assert back.autopilot == autopilot
    _same_rows(plan.to_mission_items(autopilot), back.items)
    assert read_plan_as_mission(path, sysid=2, origin=ORIGIN).same_as(plan, tol_m=0.02)


def _nan_to_zero(rows: list[MissionItemInt]) -> list[MissionItemInt]:
    """What a WPL file keeps of rows: NaN ("unchanged") params are written as 0."""
    z = lambda v: 0.0 if math.isnan(v) else v  # noqa: E731
    return [
        dataclasses.replace(r, param1=z(r.param1), param2=z(r.param2), param3=z(r.param3),
                            param4=z(r.param4))
        for r in rows
    ]  # fmt: skip


def test_wpl_round_trip(tmp_path) -> None:
    rows = wpl_rows(_plan())
    path = write_wpl(tmp_path / "m.waypoints", rows)
    lines = path.read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    assert all(len(line.split("\t")) == 12 for line in lines[1:])
    assert lines[1].split("\t")[:4] == ["0", "1", "0", "16"]  # seq 0 is home
    assert sum(line.split("\t")[1] == "1" for line in lines[1:]) == 1  # only home is current
    assert "nan" not in path.read_text()
    _same_rows(_nan_to_zero(rows), read_wpl(path))


def test_wpl_loads_in_mavproxy_loader(tmp_path) -> None:
    """MAVProxy's `wp load` reads files with pymavlink's MAVWPLoader: it takes ours, with
    home at seq 0 and every row as we wrote it."""
    from pymavlink import mavwp

    rows = wpl_rows(_plan())
    path = write_wpl(tmp_path / "m.waypoints", rows)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(rows)
    w0 = loader.wp(0)
    assert (w0.seq, w0.frame, w0.command) == (0, 0, 16)  # home
    assert (w0.x, w0.y) == pytest.approx((rows[0].x / 1e7, rows[0].y / 1e7))
    for k, r in enumerate(_nan_to_zero(rows)):
        w = loader.wp(k)
        assert (w.seq, w.frame, w.command, w.autocontinue) == (k, r.frame, r.command, 1)
        assert [w.param1, w.param2, w.param3, w.param4] == pytest.approx(
            [r.param1, r.param2, r.param3, r.param4]
        )
        assert w.z == pytest.approx(r.z)


_row = st.builds(
    MissionItemInt,
    seq=st.just(0),
    frame=st.sampled_from([0, 2, 3, 6]),
    command=st.sampled_from([16, 19, 20, 21, 22, 178]),
    current=st.integers(0, 1),
    autocontinue=st.integers(0, 1),
    param1=st.floats(-1e4, 1e4, allow_nan=False),
    param2=st.floats(-1e4, 1e4, allow_nan=False),
    param3=st.floats(-1e4, 1e4, allow_nan=False),
    param4=st.one_of(st.just(float("nan")), st.floats(-360, 360)),
    x=st.integers(-900_000_000, 900_000_000),
    y=st.integers(-1_800_000_000, 1_800_000_000),
    z=st.floats(-500, 10_000, allow_nan=False),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_row, min_size=1, max_size=8))
def test_wpl_round_trip_any_rows(rows) -> None:
    rows = [dataclasses.replace(r, seq=i) for i, r in enumerate(rows)]
    _same_rows(_nan_to_zero(rows), parse_wpl(format_wpl(rows)))


def test_geojson_has_a_path_per_drone_and_a_point_per_item(tmp_path) -> None:
    plans = {2: _plan(2), 3: _plan(3)}
    doc = json.loads(write_geojson(tmp_path / "m.geojson", plans).read_text())
    assert doc == plans_to_geojson(plans)
    assert doc["type"] == "FeatureCollection"
    lines = [f for f in doc["features"] if f["geometry"]["type"] == "LineString"]
    points = [f for f in doc["features"] if f["geometry"]["type"] == "Point"]
    assert [f["properties"]["sysid"] for f in lines] == [2, 3]
    assert len(points) == 2 * 3  # takeoff, waypoint, loiter have positions
    p = points[1]["properties"]
    assert p["command"] == "WAYPOINT" and p["command_id"] == 16 and p["alt_m"] == pytest.approx(25)
    lon, lat = points[1]["geometry"]["coordinates"]
    assert lat == pytest.approx(ORIGIN.to_geodetic(np.array([60.0, 7.0, 0]))[0], abs=1e-7)
    assert lines[0]["properties"]["length_m"] == pytest.approx(_plan().path_length_m(), abs=0.01)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{\n  "fileType": "Plan",\n  oops\n}', r"m\.plan: not valid JSON \(line 3 col 3\)"),
        ('{"fileType": "Mission", "version": 1}', "fileType"),
        ('{"fileType": "Plan", "version": 2}', "version: must be 1"),
        ('{"fileType": "Plan", "version": 1, "mission": {"version": 1}}', "mission.version"),
        (
            '{"fileType": "Plan", "version": 1, "mission": {"version": 2, "items": ['
            '{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": true}]}}',
            r"mission\.items\[0\]: missing 'params'",
        ),
        (
            '{"fileType": "Plan", "version": 1, "mission": {"version": 2, "items": ['
            '{"type": "ComplexItem"}]}}',
            r"mission\.items\[0\]\.type: 'ComplexItem'",
        ),
        (
            '{"fileType": "Plan", "version": 1, "mission": {"version": 2, "items": ['
            '{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": true, '
            '"params": [0, 0, 0, 0, "north", 1, 2]}]}}',
            r"mission\.items\[0\]\.params",
        ),
        (
            '{"fileType": "Plan", "version": 1, "mission": {"version": 2, "items": [], '
            '"plannedHomePosition": [1, 2]}}',
            "plannedHomePosition",
        ),
    ],
)
def test_bad_plan_files_name_the_file_and_field(tmp_path, text, match) -> None:
    path = tmp_path / "m.plan"
    path.write_text(text)
    with pytest.raises(MissionFormatError, match=match) as e:
        read_plan(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", r"line 1: expected header 'QGC WPL 110'"),
        ("QGC WPL 120\n", r"line 1: expected header"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\n", r"line 2: expected 12 tab-separated fields, got 7"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\tlat\t8.5\t10\t1\n", r"line 2: x 'lat' is not a"),
        ("QGC WPL 110\n0\tyes\t0\t16\t0\t0\t0\t0\t1\t8.5\t10\t1\n", r"line 2: current 'yes'"),
        ("QGC WPL 110\n1\t1\t0\t16\t0\t0\t0\t0\t1\t8.5\t10\t1\n", r"item 0: seq is 1"),
    ],
)
def test_bad_wpl_files_name_the_file_and_line(tmp_path, text, match) -> None:
    path = tmp_path / "m.waypoints"
    path.write_text(text)
    with pytest.raises(MissionFormatError, match=match) as e:
        read_wpl(path)
    assert str(path) in str(e.value)


def test_missing_file_is_a_format_error(tmp_path) -> None:
    with pytest.raises(MissionFormatError, match="absent.plan does not exist"):
        read_plan(tmp_path / "absent.plan")
    bad = tmp_path / "latin1.plan"
    bad.write_bytes(b'{"fileType": "Pl\xe4n"}')
    with pytest.raises(MissionFormatError, match="latin1.plan: not UTF-8 text"):
        read_plan(bad)
    arr = tmp_path / "array.plan"
    arr.write_text("[1, 2]")
    with pytest.raises(MissionFormatError, match="expected a JSON object"):
        read_plan(arr)


def test_export_writes_every_drones_files(tmp_path) -> None:
    plans = {2: _plan(2), 3: _plan(3)}
    paths = export_plans(tmp_path / "run", plans, "ardupilot")
    names = sorted(p.name for p in paths)
    assert names == [
        "drone_2.plan",
        "drone_2.waypoints",
        "drone_3.plan",
        "drone_3.waypoints",
        "plans.geojson",
    ]
    rows = plans[3].to_mission_items("ardupilot")
    wpl = _nan_to_zero(rows)
    assert mission_differences(wpl, read_wpl(tmp_path / "run" / "drone_3.waypoints")) == []
    assert mission_differences(rows, read_plan(tmp_path / "run" / "drone_3.plan").items) == []


def test_mission_differences_names_item_and_field() -> None:
    rows = _plan().to_mission_items("px4")
    changed = list(rows)
    changed[2] = dataclasses.replace(rows[2], z=rows[2].z + 1.5, frame=3)  # 3 is 6's twin
    assert mission_differences(rows, changed) == [f"item 2: z {rows[2].z!r} != {rows[2].z + 1.5!r}"]
    assert mission_differences(rows, rows[:-1]) == ["count: sent 5 items, vehicle has 4"]
