"""Flight behaviour: mission execution, GPS-denied frames, RTL, failsafe, determinism."""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import numpy as np
import pytest

from sitl.fleet import SimFleet
from sitl.scenario import Scenario, default_scenario_path, load_scenario, scenario_path

NAN = float("nan")


def _tiny(**vehicle: Any) -> Scenario:
    d = copy.deepcopy(json.loads(scenario_path("tiny").read_text()))
    d["vehicles"] = d["vehicles"][:1]
    d["vehicles"][0].update(vehicle)
    return load_scenario(d)


def _global_item(
    m: Any,
    fleet: SimFleet,
    seq: int,
    cmd: int,
    ned: tuple[float, float],
    alt_m: float,
    p1: float = 0.0,
    p2: float = 0.0,
) -> Any:
    lat, lon, _ = fleet.truth.origin.to_geodetic(np.array([ned[0], ned[1], 0.0]))
    return m.MAVLink_mission_item_int_message(
        1, 1, seq, 6, cmd, 0, 1, p1, p2, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), alt_m, 0
    )


async def test_mission_items_are_flown_in_order(make_gcs: Any) -> None:
    async with SimFleet(_tiny(), speedup=0, base_port=0) as fleet:
        g = await make_gcs(fleet.ports[1])
        m = g.m
        items = [
            m.MAVLink_mission_item_int_message(1, 1, 0, 6, 22, 0, 1, 0, 0, 0, NAN, 0, 0, 12.0, 0),
            m.MAVLink_mission_item_int_message(1, 1, 1, 2, 178, 0, 1, 1, 8.0, -1, 0, 0, 0, 0, 0),
            _global_item(m, fleet, 2, 16, (30.0, 0.0), 12.0, p1=2.0, p2=1.0),
            _global_item(m, fleet, 3, 19, (30.0, 20.0), 15.0, p1=3.0),
            m.MAVLink_mission_item_int_message(1, 1, 4, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0),
        ]
        assert (await g.upload_mission(items)).type == m.MAV_MISSION_ACCEPTED
        v = fleet.vehicle(1)
        ap = v.autopilot
        assert ap.arm() == 0 and ap.mission_start(None) == 0
        speeds, reached_at = [], {}
        while fleet.sim_time_s < 120 and (ap.armed or not reached_at):
            await fleet.step_until(fleet.sim_time_s + 0.1)
            speeds.append(math.hypot(v.mc.vel[0], v.mc.vel[1]))
            for s in v.reached_log:
                reached_at.setdefault(s, fleet.sim_time_s)
        assert v.reached_log == [0, 1, 2, 3, 4]
        assert 7.0 < max(speeds) <= 8.0 + 1e-6  # DO_CHANGE_SPEED beat the 5 m/s cruise
        assert reached_at[3] - reached_at[2] > 2.0  # the 2 s hold at item 2
        assert not ap.armed and ap.mode == "RTL"  # home, landed, disarmed
        assert np.linalg.norm(fleet.truth.position_world_m(1)[:2]) < 1.0
        msgs = [x for x in g.received if x.get_type() == "MISSION_ITEM_REACHED"]
        assert [x.seq for x in msgs] == [0, 1, 2, 3, 4]


async def test_gps_denied_vehicle_flies_in_its_rotated_frame() -> None:
    async with SimFleet(load_scenario(default_scenario_path()), speedup=0, base_port=0) as f:
        for sysid in (1, 3):
            ap = f.vehicle(sysid).autopilot
            ap.arm()
            ap.takeoff(10.0)
        await f.step_until(8.0)
        for sysid in (1, 3):
            v = f.vehicle(sysid)
            home = v.home_geo
            lat, lon, _ = home.to_geodetic(np.array([20.0, 0.0, 0.0]))  # 20 m north of home
            v.autopilot.goto_local(
                v.autopilot.item_local(6, round(lat * 1e7), round(lon * 1e7), 10.0)
            )
        await f.step_until(25.0)
        p1 = f.truth.position_world_m(1) - np.array(f.scenario.vehicles[0].start_ned_m)
        p3 = f.truth.position_world_m(3) - np.array(f.scenario.vehicles[2].start_ned_m)
        assert np.linalg.norm(p1[:2] - [20.0, 0.0]) < 1.0
        yaw = math.radians(25.0)
        expected = 20.0 * np.array([math.cos(yaw), math.sin(yaw)])
        drift = np.linalg.norm(f.truth.odometry_error_m(3))
        assert np.linalg.norm(p3[:2] - expected) < 1.0 + 2 * drift
        t_wl = f.truth.world_from_local(3)
        assert t_wl.shape == (4, 4)
        assert math.degrees(math.atan2(t_wl[1, 0], t_wl[0, 0])) == pytest.approx(25.0)
        times, traj = f.truth.trajectory(3)
        assert traj.shape == (len(times), 3) and times[-1] >= 24_900_000


