"""MAVSDK itself drives one sitl vehicle through a whole flight.

discover -> position -> arm -> take off -> upload a 3-waypoint mission -> download it
back equal -> start -> progress through every item (and MISSION_ITEM_REACHED for each)
-> land -> disarmed. The fleet runs at 10x, so the flight takes a few wall seconds.
MAVSDK runs its own threads: every call has a timeout so a failure cannot hang the suite.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Awaitable
from typing import Any, TypeVar

import pytest

from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission import MissionItem, MissionPlan  # noqa: E402

T = TypeVar("T")


async def within(aw: Awaitable[T], timeout_s: float = 10.0) -> T:
    return await asyncio.wait_for(aw, timeout_s)


async def first(gen: AsyncIterator[T], pred: Any = None, timeout_s: float = 10.0) -> T:
    """The first item of a MAVSDK subscription (matching pred), closing the subscription."""

    async def _get() -> T:
        try:
            async for x in gen:
                if pred is None or pred(x):
                    return x
        finally:
            await gen.aclose()  # type: ignore[attr-defined]
        raise AssertionError("subscription ended")

    return await asyncio.wait_for(_get(), timeout_s)


@pytest.fixture
async def fleet() -> AsyncIterator[SimFleet]:
    scenario = load_scenario(scenario_path("tiny"))
    async with SimFleet(scenario, speedup=10.0, base_port=0, seed=3) as f:
        yield f


def _item(lat: float, lon: float, alt_m: float) -> MissionItem:
    return MissionItem(
        latitude_deg=lat,
        longitude_deg=lon,
        relative_altitude_m=alt_m,
        is_fly_through=False,
        acceptance_radius_m=1.5,
        loiter_time_s=1.0,
    )


async def test_mavsdk_full_flight(fleet: SimFleet) -> None:
    vehicle = fleet.vehicle(1)
    origin = fleet.truth.origin
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await within(sdk.add_any_connection(fleet.urls[0]))
        system = await within(sdk.first_autopilot(timeout_s=8.0), 10.0)
        assert system is not None, "MAVSDK did not discover the sitl vehicle"
        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        mission = MissionAsync(system)
        param = ParamAsync(system)

        pos = await first(telemetry.subscribe_position())
        lat0, lon0, _ = origin.to_geodetic(fleet.truth.position_world_m(1))
        assert pos.latitude_deg == pytest.approx(lat0, abs=3e-5)
        assert pos.longitude_deg == pytest.approx(lon0, abs=3e-5)
        home = await first(telemetry.subscribe_home())
        assert home.latitude_deg == pytest.approx(lat0, abs=1e-6)
        health = await first(telemetry.subscribe_health(), lambda h: h.is_global_position_ok)
        assert health.is_home_position_ok

        await within(param.set_param_float("MIS_TAKEOFF_ALT", 8.0))
        assert vehicle.params.get("MIS_TAKEOFF_ALT") == pytest.approx(8.0)

        await within(action.arm())
        await within(action.takeoff())
        await first(telemetry.subscribe_in_air(), lambda a: a, timeout_s=10.0)
        await first(
            telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 7.0, timeout_s=15.0
        )

        wps = [(10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
        items = []
        for n, e in wps:
            lat, lon, _ = origin.to_geodetic(__import__("numpy").array([n, e, 0.0]))
            items.append(_item(lat, lon, 10.0))
        await within(mission.upload_mission(MissionPlan(items)))
        down = await within(mission.download_mission())
        assert len(down.mission_items) == len(items)
        for a, b in zip(items, down.mission_items, strict=True):
            assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=1e-7)
            assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=1e-7)
            assert b.relative_altitude_m == pytest.approx(a.relative_altitude_m, abs=1e-3)
            assert b.acceptance_radius_m == pytest.approx(1.5, abs=1e-3)

        progress = mission.subscribe_mission_progress()
        await within(mission.start_mission())
        seen: list[int] = []

        async def _track() -> None:
            async for p in progress:
                seen.append(p.current)
                if p.current == p.total == len(items):
                    return

        try:
            await asyncio.wait_for(_track(), 30.0)
        finally:
            await progress.aclose()
        assert seen[-1] == len(items)
        assert await within(mission.is_mission_finished())
        # MAVSDK sends each item as NAV_WAYPOINT + NAV_DELAY (the loiter time): 6 items
        uploaded = vehicle.missions.missions[0]
        assert [it.command for it in uploaded] == [16, 93] * 3
        assert vehicle.reached_log == list(range(len(uploaded)))
        last = fleet.truth.position_world_m(1)
        assert math.hypot(last[0] - 0.0, last[1] - 10.0) < 2.5

        await within(action.land())
        await first(telemetry.subscribe_in_air(), lambda a: not a, timeout_s=30.0)
        await first(telemetry.subscribe_armed(), lambda a: not a, timeout_s=10.0)
        assert fleet.truth.position_world_m(1)[2] == pytest.approx(0.0, abs=0.05)
        assert vehicle.stats.commands_unsupported <= vehicle.stats.commands


async def test_mavsdk_two_vehicles_on_one_link_each_obeys_only_its_own_commands() -> None:
    scenario = load_scenario(scenario_path("tiny"))
    async with SimFleet(scenario, speedup=10.0, shared_port=0, seed=4) as fleet:
        assert len(fleet.urls) == 1
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await within(sdk.add_any_connection(fleet.urls[0]))

            async def _two() -> list[Any]:
                while True:
                    systems = await sdk.get_systems()
                    ids = [await s.get_system_id() for s in systems]
                    if sorted(ids) == [1, 2] and all([await s.has_autopilot() for s in systems]):
                        return systems
                    await asyncio.sleep(0.1)

            systems = await within(_two(), 15.0)
            by_id = {await s.get_system_id(): s for s in systems}
            telemetry2 = TelemetryAsync(by_id[2])
            await first(telemetry2.subscribe_health(), lambda h: h.is_global_position_ok)
            await within(ActionAsync(by_id[2]).arm())
            await first(telemetry2.subscribe_armed(), lambda a: a)
            assert fleet.vehicle(2).autopilot.armed
            assert not fleet.vehicle(1).autopilot.armed
            assert fleet.vehicle(1).stats.rx_ignored_target > 0  # saw vehicle 2's traffic
            await within(ActionAsync(by_id[2]).disarm())
