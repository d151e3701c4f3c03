"""Fixtures for the mission tests.

A scripted stand-in vehicle for MAVSDK: a UDP socket that answers with HEARTBEATs.

MAVSDK's MissionRaw plugin (and its .plan importer) needs a discovered System; a vehicle
that only sends HEARTBEAT (compid 1, the autopilot type chosen by the test) is enough.
Binds 127.0.0.1 port 0; MAVSDK connects with udpout:// to it.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import pytest

from droneswarm.mavlink.dialect import load_dialect


class _Beacon(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.peer: tuple[str, int] | None = None
        self.heard = asyncio.Event()

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peer = addr
        self.heard.set()


@asynccontextmanager
async def heartbeat_vehicle(autopilot: int, sysid: int = 1) -> AsyncIterator[int]:
    """Yields the UDP port; sends HEARTBEAT at 10 Hz to whoever talked to it."""
    d: Any = load_dialect()
    mav = d.MAVLink(None, srcSystem=sysid, srcComponent=1)
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(_Beacon, local_addr=("127.0.0.1", 0))

    async def beat() -> None:
        await proto.heard.wait()
        while True:
            msg = mav.heartbeat_encode(d.MAV_TYPE_QUADROTOR, autopilot, 0, 0, d.MAV_STATE_STANDBY)
            transport.sendto(msg.pack(mav), proto.peer)
            await asyncio.sleep(0.1)  # the heartbeat period, not a wait for something

    task = asyncio.create_task(beat())
    try:
        yield transport.get_extra_info("sockname")[1]
    finally:
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass
        transport.close()


@pytest.fixture
def fake_vehicle():  # type: ignore[no-untyped-def]
    """heartbeat_vehicle as a fixture: `async with fake_vehicle(autopilot) as port:`."""
    return heartbeat_vehicle
