"""A validated survey plan, exported as .plan, imported by MAVSDK, is accepted by a sitl
vehicle and downloads back equal to our own rows (MAVSDK's MissionRaw as the client)."""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Awaitable
from typing import TypeVar

import numpy as np
import pytest

from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.missions import (
    SafetyRules,
    SurveyConfig,
    check_plans,
    mission_differences,
    plan_survey,
)
from droneswarm.missions.formats import write_plan

fleet_mod = pytest.importorskip("sitl.fleet")
mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402

from sitl.fleet import SimFleet  # noqa: E402
from sitl.scenario import load_scenario, scenario_path  # noqa: E402

T = TypeVar("T")


async def within(aw: Awaitable[T], timeout_s: float = 10.0) -> T:
    return await asyncio.wait_for(aw, timeout_s)


def _row(t: object) -> MissionItemInt:
    return MissionItemInt(
        **{f.name: getattr(t, f.name) for f in dataclasses.fields(MissionItemInt)}
    )


async def test_survey_plan_uploads_to_sitl_and_downloads_equal(tmp_path) -> None:
    scenario = load_scenario(scenario_path("tiny"))
    origin = scenario.origin.geo()
    homes = {v.sysid: np.array(v.start_ned_m) for v in scenario.vehicles}
    survey = scenario.survey
    result = plan_survey(
        np.array(survey.polygon_ned_m),
        homes,
        origin,
        SurveyConfig(alt_m=survey.altitude_m, speed_mps=survey.speed_mps, alt_step_m=5.0),
    )
    fence = [[-20.0, -20.0], [60.0, -20.0], [60.0, 60.0], [-20.0, 60.0]]
    cleared = check_plans(result.plans, SafetyRules(geofence_ned_m=fence, min_separation_m=3.0))
    ours = cleared.items_for(1, "px4")
    path = write_plan(tmp_path / "drone1.plan", cleared.plans[1], "px4")

    async with SimFleet(scenario, speedup=10.0, base_port=0, seed=1) as fleet:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await within(sdk.add_any_connection(fleet.urls[0]))
            system = await within(sdk.first_autopilot(timeout_s=8.0), 10.0)
            assert system is not None, "MAVSDK did not discover the sitl vehicle"
            raw = MissionRawAsync(system)
            imported = await within(raw.import_qgroundcontrol_mission(str(path)))
            assert len(imported.mission_items) == len(ours)
            await within(raw.upload_mission(imported.mission_items))
            down = await within(raw.download_mission())
    assert mission_differences(ours, [_row(t) for t in imported.mission_items]) == []
    assert mission_differences(ours, [_row(t) for t in down]) == []
