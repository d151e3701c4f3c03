"""ArduCopter SITL flown through DroneAdapter, the way ArduPilot users fly it: discover,
streams, readiness from the vehicle, arm, GUIDED take-off, upload + verify, AUTO
mission with MISSION_ITEM_REACHED, RTL and land; then MAVSDK-Python (MissionRaw) flies
the same instance in the same test, for comparison."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import pytest
from ardupilot_sitl import ArduPilotSitl

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.events import MissionProgressEvent
from droneswarm.mavlink.mission_items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
    MissionItemInt,
)
from droneswarm.mavlink.readiness import wait_ready
from droneswarm.mavlink.transport import open_link

CFG = AdapterConfig(connect_timeout_s=15.0, heartbeat_timeout_s=5.0)
READY_TIMEOUT_S = 40.0  # EKF needs ~35-40 s SITL time: ~4 s wall at speed-up 10, 10x margin


def survey_items(home: tuple[float, float, float], alt_m: float = 10.0) -> list[MissionItemInt]:
    """Take off, two waypoints 15 m out (hold 1 s), a speed change, RTL."""
    o = GeoOrigin(*home)
    pts = [o.to_geodetic((15.0, 0.0, -alt_m)), o.to_geodetic((15.0, 15.0, -alt_m))]
    e7 = lambda v: round(v * 1e7)  # noqa: E731
    rel, mis = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_MISSION
    lat, lon = e7(home[0]), e7(home[1])
    return [
        MissionItemInt(0, rel, MAV_CMD_NAV_TAKEOFF, param4=math.nan, x=lat, y=lon, z=alt_m),
        MissionItemInt(1, mis, MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=8.0, param3=-1),
        MissionItemInt(2, rel, MAV_CMD_NAV_WAYPOINT, param1=1.0, param2=2.0, param4=math.nan,
                       x=e7(pts[0][0]), y=e7(pts[0][1]), z=alt_m + 0.005),
        MissionItemInt(3, rel, MAV_CMD_NAV_WAYPOINT, param4=math.nan,
                       x=e7(pts[1][0]), y=e7(pts[1][1]), z=alt_m),
        MissionItemInt(4, mis, MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]  # fmt: skip


async def fly_with_droneswarm(url: str, sysid: int) -> dict[str, Any]:
    """The whole flight through the library; returns what was seen, for the asserts."""
    seen: dict[str, Any] = {"types": set(), "progress": []}
    async with open_link(url) as link, DroneAdapter(link, sysid, config=CFG) as drone:
        unlisten = link.listen(sysid, lambda m, _t: seen["types"].add(m.get_type()))
        seen["profile"] = drone.profile.name
        await asyncio.wait_for(drone.streams_ready.wait(), 20.0)
        seen["streams_failed"] = drone.state.streams_failed
        seen["ready"] = await wait_ready(
            drone, timeout_s=READY_TIMEOUT_S, on_progress=seen["progress"].append
        )
        # everything ArduPilot can send (its own messages too), to show none is UNKNOWN_*
        all_types = drone.dialect.MAVLink_request_data_stream_message(sysid, 1, 0, 2, 1)
        async with drone.expect(drone.dialect.MAVLINK_MSG_ID_AHRS2) as ahrs2:
            await drone.send(all_types)
            await ahrs2.get(timeout_s=10.0)
        home = drone.state.home
        assert home is not None
        items = survey_items(home)
        seen["items"] = items
        seen["upload"] = await drone.upload_and_verify(items)
        seen["download"] = await drone.download_mission()
        await drone.arm()
        await drone.takeoff(10.0)  # the profile switches to GUIDED first
        seen["takeoff_mode"] = drone.state.mode
        await drone.wait_for(lambda s: s.relative_alt_m > 8.0, timeout_s=20.0)
        reached: list[int] = []
        async with drone.events(MissionProgressEvent) as prog:
            await drone.start_mission()
            async with asyncio.timeout(40.0):
                async for ev in prog:
                    if ev.reached_seq is not None and ev.reached_seq not in reached:
                        reached.append(ev.reached_seq)
                    if ev.reached_seq == 3:  # the last waypoint (item 3 of our list)
                        break
        seen["reached"] = reached
        seen["mode_in_mission"] = drone.state.mode
        await drone.return_to_launch()
        st = await drone.wait_for(lambda s: not s.armed, timeout_s=40.0)
        seen["landed"] = st
        # MAVSDK cannot choose GUIDED on ArduCopter (its hold() is BRAKE, not armable), and
        # RTL, where the landing left it, is not armable either: leave it in GUIDED
        await drone.set_mode("GUIDED")
        seen["unknown_ids"] = link.stats.unknown_ids
        unlisten()
    return seen


async def fly_with_mavsdk(url: str, items: list[MissionItemInt]) -> dict[str, Any]:
    """The same mission flown by MAVSDK-Python on another port of the same vehicle.
    MissionRaw with an explicit home item 0: MAVSDK's Mission plugin cannot read
    ArduPilot's home item back ("Waypoint frame 0 not supported")."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission_raw import MissionItem

    seen: dict[str, Any] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await asyncio.wait_for(sdk.add_any_connection(url), 10.0)
        system = await asyncio.wait_for(sdk.first_autopilot(timeout_s=10.0), 12.0)
        assert system is not None, "MAVSDK did not discover ArduCopter SITL"
        raw, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
        home = MissionItem(
            0, 0, MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, 0, items[0].x, items[0].y, 0, 0
        )
        rows = [home] + [
            MissionItem(it.seq + 1, it.frame, it.command, 0, it.autocontinue, it.param1,
                        it.param2, it.param3, 0.0 if math.isnan(it.param4) else it.param4,
                        it.x, it.y, it.z, 0)
            for it in items
        ]  # fmt: skip
        await asyncio.wait_for(raw.upload_mission(rows), 15.0)
        seen["download"] = await asyncio.wait_for(raw.download_mission(), 15.0)
        await asyncio.wait_for(action.arm(), 10.0)
        await asyncio.wait_for(action.set_takeoff_altitude(10.0), 10.0)
        await asyncio.wait_for(action.takeoff(), 10.0)
        await asyncio.wait_for(raw.start_mission(), 10.0)

        async def first(gen: Any, pred: Any) -> Any:
            try:
                async for x in gen:
                    if pred(x):
                        return x
            finally:
                await gen.aclose()
            raise AssertionError("MAVSDK subscription ended")

        # past the last waypoint: seq 4 with home at 0
        prog = await asyncio.wait_for(
            first(raw.subscribe_mission_progress(), lambda p: p.current >= 4), 40.0
        )
        seen["progress_current"] = prog.current
        await asyncio.wait_for(action.return_to_launch(), 10.0)
        seen["disarmed"] = not await asyncio.wait_for(
            first(tel.subscribe_armed(), lambda a: not a), 40.0
        )
    return seen


