"""Missions as ArduPilot stores them, against ArduCopter SITL: readiness refused with the
reason at boot, then waited for; odd values uploaded and verified under ArduPilot's
storage rules; a .waypoints file we wrote, loaded as MAVProxy's `wp load` loads it, goes
up and comes back equal; three vehicles at different places give homes from
HOME_POSITION that a field-derived geofence contains, or names when it cannot."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math

import numpy as np
import pytest
from ardupilot_sitl import ArduPilotSitl

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.mission_compare import first_difference
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.readiness import ReadinessError, wait_ready
from droneswarm.mavlink.transport import open_link
from droneswarm.missions import SafetyRules, SurveyConfig, check_plans, plan_survey
from droneswarm.missions.fence import FenceError, fence_from_field
from droneswarm.missions.field import load_field
from droneswarm.missions.formats import export_plans, read_plan

CFG = AdapterConfig(connect_timeout_s=15.0, heartbeat_timeout_s=5.0)
# (MAV_CMD, has a position): what ArduCopter accepts beyond the planners' commands
OTHER_COMMANDS = [
    (17, True), (18, True), (19, True), (21, True), (31, True), (82, True), (93, False),
    (94, True), (112, False), (115, False), (179, True), (181, False), (183, False),
    (184, False), (189, True), (195, True), (197, False), (201, True), (203, False),
    (205, False), (206, False), (207, False), (208, False), (211, False), (218, False),
    (222, False),
]  # fmt: skip
READY_TIMEOUT_S = 40.0


def odd_items(lat_e7: int, lon_e7: int) -> list[MissionItemInt]:
    """Values ArduPilot stores differently from how they are sent (see mission_compare)."""
    nan = math.nan
    return [
        MissionItemInt(0, 6, 22, param4=nan, x=lat_e7, y=lon_e7, z=10.0),
        MissionItemInt(1, 6, 16, param1=2.5, param2=2.0, param3=1.0, param4=nan,
                       x=lat_e7 + 1000, y=lon_e7 + 1000, z=12.345),
        MissionItemInt(2, 2, 178, param1=1, param2=4.5, param3=-1),
        MissionItemInt(3, 3, 16, param4=45.0, x=lat_e7 + 2000, y=lon_e7 - 1000, z=15.0),
        MissionItemInt(4, 6, 19, param1=3.7, param3=5.0, x=lat_e7, y=lon_e7 + 2000, z=9.99),
        MissionItemInt(5, 0, 16, x=lat_e7, y=lon_e7, z=600.123),
        MissionItemInt(6, 2, 20),
    ]  # fmt: skip


@pytest.mark.timeout(60)
async def test_readiness_then_odd_values_then_a_file_we_wrote(ardupilot_sitl, tmp_path) -> None:  # type: ignore[no-untyped-def]
    sitl: ArduPilotSitl = ardupilot_sitl(1)
    v = sitl.vehicles[0]
    async with open_link(v.url) as link, DroneAdapter(link, v.sysid, config=CFG) as drone:
        # 1. right after boot it is not ready, and the error says why
        with pytest.raises(ReadinessError) as info:
            await wait_ready(drone, timeout_s=0.3)
        assert "ekf" in info.value.readiness.missing
        assert "not ready after" in str(info.value) and "ekf: " in str(info.value)
        lines: list[str] = []
        await wait_ready(
            drone, timeout_s=READY_TIMEOUT_S, on_progress=lambda r: lines.append(r.line())
        )
        assert lines[-1].startswith("sysid 1: ready after")
        home = drone.state.home
        assert home is not None and home[0] == pytest.approx(v.home[0], abs=1e-5)

        # 2. odd values: verified under ArduPilot's storage rules, and each rule is real
        items = odd_items(round(home[0] * 1e7), round(home[1] * 1e7))
        res = await drone.upload_and_verify(items)
        assert res.verified and res.count == len(items) + 1
        back = await drone.download_mission()
        assert [b.frame for b in back] == [3, 3, 0, 3, 3, 0, 0]  # _INT dropped, no-position 0
        assert back[1].param1 == 2.0 and back[1].z == pytest.approx(12.34, abs=1e-4)
        assert back[4].param1 == 3.0 and back[4].param3 == 1.0
        assert [b.same_as(a) for a, b in zip(items, back, strict=True)].count(False) >= 4
        assert all(
            first_difference(a, b, drone.profile) is None for a, b in zip(items, back, strict=True)
        )
        # ...and a mission that is really different is caught
        wrong = dataclasses.replace(back[3], z=back[3].z + 0.5)
        assert first_difference(items[3], wrong, drone.profile) is not None
        # every other command ArduCopter takes, with fractional params, verifies too
        lat, lon = round(home[0] * 1e7), round(home[1] * 1e7)
        for cmd, pos in OTHER_COMMANDS:
            it = MissionItemInt(0, 6 if pos else 2, cmd, param1=3.4, param2=2.6, param3=3.4,
                                param4=4.9, x=lat + 100 if pos else 0,
                                y=lon + 100 if pos else 0, z=12.345 if pos else 0.0)  # fmt: skip
            assert (await drone.upload_and_verify([it])).verified, cmd

        # 3. a file we wrote: export, load as MAVProxy does (pymavlink's MAVWPLoader)
        from pymavlink import mavwp

        origin = GeoOrigin(*home)
        field = np.array([[10.0, -10.0], [40.0, -10.0], [40.0, 20.0], [10.0, 20.0]])
        plans = plan_survey(field, {v.sysid: np.zeros(3)}, origin,
                            SurveyConfig(alt_m=15.0, speed_mps=6.0)).plans  # fmt: skip
        fence = fence_from_field(field, {v.sysid: np.zeros(3)}, margin_m=15.0)
        cleared = check_plans(plans, SafetyRules(geofence_ned_m=fence.polygon_ned_m))
        files = export_plans(tmp_path / "plans", cleared.plans, {v.sysid: "ardupilot"},
                             geofence_ned_m=fence.polygon_ned_m)  # fmt: skip
        assert (
            json.loads((tmp_path / "plans" / "drone_1.plan").read_text())["mission"]["firmwareType"]
            == 3
        )  # MAV_AUTOPILOT_ARDUPILOTMEGA
        wpl = next(p for p in files if p.suffix == ".waypoints")
        loader = mavwp.MAVWPLoader()
        n = loader.load(str(wpl))
        rows = [loader.wp(k) for k in range(n)]
        assert (rows[0].seq, rows[0].frame, rows[0].command) == (0, 0, 16)  # home
        ours = [
            MissionItemInt(w.seq - 1, w.frame, w.command, 0, w.autocontinue, w.param1, w.param2,
                           w.param3, w.param4, round(w.x * 1e7), round(w.y * 1e7), w.z)
            for w in rows[1:]
        ]  # fmt: skip
        res = await drone.upload_and_verify(ours)
        assert res.verified
        assert read_plan(tmp_path / "plans" / "drone_1.plan").autopilot == "ardupilot"


# longer than the 60 s default: three SITL instances boot and get ready on 2 cores
@pytest.mark.timeout(120)
async def test_three_vehicles_homes_fence_and_upload(ardupilot_sitl, tmp_path) -> None:  # type: ignore[no-untyped-def]
    sitl: ArduPilotSitl = ardupilot_sitl(3, spacing_m=25.0)
    async with contextlib.AsyncExitStack() as stack:
        drones = []
        for v in sitl.vehicles:
            link = await stack.enter_async_context(open_link(v.url))
            drones.append(await stack.enter_async_context(DroneAdapter(link, v.sysid, config=CFG)))
        ready = await asyncio.gather(*(wait_ready(d, timeout_s=READY_TIMEOUT_S) for d in drones))
        assert all(r.ready for r in ready)
        homes_deg = {d.sysid: d.state.home for d in drones}
        assert all(h is not None for h in homes_deg.values())
        # homes from HOME_POSITION are where the vehicles are: 25 m apart, eastwards
        origin = GeoOrigin(*homes_deg[1])  # type: ignore[misc]
        homes = {s: origin.to_ned(*h) for s, h in homes_deg.items()}  # type: ignore[misc]
        assert [round(float(homes[s][1])) for s in (1, 2, 3)] == [0, 25, 50]
        assert all(abs(float(homes[s][0])) < 1.0 for s in homes)

        # a field drawn in a map tool (GeoJSON, [lon, lat]) beside the homes
        field_ne = np.array([[15.0, -10.0], [60.0, -10.0], [60.0, 60.0], [15.0, 60.0]])
        ring = [
            [lon, lat]
            for lat, lon, _ in (origin.to_geodetic(np.array([n, e, 0.0])) for n, e in field_ne)
        ]
        path = tmp_path / "field.geojson"
        path.write_text(
            json.dumps(
                {
                    "type": "Feature",
                    "geometry": {"type": "Polygon", "coordinates": [ring + ring[:1]]},
                }
            )
        )
        field = load_field(path).to_ned(origin)
        assert field == pytest.approx(field_ne, abs=1e-3)
        with pytest.raises(
            FenceError, match=r"drone 1 home is .* m outside.*drone 2 home.*drone 3 home"
        ):
            fence_from_field(field, homes, margin_m=5.0)  # homes are 15 m south of the field
        fence = fence_from_field(field, homes, margin_m=20.0)
        assert min(fence.home_inside_m.values()) >= 2.0
        plans = plan_survey(
            field, homes, origin, SurveyConfig(alt_m=15.0, speed_mps=6.0, alt_step_m=3.0)
        ).plans
        cleared = check_plans(
            plans, SafetyRules(geofence_ned_m=fence.polygon_ned_m, min_separation_m=3.0)
        )
        results = await asyncio.gather(
            *(d.upload_and_verify(cleared.items_for(d.sysid, "px4")) for d in drones)
        )
        assert all(r.verified for r in results)
    assert sitl.alive() == [True, True, True]
