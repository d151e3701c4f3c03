"""DroneAdapter against scripted vehicles on loopback UDP: discovery, routing, link health."""

from __future__ import annotations

import asyncio

import pytest
from mav_fake_vehicle import FakeVehicle

from droneswarm.errors import ConfigError
from droneswarm.mavlink import modes
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import HeartbeatTimeoutError
from droneswarm.mavlink.events import LinkEvent, ModeEvent, PoseEvent
from droneswarm.mavlink.mission_protocol import MissionConfig
from droneswarm.mavlink.observe import ObservationConfig
from droneswarm.mavlink.results import CommandResult
from droneswarm.mavlink.transport import open_link

FAST = AdapterConfig(heartbeat_timeout_s=0.5, connect_timeout_s=2.0, health_check_period_s=0.05)


async def test_discovers_vehicle_and_streams_typed_events() -> None:
    async with FakeVehicle([3]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        sysid = await link.wait_heartbeat(timeout_s=2.0)
        assert sysid == 3 and link.sysids_seen() == {3}
        async with DroneAdapter(link, 3, config=FAST) as drone:
            await asyncio.wait_for(drone.streams_ready.wait(), 3.0)
            assert drone.state.streams_failed == ()
            async with drone.events(PoseEvent) as poses:
                ev = await poses.get(timeout_s=2.0)
            assert isinstance(ev, PoseEvent) and ev.sysid == 3
            assert ev.position_ned_m.shape == (3,) and ev.position_ned_m[2] == pytest.approx(-10)
            st = drone.state
            assert st.mode == "GUIDED" and not st.armed and st.link_up
            assert st.autopilot == modes.MAV_AUTOPILOT_PX4
        # the adapter asked for its streams with SET_MESSAGE_INTERVAL
        intervals = [c for c in fv.vehicles[3].commands_seen if c.command == 511]
        assert {int(c.param1) for c in intervals} >= {32, 30, 33, 2}


async def test_routes_several_sysids_on_one_link() -> None:
    async with FakeVehicle([1, 2, 5]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        adapters = [DroneAdapter(link, s, config=FAST) for s in (1, 2, 5)]
        for a in adapters:
            await a.__aenter__()
        try:
            subs = [a.events(PoseEvent) for a in adapters]
            for a, sub in zip(adapters, subs, strict=True):
                for _ in range(5):
                    ev = await sub.get(timeout_s=2.0)
                    assert ev.sysid == a.sysid
            assert link.sysids_seen() == {1, 2, 5}
            assert all(link.stats.per_sysid[s] > 5 for s in (1, 2, 5))
            # a command to sysid 2 reaches only vehicle 2
            await adapters[1].arm()
            assert fv.vehicles[2].armed and not fv.vehicles[1].armed and not fv.vehicles[5].armed
        finally:
            for a in adapters:
                await a.aclose()


async def test_no_heartbeat_raises_named_timeout() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        cfg = AdapterConfig(connect_timeout_s=0.3)
        with pytest.raises(HeartbeatTimeoutError, match="sysid 9"):
            async with DroneAdapter(link, 9, config=cfg):
                pass


async def test_link_lost_and_recovered() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=FAST) as drone:
            async with drone.events(LinkEvent, ModeEvent) as sub:
                fv.vehicles[1].dead = True
                ev = await _next_of(sub, LinkEvent, 3.0)
                assert not ev.up and "no heartbeat" in ev.reason
                assert not drone.state.link_up and drone.state.link_losses == 1
                fv.vehicles[1].dead = False
                ev = await _next_of(sub, LinkEvent, 3.0)
                assert ev.up and drone.state.link_up


async def test_mode_and_arm_events_follow_heartbeat() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=FAST) as drone:
            async with drone.events(ModeEvent) as sub:
                await drone.set_mode("AUTO")
                await drone.arm()
                st = await drone.wait_for(lambda s: s.mode == "AUTO" and s.armed, timeout_s=2.0)
                assert st.armed
                modes_seen = [e.mode async for e in _drain(sub)]
            assert "AUTO" in modes_seen
            assert (
                fv.vehicles[1].custom_mode == modes.encode_mode(modes.MAV_AUTOPILOT_PX4, "AUTO")[1]
            )


async def _next_of(sub, cls, timeout_s):  # type: ignore[no-untyped-def]
    async with asyncio.timeout(timeout_s):
        async for ev in sub:
            if isinstance(ev, cls):
                return ev
    raise AssertionError("subscription closed")


