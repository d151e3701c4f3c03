"""COMMAND_LONG / COMMAND_ACK: accepted, denied, timeout, retry, in progress; encodings per
autopilot family."""

from __future__ import annotations

import asyncio
import math

import pytest
from mav_fake_vehicle import FakeVehicle

from droneswarm.mavlink import modes
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import CommandError, MavlinkError
from droneswarm.mavlink.results import CommandResult
from droneswarm.mavlink.transport import open_link

CFG = AdapterConfig(request_streams=False, heartbeat_timeout_s=1.0)
ARM = 400


async def test_accepted_returns_ack() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=CFG) as drone:
            ack = await drone.arm()
            assert ack.result == CommandResult.ACCEPTED and ack.attempts == 1
            assert fv.vehicles[1].armed


async def test_denied_raises_with_result() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].command_script[ARM] = [CommandResult.DENIED]
        async with DroneAdapter(link, 1, config=CFG) as drone:
            with pytest.raises(CommandError) as info:
                await drone.arm()
            assert info.value.result == CommandResult.DENIED
            assert info.value.command == ARM
            assert "DENIED" in str(info.value) and "ARM_DISARM" in str(info.value)
            assert len(fv.vehicles[1].commands_seen) == 1  # a refusal is not retried


async def test_timeout_after_all_retries() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].command_script[ARM] = [None]  # never answers
        async with DroneAdapter(link, 1, config=CFG) as drone:
            with pytest.raises(CommandError) as info:
                await drone.command(ARM, 1, timeout_s=0.1, retries=2)
            assert info.value.result == CommandResult.TIMEOUT
            seen = fv.vehicles[1].commands_seen
            assert [c.confirmation for c in seen] == [0, 1, 2]


async def test_retry_succeeds_after_lost_acks() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].command_script[ARM] = [None, None, 0]
        async with DroneAdapter(link, 1, config=CFG) as drone:
            ack = await drone.command(ARM, 1, timeout_s=0.1, retries=3)
            assert ack.attempts == 3


async def test_the_helpers_survive_a_lossy_radio_by_default() -> None:
    """Five attempts in a row without an ACK (a 10%-loss radio meets that about once in
    4,000 commands): the default 7 resends get the mission started; 3, the old default,
    would have failed the drone's whole survey (what ended 1 in 10 intercept runs)."""
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].command_script[300] = [None] * 5 + [0]  # MISSION_START
        fast = AdapterConfig(request_streams=False, heartbeat_timeout_s=1.0,
                             command_timeout_s=0.05)
        assert fast.command_retries == 7
        async with DroneAdapter(link, 1, config=fast) as drone:
            ack = await drone.start_mission()
            assert ack.attempts == 6 and len(fv.vehicles[1].commands_seen) == 6
        fv.vehicles[1].commands_seen.clear()  # the script counts from the first seen
        few = AdapterConfig(request_streams=False, heartbeat_timeout_s=1.0,
                            command_timeout_s=0.05, command_retries=3)
        async with DroneAdapter(link, 1, config=few) as drone:
            with pytest.raises(CommandError, match="after 4 attempts") as info:
                await drone.start_mission()
            assert info.value.result == CommandResult.TIMEOUT
    with pytest.raises(Exception, match="command_retries must be >= 0"):
        AdapterConfig(command_retries=-1)
    with pytest.raises(Exception, match="command_timeout_s must be > 0"):
        AdapterConfig(command_timeout_s=0.0)


async def test_in_progress_extends_the_wait() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].command_script[22] = [CommandResult.IN_PROGRESS]  # final ACK after 0.3 s
        async with DroneAdapter(link, 1, config=CFG) as drone:
            ack = await drone.command(22, timeout_s=0.2, retries=0)
            assert ack.progress == 75 and ack.attempts == 1


async def test_set_mode_encoding_per_autopilot() -> None:
    for ap in (modes.MAV_AUTOPILOT_PX4, modes.MAV_AUTOPILOT_ARDUPILOTMEGA):
        async with (
            FakeVehicle([1], autopilot=ap) as fv,
            open_link(fv.url, gcs_heartbeat_hz=20) as link,
            DroneAdapter(link, 1, config=CFG) as drone,
        ):
            await drone.set_mode("RTL")
            assert fv.vehicles[1].custom_mode == modes.encode_mode(ap, "RTL")[1]
            with pytest.raises(MavlinkError, match="NOSUCHMODE"):
                await drone.set_mode("NOSUCHMODE")


async def test_takeoff_altitude_per_autopilot() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=CFG) as drone:
            assert drone.home_global is None
            await drone.takeoff(10.0)  # PX4 wants AMSL: the adapter asks for HOME_POSITION
            assert drone.state.home == pytest.approx((47.0, 8.0, 400.0))
            assert fv.vehicles[1].commands_seen[-1].param7 == pytest.approx(410.0)
            with pytest.raises(MavlinkError, match="positive"):
                await drone.takeoff(math.nan)
    async with FakeVehicle([1], autopilot=modes.MAV_AUTOPILOT_ARDUPILOTMEGA) as fv:
        async with open_link(fv.url, gcs_heartbeat_hz=20) as link:
            async with DroneAdapter(link, 1, config=CFG) as drone:
                await drone.takeoff(10.0)  # ArduPilot: relative altitude, no home needed
                seen = fv.vehicles[1].commands_seen
                assert seen[-1].command == 22 and seen[-1].param7 == pytest.approx(10.0)
                # ArduCopter takes off only in GUIDED: the mode is switched first
                assert (seen[-2].command, seen[-2].param2) == (176, 4)
                await drone.wait_for(lambda s: s.mode == "GUIDED", timeout_s=3.0)
                await drone.takeoff(5.0)  # already GUIDED: no second mode switch
                assert [c.command for c in seen[-2:]] == [22, 22]


async def test_takeoff_without_home_is_a_named_error() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        fv.vehicles[1].command_script[512] = [None]  # never answers REQUEST_MESSAGE
        cfg = AdapterConfig(request_streams=False, home_timeout_s=0.2)
        async with DroneAdapter(link, 1, config=cfg) as drone:
            with pytest.raises(MavlinkError, match="home altitude"):
                await drone.takeoff(10.0)
            assert not any(c.command == 22 for c in fv.vehicles[1].commands_seen)


async def test_bad_command_arguments_are_named() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=CFG) as drone:
            with pytest.raises(MavlinkError, match="at most 7"):
                await drone.command(ARM, *range(8))


async def test_cancellation_cleans_up() -> None:
    async with FakeVehicle([1]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        # cancelled while waiting for a heartbeat that never comes: nothing stays attached
        waiting = asyncio.create_task(DroneAdapter(link, 7, config=CFG).__aenter__())
        await asyncio.sleep(0)
        waiting.cancel()
        with pytest.raises(asyncio.CancelledError):
            await waiting
        assert link._listeners.get(7) == []
        fv.vehicles[1].command_script[ARM] = [None, 0]
        async with DroneAdapter(link, 1, config=CFG) as drone:
            arrived = asyncio.Event()
            fv.on_message = lambda m: arrived.set() if m.get_type() == "COMMAND_LONG" else None
            pending = asyncio.create_task(drone.command(ARM, 1, timeout_s=5.0, retries=0))
            await asyncio.wait_for(arrived.wait(), 2)
            pending.cancel()
            with pytest.raises(asyncio.CancelledError):
                await pending
            assert drone._inboxes == {}
            ack = await drone.command(ARM, 1, timeout_s=1.0)  # the lock was released
            assert ack.result == CommandResult.ACCEPTED
