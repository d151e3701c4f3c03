"""MissionPlan <-> MISSION_ITEM_INT: frames, altitudes relative to home, ArduPilot home row."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink import mission_items as mi
from droneswarm.missions import MissionCommand, MissionItem, MissionPlan, PlanningError, plan_rtl
from droneswarm.missions.errors import MissionFormatError

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
HOME = np.array([10.0, -5.0, -2.0])  # 2 m above the origin's altitude


def _plan(**kw) -> MissionPlan:
    items = (
        MissionItem.takeoff([10.0, -5.0, -32.0]),
        MissionItem.change_speed(4.0),
        MissionItem.waypoint([110.0, -5.0, -32.0], hold_s=3.0, acceptance_radius_m=2.0),
        MissionItem.loiter([110.0, 95.0, -42.0], hold_s=5.0),
        MissionItem.rtl(),
    )
    return MissionPlan(sysid=4, items=items, origin=ORIGIN, home_m=HOME, **kw)


def test_px4_rows_use_relative_alt_int_frame_and_altitude_above_home() -> None:
    rows = _plan().to_mission_items("px4")
    assert [r.command for r in rows] == [22, 178, 16, 19, 20]
    assert [r.seq for r in rows] == list(range(5))
    assert rows[0].current == 1 and all(r.current == 0 for r in rows[1:])
    wp = rows[2]
    assert wp.frame == mi.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert wp.z == pytest.approx(30.0)  # -32 in NED is 30 m above a home at -2
    assert rows[3].z == pytest.approx(40.0)
    lat, lon, _ = ORIGIN.to_geodetic(np.array([110.0, -5.0, 0.0]))
    assert (wp.x, wp.y) == (round(lat * 1e7), round(lon * 1e7))
    assert wp.param1 == 3.0 and wp.param2 == 2.0 and math.isnan(wp.param4)
    assert rows[1].frame == mi.MAV_FRAME_MISSION and rows[1].param2 == 4.0
    assert rows[4].frame == mi.MAV_FRAME_MISSION


def test_ardupilot_seq0_is_home_in_frame_0_with_amsl_altitude() -> None:
    px4 = _plan().to_mission_items("px4")
    ap = _plan().to_mission_items("ardupilot")
    assert len(ap) == len(px4) + 1
    home = ap[0]
    assert (home.seq, home.frame, home.command, home.current) == (0, 0, 16, 1)
    lat, lon, alt = ORIGIN.to_geodetic(HOME)
    assert (home.x, home.y) == (round(lat * 1e7), round(lon * 1e7))
    assert home.z == pytest.approx(490.0) and alt == pytest.approx(490.0)
    for a, b in zip(px4, ap[1:], strict=True):
        assert b.seq == a.seq + 1 and b.command == a.command and (b.x, b.y, b.z) == (a.x, a.y, a.z)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_rows_read_back_to_the_same_plan(autopilot) -> None:
    plan = _plan()
    rows = plan.to_mission_items(autopilot)
    home = None if autopilot == "ardupilot" else HOME  # ArduPilot rows carry their home
    back = MissionPlan.from_mission_items(rows, sysid=4, origin=ORIGIN, home_m=home)
    assert back.same_as(plan, tol_m=0.02)
    moved = MissionPlan(
        sysid=4,
        items=plan.items[:2] + (MissionItem.waypoint([111.0, -5, -32]),) + plan.items[3:],
        origin=ORIGIN,
        home_m=HOME,
    )
    assert not back.same_as(moved, tol_m=0.02)


def test_px4_rows_without_home_need_home_m() -> None:
    with pytest.raises(PlanningError, match="home_m is required"):
        MissionPlan.from_mission_items(_plan().to_mission_items("px4"), sysid=4, origin=ORIGIN)


def test_unsupported_command_and_bad_seq_are_named() -> None:
    rows = _plan().to_mission_items("px4")
    bad = [*rows[:2], mi.MissionItemInt(seq=2, frame=2, command=183)]
    with pytest.raises(MissionFormatError, match="mission item 2: command 183"):
        MissionPlan.from_mission_items(bad, sysid=4, origin=ORIGIN, home_m=HOME)
    no_speed = [*rows[:1], mi.MissionItemInt(seq=1, frame=2, command=178, param1=1, param2=-1)]
    with pytest.raises(MissionFormatError, match="mission item 1: CHANGE_SPEED needs speed_mps"):
        MissionPlan.from_mission_items(no_speed, sysid=4, origin=ORIGIN, home_m=HOME)
    with pytest.raises(MissionFormatError, match="seq is 3, expected 2"):
        MissionPlan.from_mission_items([*rows[:2], rows[3]], sysid=4, origin=ORIGIN, home_m=HOME)


def test_path_and_length() -> None:
    plan = _plan()
    # climb 30, fly 100 north, fly 100 east while climbing 10, return level, descend 40.
    expected = 30 + 100 + math.hypot(100, 10) + math.hypot(100, 100) + 40
    assert plan.path_length_m() == pytest.approx(expected)
    assert plan.waypoints_m().shape == (3, 3)
    path = plan.path_m()
    assert np.allclose(path[0], HOME) and np.allclose(path[-1], HOME)
    # climb at the default 5 m/s before CHANGE_SPEED, the rest at 4 m/s, 3 s + 5 s of holds
    assert plan.duration_s(5.0) == pytest.approx(30 / 5 + (expected - 30) / 4 + 8.0)
    airborne = _plan(start_m=[10.0, -5.0, -32.0])  # already at take-off altitude
    assert airborne.path_length_m() == pytest.approx(expected - 30)


def test_bad_items_are_refused_with_the_field_named() -> None:
    with pytest.raises(PlanningError, match="WAYPOINT needs a position_m"):
        MissionItem(MissionCommand.WAYPOINT)
    with pytest.raises(PlanningError, match="RTL takes no position_m"):
        MissionItem(MissionCommand.RTL, np.zeros(3))
    with pytest.raises(PlanningError, match="position_m must be a finite"):
        MissionItem.waypoint([1.0, 2.0])
    with pytest.raises(PlanningError, match="speed_mps belongs to CHANGE_SPEED"):
        MissionItem(MissionCommand.WAYPOINT, np.zeros(3), speed_mps=3.0)
    with pytest.raises(PlanningError, match="not a supported MAV_CMD"):
        MissionItem(183)  # type: ignore[arg-type]
    with pytest.raises(PlanningError, match="autopilot must be one of"):
        _plan().to_mission_items("inav")  # type: ignore[arg-type]


def test_plans_are_immutable() -> None:
    plan = _plan()
    with pytest.raises(ValueError):
        plan.home_m[0] = 1.0
    with pytest.raises(ValueError):
        plan.items[2].position_m[0] = 1.0  # type: ignore[index]


def test_plan_rtl_returns_each_drone_to_launch() -> None:
    homes = {2: [0.0, 0.0, 0.0], 5: [10.0, 10.0, -3.0]}
    plans = plan_rtl(homes, ORIGIN, starts_m={5: [100.0, 10.0, -33.0]})
    assert sorted(plans) == [2, 5]
    assert [it.command for it in plans[5].items] == [MissionCommand.RTL]
    assert np.allclose(plans[5].path_m()[-1], homes[5])
    assert plans[5].path_length_m() == pytest.approx(90.0 + 30.0)
    rows = plans[5].to_mission_items("ardupilot")
    assert [(r.seq, r.command, r.frame) for r in rows] == [(0, 16, 0), (1, 20, 2)]


_coord = st.floats(-5000.0, 5000.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(
    home=st.tuples(_coord, _coord, st.floats(-300.0, 300.0)),
    wps=st.lists(st.tuples(_coord, _coord, st.floats(1.0, 400.0)), min_size=1, max_size=6),
    hold=st.floats(0.0, 600.0),
    autopilot=st.sampled_from(["px4", "ardupilot"]),
)
def test_any_plan_survives_the_row_round_trip(home, wps, hold, autopilot) -> None:
    h = np.array(home)
    items = (
        MissionItem.takeoff([h[0], h[1], h[2] - 20.0]),
        *(MissionItem.waypoint([n, e, h[2] - a], hold_s=hold) for n, e, a in wps),
        MissionItem.land([wps[-1][0], wps[-1][1], h[2]]),
    )
    plan = MissionPlan(sysid=9, items=items, origin=ORIGIN, home_m=h)
    rows = plan.to_mission_items(autopilot)
    back = MissionPlan.from_mission_items(
        rows, sysid=9, origin=ORIGIN, home_m=None if autopilot == "ardupilot" else h
    )
    assert back.same_as(plan, tol_m=0.02)  # degE7 is ~1.1 cm of latitude
