"""Validation: each rule is caught with a message naming drone, item and rule; a good plan
passes, and only a passing validation yields something uploadable."""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.missions import (
    BatteryModel,
    MissionItem,
    MissionPlan,
    MissionValidationError,
    SafetyRules,
    UploadablePlans,
    check_plans,
    validate_plans,
)
from droneswarm.world import DroneEstimate

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
FENCE = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]])


def _plan(sysid: int, home, waypoints, alt_m: float = 20.0, speed_mps: float | None = None):
    h = np.asarray(home, dtype=float)
    items = [MissionItem.takeoff([h[0], h[1], h[2] - alt_m])]
    if speed_mps is not None:
        items.append(MissionItem.change_speed(speed_mps))
    items += [MissionItem.waypoint([n, e, h[2] - a]) for n, e, a in waypoints]
    items.append(MissionItem.rtl())
    return MissionPlan(sysid=sysid, items=tuple(items), origin=ORIGIN, home_m=h)


def _drone(sysid: int, battery_pct: float) -> DroneEstimate:
    return DroneEstimate(
        sysid=sysid,
        time_us=0,
        position_m=np.zeros(3),
        yaw_rad=0.0,
        world_from_local=np.eye(4),
        frame_known=True,
        battery_pct=battery_pct,
        mode="HOLD",
        armed=False,
        link_ok=True,
    )


GOOD = {
    1: _plan(1, [5, 5, 0], [(90, 5, 20), (90, 30, 20)]),
    2: _plan(2, [5, 95, 0], [(90, 95, 20), (90, 70, 20)]),
}
RULES = SafetyRules(
    geofence_ned_m=FENCE,
    min_alt_m=5.0,
    max_alt_m=60.0,
    min_separation_m=10.0,
    battery=BatteryModel(pct_per_km=20.0, reserve_pct=25.0),
)


def test_a_good_plan_passes_and_is_uploadable() -> None:
    report = validate_plans(GOOD, RULES, {1: _drone(1, 90), 2: _drone(2, 90)})
    assert report.ok, report.messages()
    cleared = check_plans(GOOD, RULES)
    assert isinstance(cleared, UploadablePlans)
    assert cleared.sysids == [1, 2]
    rows = cleared.items_for(1, "ardupilot")
    assert [r.command for r in rows] == [r.command for r in GOOD[1].to_mission_items("ardupilot")]


def test_outside_geofence_names_drone_item_and_distance() -> None:
    plans = {**GOOD, 3: _plan(3, [50, 50, 0], [(112.4, 50, 20)])}
    report = validate_plans(plans, RULES)
    assert report.messages() == ["drone 3 item 1: outside geofence by 12.4 m"]
    assert report.violations[0].rule == "geofence" and report.violations[0].item_index == 1
    with pytest.raises(MissionValidationError, match="drone 3 item 1: outside geofence by 12.4 m"):
        check_plans(plans, RULES)


def test_leg_leaving_a_concave_fence_is_caught() -> None:
    u_shape = [[0, 0], [100, 0], [100, 100], [0, 100], [0, 70], [80, 70], [80, 30], [0, 30]]
    rules = SafetyRules(geofence_ned_m=u_shape)
    plans = {1: _plan(1, [50, 10, 0], [(10, 10, 20), (10, 90, 20)])}
    assert validate_plans(plans, rules).messages() == [
        "drone 1 item 2: leg to it leaves the geofence",
        "drone 1 item 3: leg to it leaves the geofence",  # RTL flies straight back home
    ]


def test_home_outside_geofence() -> None:
    plans = {1: _plan(1, [-7, 50, 0], [(50, 50, 20)])}
    msgs = validate_plans(plans, SafetyRules(geofence_ned_m=FENCE)).messages()
    assert msgs[0] == "drone 1 home: outside geofence by 7.0 m"


def test_altitude_limits() -> None:
    plans = {1: _plan(1, [5, 5, 0], [(50, 5, 3), (50, 50, 75)])}
    msgs = validate_plans(plans, SafetyRules(min_alt_m=5.0, max_alt_m=60.0)).messages()
    assert msgs == [
        "drone 1 item 1: altitude 3.0 m below min_alt_m 5 m",
        "drone 1 item 2: altitude 75.0 m above max_alt_m 60 m",
    ]


def test_altitude_is_relative_to_each_home() -> None:
    plans = {1: _plan(1, [5, 5, -40.0], [(50, 5, 30)])}  # home 40 m up a hill
    assert validate_plans(plans, SafetyRules(max_alt_m=60.0)).ok


