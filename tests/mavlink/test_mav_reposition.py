"""DO_REPOSITION as COMMAND_INT (guided go-to) against the bundled sitl vehicle: refused on
the ground, flown to in the air (ground truth within a metre, the mode GUIDED), a new
point mid-flight re-aims it; bad points are refused before anything is sent."""

from __future__ import annotations

import asyncio
import json
import math

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import CommandError, MavlinkError
from droneswarm.mavlink.results import CommandResult
from droneswarm.mavlink.transport import open_link
from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path

CFG = AdapterConfig(heartbeat_timeout_s=2.0, connect_timeout_s=5.0)
LANDED_IN_AIR = 2


def _tiny() -> dict:  # type: ignore[type-arg]
    return json.loads(scenario_path("tiny").read_text())  # type: ignore[no-any-return]


@pytest.mark.timeout(60)
async def test_reposition_flies_there_and_a_new_point_re_aims() -> None:
    async with SimFleet(load_scenario(_tiny()), speedup=20.0, seed=2, base_port=0) as fleet:
        async with open_link(fleet.urls[0]) as link, DroneAdapter(link, 1, config=CFG) as a:
            st = await a.wait_for(lambda s: s.home is not None, timeout_s=10)
            home = GeoOrigin(*st.home)  # type: ignore[misc]
            start_m = fleet.truth.position_world_m(1)
            lat, lon, _ = home.to_geodetic(np.array([15.0, 10.0, 0.0]))
            with pytest.raises(CommandError) as info:  # on the ground: not a go-to
                await a.reposition(lat, lon, 12.0, 5.0)
            assert info.value.result == CommandResult.DENIED
            await a.arm()
            await a.takeoff(10.0)
            await a.wait_for(lambda s: s.landed_state == LANDED_IN_AIR, timeout_s=10)
            ack = await a.reposition(lat, lon, 12.0, 5.0)
            assert ack.result == CommandResult.ACCEPTED
            await a.wait_for(lambda s: s.mode == "GUIDED", timeout_s=5)
            lat2, lon2, _ = home.to_geodetic(np.array([-5.0, 20.0, 0.0]))

            def near(goal_ned_m: tuple[float, float]) -> bool:
                p = fleet.truth.position_world_m(1) - start_m
                return bool(np.linalg.norm(p[:2] - goal_ned_m) < 1.0 and abs(p[2] + 12.0) < 1.0)

            await a.wait_for(lambda _s: near((15.0, 10.0)), timeout_s=20)
            await a.reposition(lat2, lon2, 12.0)  # mid-flight: a new aim, default speed
            await a.wait_for(lambda _s: near((-5.0, 20.0)), timeout_s=20)
            assert fleet.vehicle(1).autopilot.mode == "GUIDED"


BAD = [(math.nan, 8.5, 10.0, 5.0, "lat/lon"), (91.0, 8.5, 10.0, 5.0, "lat/lon"),
       (47.0, 181.0, 10.0, 5.0, "lat/lon"), (47.0, 8.5, math.inf, 5.0, "altitude"),
       (47.0, 8.5, 10.0, 0.0, "speed"), (47.0, 8.5, 10.0, -3.0, "speed")]


async def test_bad_reposition_is_refused_before_sending() -> None:
    async with SimFleet(load_scenario(_tiny()), speedup=20.0, seed=2, base_port=0) as fleet:
        async with open_link(fleet.urls[0]) as link, DroneAdapter(link, 1, config=CFG) as a:
            await asyncio.wait_for(a.streams_ready.wait(), 10)
            sent = fleet.vehicle(1).stats.commands
            for lat, lon, alt, speed, what in BAD:
                with pytest.raises(MavlinkError, match=what):
                    await a.reposition(lat, lon, alt, speed)
            assert fleet.vehicle(1).stats.commands == sent
            await a.arm()  # the link still works
            assert fleet.vehicle(1).stats.commands >= sent + 1