async def test_land_rtl_and_battery_failsafe() -> None:
    scen = _tiny(battery={"start_pct": 6.0, "land_pct": 3.0, "drain_pct_per_min": 60.0})
    async with SimFleet(scen, speedup=0, base_port=0) as fleet:
        ap = fleet.vehicle(1).autopilot
        ap.arm()
        ap.takeoff(10.0)
        await fleet.step_until(2.0)
        assert ap.in_air
        await fleet.step_until(6.0)  # 6% - 1%/s: below 3% after ~3 s of flight
        assert ap.mode == "LAND"
        await fleet.step_until(30.0)
        assert not ap.armed and not ap.in_air
    async with SimFleet(_tiny(), speedup=0, base_port=0) as fleet:
        v = fleet.vehicle(1)
        ap = v.autopilot
        assert ap.rtl() != 0  # on the ground: nothing to return from
        ap.arm()
        ap.takeoff(10.0)
        await fleet.step_until(6.0)
        ap.goto_local(np.array([15.0, 15.0, -10.0]))
        await fleet.step_until(15.0)
        assert ap.rtl() == 0
        await fleet.step_until(90.0)
        assert not ap.armed
        assert np.linalg.norm(fleet.truth.position_world_m(1)) < 1.0


async def _scripted_run(seed: int) -> tuple[np.ndarray, list[Any], np.ndarray]:
    async with SimFleet(
        load_scenario(default_scenario_path()), speedup=0, seed=seed, base_port=0
    ) as f:
        await f.step_until(1.0)
        for v in f.vehicles:
            v.autopilot.arm()
            v.autopilot.takeoff(20.0)
        await f.step_until(9.0)
        for v in f.vehicles:
            v.autopilot.goto_local(np.array([40.0, 10.0, -20.0]))
        dets = []
        while f.sim_time_s < 30.0:
            await f.step_until(f.sim_time_s + 0.2)
            dets.extend(
                (d.object_id, d.time_us, tuple(d.position_body_m))
                for v in f.vehicles
                for d in v.detections
            )
        traj = np.vstack([f.truth.trajectory(s)[1] for s in f.sysids])
        drift = np.vstack([f.truth.odometry_error_m(s) for s in f.sysids])
        return traj, dets, drift


async def test_same_seed_same_run_other_seed_other_noise() -> None:
    a = await _scripted_run(7)
    b = await _scripted_run(7)
    c = await _scripted_run(8)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1] and np.array_equal(a[2], b[2])
    assert len(a[1]) > 50
    assert a[1] != c[1] and not np.array_equal(a[2], c[2])


async def test_mission_ending_in_nav_land_lands_there_and_disarms(make_gcs: Any) -> None:
    async with SimFleet(_tiny(), speedup=0, base_port=0) as fleet:
        g = await make_gcs(fleet.ports[1])
        m = g.m
        items = [
            _global_item(m, fleet, 0, 16, (0.0, 15.0), 10.0),  # from the ground: implicit takeoff
            _global_item(m, fleet, 1, 21, (12.0, 15.0), 0.0),
        ]
        assert (await g.upload_mission(items)).type == m.MAV_MISSION_ACCEPTED
        ap = fleet.vehicle(1).autopilot
        ap.arm()
        assert ap.mission_start(None) == 0
        await fleet.step_until(70.0)
        assert fleet.vehicle(1).reached_log == [0, 1]
        assert not ap.armed and not ap.in_air
        assert np.allclose(fleet.truth.position_world_m(1), [12.0, 15.0, 0.0], atol=0.5)


class _Boom(RuntimeError):
    pass


async def test_a_crash_in_the_physics_task_reaches_the_waiters(monkeypatch: Any) -> None:
    fleet = SimFleet(_tiny(), speedup=float("inf"), base_port=0)
    v = fleet.vehicle(1)
    real_step = v.step

    def step(dt_s: float, now_us: int) -> None:
        if now_us > 1_000_000:
            raise _Boom("simulated bug")
        real_step(dt_s, now_us)

    monkeypatch.setattr(v, "step", step)
    with pytest.raises(_Boom):
        async with fleet:
            await fleet.step_until(5.0, timeout_s=10.0)
