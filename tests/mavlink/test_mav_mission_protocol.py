"""Mission upload / download / clear / verify against a scripted vehicle, also under loss."""

from __future__ import annotations

import pytest
from mav_fake_vehicle import FakeVehicle

from droneswarm.mavlink import modes
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import MissionProtocolError
from droneswarm.mavlink.mission_items import (
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MissionItemInt,
)
from droneswarm.mavlink.mission_protocol import MissionConfig
from droneswarm.mavlink.results import MissionResult
from droneswarm.mavlink.transport import open_link

CFG = AdapterConfig(
    request_streams=False,
    heartbeat_timeout_s=2.0,
    mission=MissionConfig(item_timeout_s=0.1, retries=10),
)


def mission(n_waypoints: int = 3) -> list[MissionItemInt]:
    f = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [MissionItemInt(0, f, MAV_CMD_NAV_TAKEOFF, z=20.0, x=473977420, y=85455940)]
    for i in range(n_waypoints):
        items.append(
            MissionItemInt(
                1 + i, f, MAV_CMD_NAV_WAYPOINT, param2=1.5, x=473977420 + 1000 * i,
                y=85455940 - 700 * i, z=20.0 + i,
            )
        )  # fmt: skip
    items.append(MissionItemInt(len(items), f, MAV_CMD_NAV_LAND, x=473977420, y=85455940))
    return items


async def test_upload_download_round_trip() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=CFG) as drone:
            items = mission()
            res = await drone.upload_mission(items)
            assert res.count == len(items)
            assert fv.vehicles[1].mission == items
            back = await drone.download_mission()
            assert all(a.same_as(b) for a, b in zip(items, back, strict=True))
            assert len(back) == len(items)
            await drone.clear_mission()
            assert fv.vehicles[1].mission == []
            assert await drone.download_mission() == []


@pytest.mark.parametrize("seed", [1, 2, 3])
async def test_upload_and_verify_under_ten_percent_loss(seed: int) -> None:
    async with FakeVehicle([1], loss=0.10, seed=seed) as fv:
        async with open_link(fv.url, gcs_heartbeat_hz=20) as link:
            async with DroneAdapter(link, 1, config=CFG) as drone:
                items = mission(12)
                res = await drone.upload_and_verify(items)
                assert res.verified
                assert fv.vehicles[1].mission == items


async def test_legacy_mission_request_is_answered_with_item_int() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].use_legacy_request = True
        async with DroneAdapter(link, 1, config=CFG) as drone:
            await drone.upload_mission(mission())
        assert fv.vehicles[1].mission == mission()
        assert not any(m.get_type() == "MISSION_ITEM" for m in fv.received)


async def test_ardupilot_home_item_is_hidden() -> None:
    ap = modes.MAV_AUTOPILOT_ARDUPILOTMEGA
    async with FakeVehicle([1], autopilot=ap) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=CFG) as drone:
            drone._s.home = (47.39, 8.54, 488.0)
            items = mission()
            res = await drone.upload_and_verify(items)
            assert res.count == len(items) + 1 and res.verified
            on_vehicle = fv.vehicles[1].mission
            assert on_vehicle[0].seq == 0 and on_vehicle[0].frame == 0  # home
            assert on_vehicle[0].x == 473900000 and on_vehicle[0].z == pytest.approx(488.0)
            assert [it.seq for it in on_vehicle[1:]] == [it.seq + 1 for it in items]
            back = await drone.download_mission()
            assert [it.seq for it in back] == list(range(len(items)))


async def test_rejection_carries_mission_result() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].mission_reject = MissionResult.NO_SPACE
        async with DroneAdapter(link, 1, config=CFG) as drone:
            with pytest.raises(MissionProtocolError) as info:
                await drone.upload_mission(mission())
            assert info.value.result == MissionResult.NO_SPACE
            assert "NO_SPACE" in str(info.value)


async def test_silent_vehicle_times_out_with_reason() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=CFG) as drone:
            fv.vehicles[1].dead = True
            with pytest.raises(MissionProtocolError) as info:
                await drone.upload_mission(mission())
            assert info.value.result == MissionResult.TIMEOUT
            assert "MISSION_REQUEST for item 0" in info.value.reason
            with pytest.raises(MissionProtocolError, match="MISSION_COUNT"):
                await drone.download_mission()


async def test_bad_items_are_named() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=CFG) as drone:
            items = mission()
            items[2] = MissionItemInt(5, 6, 16)
            with pytest.raises(MissionProtocolError, match="item 2 has seq 5"):
                await drone.upload_mission(items)
            with pytest.raises(MissionProtocolError, match="not MissionItemInt"):
                await drone.upload_mission([{"seq": 0}])  # type: ignore[list-item]


async def test_vehicle_nacking_resent_items_under_loss_gets_the_mission() -> None:
    async with FakeVehicle([1], loss=0.15, seed=11) as fv:
        fv.vehicles[1].strict_sequence = "continue"
        async with open_link(fv.url, gcs_heartbeat_hz=20) as link:
            async with DroneAdapter(link, 1, config=CFG) as drone:
                items = mission(10)
                res = await drone.upload_and_verify(items)
                assert res.verified and fv.vehicles[1].mission == items


async def test_vehicle_that_drops_the_transfer_on_a_resent_item_gets_it_on_restart() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        v = fv.vehicles[1]
        v.strict_sequence = "idle"
        v.drop_request_once = 2  # we time out on item 2 and resend item 1: NACK, idle
        cfg = AdapterConfig(
            request_streams=False, mission=MissionConfig(item_timeout_s=0.15, retries=10)
        )
        async with DroneAdapter(link, 1, config=cfg) as drone:
            items = mission(3)
            res = await drone.upload_and_verify(items)
            assert res.verified and v.mission == items
        assert v.sequence_nacks == 1  # the case this test is about happened, once
