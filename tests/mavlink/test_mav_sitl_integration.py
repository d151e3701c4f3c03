"""End to end against the bundled sitl fleet: connect, stream, fly a takeoff + 3-waypoint
mission, turn its camera detections into observations that match ground truth; mission
protocol and commands under 10 % packet loss; link loss and recovery."""

from __future__ import annotations

import asyncio
import json
import math

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import CommandError
from droneswarm.mavlink.events import LinkEvent, MissionProgressEvent, Observation
from droneswarm.mavlink.mission_items import (
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MissionItemInt,
)
from droneswarm.mavlink.mission_protocol import MissionConfig
from droneswarm.mavlink.results import CommandResult
from droneswarm.mavlink.signing import key_from_passphrase
from droneswarm.mavlink.transport import open_link
from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path

SPEEDUP = 20.0  # sim seconds per wall second; heartbeats (1 Hz sim) arrive at 20 Hz
CFG = AdapterConfig(heartbeat_timeout_s=2.0, connect_timeout_s=5.0)


def tiny(**vehicle_link: float) -> dict:  # type: ignore[type-arg]
    data = json.loads(scenario_path("tiny").read_text())
    if vehicle_link:
        for v in data["vehicles"]:
            v["link"] = dict(vehicle_link)
    return data  # type: ignore[no-any-return]


def survey_mission(origin: GeoOrigin, alt_m: float = 15.0) -> list[MissionItemInt]:
    f = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

    def item(seq: int, cmd: int, n: float, e: float, z: float) -> MissionItemInt:
        lat, lon, _ = origin.to_geodetic(np.array([n, e, 0.0]))
        return MissionItemInt(seq, f, cmd, x=round(lat * 1e7), y=round(lon * 1e7), z=z)

    return [
        MissionItemInt(0, f, MAV_CMD_NAV_TAKEOFF, z=alt_m),
        item(1, MAV_CMD_NAV_WAYPOINT, 10.0, 10.0, alt_m),
        item(2, MAV_CMD_NAV_WAYPOINT, 20.0, 5.0, alt_m),
        item(3, MAV_CMD_NAV_WAYPOINT, 5.0, 25.0, alt_m),
        item(4, MAV_CMD_NAV_LAND, 5.0, 25.0, 0.0),
    ]


async def test_fly_mission_and_observe_tags() -> None:
    scen = load_scenario(tiny())
    async with SimFleet(scen, speedup=SPEEDUP, seed=3, base_port=0) as fleet:
        async with open_link(fleet.urls[0]) as link, DroneAdapter(link, 1, config=CFG) as drone:
            await asyncio.wait_for(drone.streams_ready.wait(), 10)
            assert drone.state.streams_failed == ()
            st = await drone.wait_for(lambda s: s.home is not None, timeout_s=5)
            origin = GeoOrigin(*st.home)  # type: ignore[misc]
            items = survey_mission(origin)
            res = await drone.upload_and_verify(items)
            assert res.verified
            progress = drone.events(MissionProgressEvent)
            obs_sub = drone.observations()
            await drone.arm()
            await drone.start_mission()
            reached: set[int] = set()
            async with asyncio.timeout(20):
                async for ev in progress:
                    if ev.reached_seq is not None:
                        reached.add(ev.reached_seq)
                    if reached >= set(range(len(items))):
                        break
            assert reached == set(range(len(items)))
            st = await drone.wait_for(lambda s: s.landed_state == 1, timeout_s=20)
            observations: list[Observation] = []
            while len(obs_sub):
                observations.append(obs_sub.get_nowait())
            tags_world = fleet.truth.tags
            local_from_world = np.linalg.inv(fleet.truth.world_from_local(1))
        assert drone.state.events_dropped == 0
    tags = [o for o in observations if o.kind == "tag"]
    assert len(tags) > 20
    assert [o.seq for o in observations] == list(range(len(observations)))  # dense
    errors, d2 = [], []
    for o in tags:
        truth = (local_from_world @ np.append(tags_world[o.object_id], 1.0))[:3]
        e = o.position_local_m - truth
        errors.append(float(np.linalg.norm(e)))
        d2.append(float(e @ np.linalg.solve(o.cov_m2, e)))
    assert float(np.median(errors)) < 0.5
    assert float(np.mean(d2)) < 6.0  # the covariance is not overconfident (3 = consistent)