async def _drain(sub):  # type: ignore[no-untyped-def]
    while len(sub):
        yield sub.get_nowait()


async def test_ardupilot_streams_only_after_being_asked() -> None:
    ap = modes.MAV_AUTOPILOT_ARDUPILOTMEGA
    async with FakeVehicle([1], autopilot=ap) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].streaming = False  # like ArduCopter: HEARTBEAT only until asked
        fv.vehicles[1].command_script[511] = [CommandResult.UNSUPPORTED]  # old firmware
        async with DroneAdapter(link, 1, config=FAST) as drone:
            async with drone.events(PoseEvent) as poses:
                ev = await poses.get(timeout_s=3.0)
            assert ev.sysid == 1
            await asyncio.wait_for(drone.streams_ready.wait(), 5.0)
            assert "LOCAL_POSITION_NED" in drone.state.streams_failed
            reqs = fv.vehicles[1].data_stream_requests
            # the groups of the refused streams, never MAV_DATA_STREAM_ALL (which floods)
            assert {r.req_stream_id for r in reqs} == {2, 6, 10, 12}
            assert all(r.start_stop == 1 and r.req_message_rate >= 1 for r in reqs)
            pos = next(r for r in reqs if r.req_stream_id == 6)
            assert pos.req_message_rate == 10  # LOCAL_POSITION_NED's 10 Hz, not SYS_STATUS's


async def test_ardupilot_no_data_stream_when_intervals_accepted() -> None:
    ap = modes.MAV_AUTOPILOT_ARDUPILOTMEGA
    async with FakeVehicle([1], autopilot=ap) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=FAST) as drone:
            await asyncio.wait_for(drone.streams_ready.wait(), 5.0)
            assert fv.vehicles[1].data_stream_requests == []
            asked = {int(c.param1) for c in fv.vehicles[1].commands_seen if c.command == 511}
            assert {193, 242, 32, 33, 1, 24} <= asked  # EKF_STATUS_REPORT, HOME_POSITION too


async def test_mavlink1_frames_are_understood() -> None:
    from mav_fake_vehicle import D

    v1 = D.MAVLink(None, srcSystem=3, srcComponent=1)
    hb = D.MAVLink_heartbeat_message(2, 3, 1, 4, 4, 3).pack(v1, force_mavlink1=True)
    assert hb[0] == 0xFE
    async with open_link("feed://v1") as link:
        link.feed(hb, 1)
        assert link.sysids_seen() == {3}
        async with DroneAdapter(link, 3, config=FAST) as drone:
            assert drone.state.mode == "GUIDED" and drone.state.autopilot == 3


@pytest.mark.parametrize(
    ("kwargs", "names"),
    [
        ({"heartbeat_timeout_s": 0}, "heartbeat_timeout_s"),
        ({"queue_size": -1}, "queue_size"),
        ({"stream_request_retries": -2}, "stream_request_retries"),
        ({"stream_rates_hz": {"ATTITUDE": "fast"}}, "ATTITUDE"),
    ],
)
def test_bad_config_is_named(kwargs: dict, names: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError, match=names):
        AdapterConfig(**kwargs)
    with pytest.raises(ConfigError, match="odometry_std_m"):
        ObservationConfig(odometry_std_m=-1.0)
    with pytest.raises(ConfigError, match="item_timeout_s"):
        MissionConfig(item_timeout_s=0.0)


async def test_abandoned_subscription_is_forgotten_not_overflowing() -> None:
    from mav_fake_vehicle import D

    mav = D.MAVLink(None, srcSystem=1, srcComponent=1)

    def put(msg: object, t: int) -> None:
        link.feed(msg.pack(mav), t)  # type: ignore[attr-defined]

    async with open_link("feed://abandon") as link:
        put(D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3), 0)
        async with DroneAdapter(link, 1, config=AdapterConfig(queue_size=4)) as drone:
            kept = drone.events(PoseEvent)
            drone.events(PoseEvent)  # never read, never closed, not referenced
            for ms in range(10):
                put(D.MAVLink_local_position_ned_message(ms, 0, 0, 0, 0, 0, 0), ms)
            assert len(drone._subs) == 1  # the abandoned one is gone
            assert kept.dropped == 6 and drone.state.events_dropped == 6  # only the real one
            kept.close()
            assert drone._subs == []