# longer than the 60 s default: one SITL boot, then two full flights (ours, then MAVSDK's)
@pytest.mark.timeout(150)
async def test_droneswarm_and_mavsdk_fly_arducopter(ardupilot_sitl, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    sitl: ArduPilotSitl = ardupilot_sitl(1)
    v = sitl.vehicles[0]
    ours = await fly_with_droneswarm(v.url, v.sysid)
    assert ours["profile"] == "ArduCopter"
    assert ours["streams_failed"] == ()
    assert ours["ready"].ready and ours["progress"][-1].ready
    assert any(not r.ready for r in ours["progress"])  # it had to wait, and said for what
    assert ours["upload"].verified and ours["upload"].count == len(ours["items"]) + 1
    assert len(ours["download"]) == len(ours["items"])
    assert ours["takeoff_mode"] == "GUIDED"
    assert ours["mode_in_mission"] == "AUTO"
    assert ours["reached"][-2:] == [2, 3]  # both waypoints, in our numbering
    assert abs(ours["landed"].relative_alt_m) < 1.0
    assert ours["unknown_ids"] == 0
    assert not any(t.startswith("UNKNOWN") for t in ours["types"])
    assert {"EKF_STATUS_REPORT", "AHRS", "AHRS2", "SIMSTATE", "HOME_POSITION"} <= ours["types"]

    theirs = await fly_with_mavsdk(v.mavsdk_url, ours["items"])
    assert len(theirs["download"]) == len(ours["items"]) + 1  # MAVSDK sees home at 0
    assert theirs["progress_current"] >= 4
    assert theirs["disarmed"]
    assert sitl.alive() == [True]