async def test_mission_and_commands_under_ten_percent_loss() -> None:
    scen = load_scenario(tiny(loss_pct=10.0))
    cfg = AdapterConfig(
        heartbeat_timeout_s=2.0, mission=MissionConfig(item_timeout_s=0.3, retries=10)
    )
    async with SimFleet(scen, speedup=SPEEDUP, seed=7, base_port=0) as fleet:
        async with open_link(fleet.urls[1]) as link, DroneAdapter(link, 2, config=cfg) as drone:
            st = await drone.wait_for(lambda s: s.home is not None, timeout_s=10)
            items = survey_mission(GeoOrigin(*st.home)) * 3  # type: ignore[misc]
            items = [MissionItemInt(**{**_fields(it), "seq": i}) for i, it in enumerate(items)]
            for _ in range(2):
                res = await drone.upload_and_verify(items)
                assert res.verified
                back = await drone.download_mission()
                assert len(back) == len(items)
                assert all(a.same_as(b) for a, b in zip(items, back, strict=True))
            await drone.arm()
            assert (await drone.wait_for(lambda s: s.armed, timeout_s=10)).armed
            await drone.disarm()
            await drone.clear_mission()
            assert await drone.download_mission() == []


async def _next_link_event(sub, *, up: bool) -> LinkEvent:  # type: ignore[no-untyped-def]
    async with asyncio.timeout(10):
        async for ev in sub:
            if ev.up == up:
                return ev  # type: ignore[no-any-return]
    raise AssertionError("subscription closed")


def _fields(it: MissionItemInt) -> dict:  # type: ignore[type-arg]
    return {k: getattr(it, k) for k in it.__slots__}


async def test_two_vehicles_and_link_loss_recovery() -> None:
    scen = load_scenario(tiny())
    async with SimFleet(scen, speedup=SPEEDUP, seed=1, base_port=0) as fleet:
        async with (
            open_link(fleet.urls[0]) as l1,
            open_link(fleet.urls[1]) as l2,
            DroneAdapter(l1, 1, config=CFG) as d1,
            DroneAdapter(l2, 2, config=CFG) as d2,
        ):
            links = d1.events(LinkEvent)
            await d1.wait_for(lambda s: math.isfinite(s.position_ned_m[0]), timeout_s=5)
            await d2.wait_for(lambda s: math.isfinite(s.position_ned_m[0]), timeout_s=5)
            losses_before = d1.state.link_losses
            fleet.vehicle(1).kill_link()
            ev = await _next_link_event(links, up=False)
            assert "no heartbeat" in ev.reason and d2.state.link_up
            fleet.vehicle(1).revive_link()
            ev = await _next_link_event(links, up=True)
            assert d1.state.link_losses == losses_before + 1
            assert l1.sysids_seen() == {1} and l2.sysids_seen() == {2}


async def test_signed_fleet_accepts_only_a_signed_link() -> None:
    key = key_from_passphrase("fleet key")
    scen = load_scenario(tiny())
    async with SimFleet(scen, speedup=SPEEDUP, seed=2, base_port=0, signing_key=key) as fleet:
        async with open_link(fleet.urls[0], signing_key=key) as link:
            async with DroneAdapter(link, 1, config=CFG) as drone:
                await drone.arm()
                st = await drone.wait_for(lambda s: s.armed, timeout_s=5)
                assert st.armed and link.stats.unsigned_dropped == 0
        assert fleet.vehicle(1).stats.rx_bad_signature == 0
        # without the key we still hear the vehicle (a receiver without a key ignores
        # signatures), but it drops what we send: a command times out
        cfg = AdapterConfig(connect_timeout_s=2.0, request_streams=False)
        async with open_link(fleet.urls[1]) as plain, DroneAdapter(plain, 2, config=cfg) as d2:
            with pytest.raises(CommandError) as info:
                await d2.command(400, 1, timeout_s=0.2, retries=1)
            assert info.value.result == CommandResult.TIMEOUT
        assert fleet.vehicle(2).stats.rx_bad_signature > 0


async def test_one_link_many_vehicles_behind_a_shared_port() -> None:
    scen = load_scenario(tiny())
    async with SimFleet(scen, speedup=SPEEDUP, seed=4, base_port=0, shared_port=0) as fleet:
        (url,) = fleet.urls
        async with open_link(url) as link:
            await link.wait_heartbeat(1, timeout_s=5)
            await link.wait_heartbeat(2, timeout_s=5)
            async with (
                DroneAdapter(link, 1, config=CFG) as d1,
                DroneAdapter(link, 2, config=CFG) as d2,
            ):
                st = await d1.wait_for(lambda s: s.home is not None, timeout_s=5)
                items = survey_mission(GeoOrigin(*st.home))  # type: ignore[misc]
                r1, r2 = await asyncio.gather(
                    d1.upload_and_verify(items), d2.upload_and_verify(items[:3])
                )
                assert r1.verified and r2.verified
                assert len(fleet.vehicle(1).missions.missions[0]) == len(items)
                assert len(fleet.vehicle(2).missions.missions[0]) == 3
                await d2.arm()
                await d2.wait_for(lambda s: s.armed, timeout_s=5)
                assert not d1.state.armed  # the command reached vehicle 2 only
                assert link.sysids_seen() == {1, 2}
                assert link.stats.per_sysid[1] > 20 and link.stats.per_sysid[2] > 20
