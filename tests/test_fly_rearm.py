"""A drone that the autopilot disarms between the arm and the mission start still flies.

An autopilot disarms a landed, armed drone after its disarm delay (PX4 COM_DISARM_LAND,
2 s in the bundled fleet) while it is in RTL or LAND, the mode a phase leaves it in. A
phase that arms it and then starts its mission can lose that race on a loaded machine
(seen in `make demo`: "revisit: drone 4 did not take off within 5 s (mode AUTO, mission
item 0/6)"). Here the bundled vehicle disarms as the first mission start arrives, so the
race is lost every time: Swarm.fly_one must arm it again, fly the mission, and say what
happened.
"""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.swarm import FleetSpec, Swarm
from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path

MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF = 16, 21, 22


def _mission(home: GeoOrigin) -> list[MissionItemInt]:
    f = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon, _ = home.to_geodetic(np.array([8.0, 4.0, 0.0]))
    x, y = round(lat * 1e7), round(lon * 1e7)
    return [MissionItemInt(0, f, MAV_CMD_NAV_TAKEOFF, z=8.0),
            MissionItemInt(1, f, MAV_CMD_NAV_WAYPOINT, x=x, y=y, z=8.0),
            MissionItemInt(2, f, MAV_CMD_NAV_LAND, x=x, y=y, z=0.0)]


@pytest.mark.timeout(60)
async def test_a_drone_disarmed_before_its_mission_starts_is_armed_again_and_flies() -> None:
    settings = SwarmSettings().override(["fly.takeoff_grace_s=2"])
    async with SimFleet(load_scenario(scenario_path("tiny")), speedup=20, base_port=0,
                        seed=4) as fleet:
        ap = fleet.vehicle(1).autopilot
        start = ap.mission_start
        lost: list[int] = []

        def late_start(first_seq: int | None) -> int:
            if not lost:  # the disarm delay ran out just before the mission start arrived
                lost.append(ap.disarm())
            return start(first_seq)

        ap.mission_start = late_start  # type: ignore[method-assign]
        async with Swarm(FleetSpec(connect=tuple(fleet.urls)), settings) as sw:
            await sw.ready(timeout_s=30.0)
            a = sw.sup.adapters[1]
            st = await a.wait_for(lambda s: s.home is not None, timeout_s=10)
            res = await a.upload_and_verify(_mission(GeoOrigin(*st.home)))  # type: ignore[misc]
            assert res.verified
            out = await sw.fly_one(1, "test")
    assert lost == [0], "the vehicle was not disarmed before its mission start"
    assert out.completed and out.finished, out
    assert len(out.notes) == 1 and "disarmed on the ground before it took off" in out.notes[0]
