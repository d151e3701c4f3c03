"""MAVSDK's own QGroundControl importer reads droneswarm's .plan files item for item."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.missions import MissionItem, MissionPlan, mission_differences
from droneswarm.missions.formats import write_plan

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402

MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_ARDUPILOTMEGA = 3


def _plan() -> MissionPlan:
    o = GeoOrigin(47.397742, 8.545594, 488.0)
    home = np.array([3.0, -2.0, -1.5])
    items = (
        MissionItem.takeoff([3.0, -2.0, -21.5]),
        MissionItem.change_speed(6.5),
        MissionItem.waypoint([50.0, 20.0, -21.5], hold_s=2.0, acceptance_radius_m=1.5),
        MissionItem.loiter([80.0, -30.0, -26.5], hold_s=7.0),
        MissionItem.waypoint([10.0, 5.0, -21.5]),
        MissionItem.land([3.0, -2.0, -1.5]),
    )
    return MissionPlan(sysid=1, items=items, origin=o, home_m=home)


def _row(t: object) -> MissionItemInt:
    """A MAVSDK MissionRaw item as our row type (the same fields, by name)."""
    return MissionItemInt(
        **{f.name: getattr(t, f.name) for f in dataclasses.fields(MissionItemInt)}
    )


@pytest.mark.parametrize(
    ("autopilot", "mav_autopilot"),
    [("px4", MAV_AUTOPILOT_PX4), ("ardupilot", MAV_AUTOPILOT_ARDUPILOTMEGA)],
)
async def test_mavsdk_imports_our_plan(tmp_path, fake_vehicle, autopilot, mav_autopilot) -> None:
    plan = _plan()
    path = write_plan(tmp_path / f"d1_{autopilot}.plan", plan, autopilot)
    ours = plan.to_mission_items(autopilot)
    async with fake_vehicle(mav_autopilot) as port:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as m:
            await m.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK did not discover the heartbeat vehicle"
            data = await MissionRawAsync(system).import_qgroundcontrol_mission(str(path))
    theirs = data.mission_items
    # Same rows up to frame twins (their 3 / 5 for our 6 / 0) and `current`.
    assert mission_differences(ours, [_row(t) for t in theirs]) == []
    if autopilot == "ardupilot":
        # MAVSDK puts plannedHomePosition at seq 0 for ArduPilot, exactly where our home row is.
        lat, lon, alt = plan.home_geodetic()
        assert (theirs[0].x, theirs[0].y) == (round(lat * 1e7), round(lon * 1e7))
        assert theirs[0].z == pytest.approx(alt, abs=1e-3)
        assert ours[0].frame == 0 and ours[0].command == 16