def test_crossing_paths_violate_separation_unless_layered() -> None:
    crossing = {
        1: _plan(1, [0, 50, 0], [(100, 50, 20)]),
        2: _plan(2, [50, 0, 0], [(50, 100, 20)]),
    }
    rules = SafetyRules(min_separation_m=10.0)
    report = validate_plans(crossing, rules)
    assert [v.rule for v in report.violations] == ["separation"]
    assert report.messages()[0].startswith("drone 1 item 1: 0.0 m from drone 2 item 1 (paths)")
    layered = {1: crossing[1], 2: _plan(2, [50, 0, 0], [(50, 100, 35)], alt_m=35.0)}
    assert validate_plans(layered, rules).ok


def test_timed_separation_allows_crossing_at_different_times() -> None:
    # Drone 2 goes the long way round first, so it reaches the crossing long after drone 1.
    plans = {
        1: _plan(1, [0, 50, 0], [(100, 50, 20)], speed_mps=10.0),
        2: _plan(2, [50, 0, 0], [(50, -300, 20), (50, 0, 20), (50, 100, 20)], speed_mps=10.0),
    }
    assert not validate_plans(plans, SafetyRules(min_separation_m=10.0)).ok
    assert validate_plans(plans, SafetyRules(min_separation_m=10.0, separation="timed")).ok
    # Same departure time and speed: they meet in the middle.
    meet = {1: plans[1], 2: _plan(2, [50, 0, 0], [(50, 100, 20)], speed_mps=10.0)}
    msgs = validate_plans(meet, SafetyRules(min_separation_m=10.0, separation="timed")).messages()
    assert len(msgs) == 1 and msgs[0].startswith("drone 1 item 2: 0.0 m from drone 2 item 2")
    assert "(at t=9.0 s)" in msgs[0]  # 20 m climb at 5 m/s (default speed), then 50 m at 10


def test_battery_range_names_the_item_where_the_reserve_is_reached() -> None:
    # 5 legs of 1 km: 20 %/km from 90 % with a 25 % reserve leaves 65 %: item 4 is too far.
    wps = [(1000.0 * (k + 1), 0.0, 20) for k in range(5)]
    plans = {4: _plan(4, [0, 0, 0], wps)}
    rules = SafetyRules(battery=BatteryModel(pct_per_km=20.0, reserve_pct=25.0))
    msgs = validate_plans(plans, rules, {4: _drone(4, 90.0)}).messages()
    assert len(msgs) == 1
    assert msgs[0].startswith("drone 4 item 4: battery would fall below the 25% reserve")
    assert "90.0% available" in msgs[0]
    assert validate_plans({4: _plan(4, [0, 0, 0], wps[:1])}, rules, {4: _drone(4, 90.0)}).ok


def test_battery_model_from_wh() -> None:
    model = BatteryModel.from_wh(cruise_wh_per_km=15.0, capacity_wh=100.0, hover_w=300.0)
    assert model.pct_per_km == pytest.approx(15.0)
    assert model.used_pct(2000.0, 60.0) == pytest.approx(30.0 + 5.0)


def test_failed_validation_gives_nothing_uploadable() -> None:
    bad = {1: _plan(1, [5, 5, 0], [(150, 5, 20)])}
    report = validate_plans(bad, RULES)
    with pytest.raises(MissionValidationError) as e:
        report.uploadable()
    assert e.value.violations == report.violations
    with pytest.raises(TypeError):
        UploadablePlans(bad, RULES, object())


def test_every_broken_rule_is_listed() -> None:
    bad = {7: _plan(7, [5, 5, 0], [(150, 5, 80)])}
    with pytest.raises(MissionValidationError) as e:
        check_plans(bad, RULES)
    rules = sorted({v.rule for v in e.value.violations})  # type: ignore[attr-defined]
    assert rules == ["altitude", "geofence"]
    assert str(e.value).startswith("2 mission rule violations: drone 7 item 1: altitude 80.0 m")


def test_plan_keyed_under_the_wrong_sysid() -> None:
    report = validate_plans({2: GOOD[1]}, SafetyRules())
    assert report.messages() == ["drone 2: plan is for drone 1"]


def test_points_on_the_fence_line_count_as_inside() -> None:
    plans = {1: _plan(1, [0, 50, 0], [(100, 50, 20), (100, 100, 20)])}
    assert validate_plans(plans, SafetyRules(geofence_ned_m=FENCE)).ok
