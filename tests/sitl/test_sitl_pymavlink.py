"""pymavlink's own mavutil connects to a sitl vehicle and gets heartbeats and a position.

mavutil blocks, so it runs in a worker thread (asyncio.to_thread) while the fleet runs in
the event loop; every blocking call has a timeout.
"""

from __future__ import annotations

import asyncio

import pytest

from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path


def _talk(port: int) -> tuple[object, object, object]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = conn.wait_heartbeat(timeout=5)
        pos = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
        conn.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        return hb, pos, ack
    finally:
        conn.close()


async def test_mavutil_gets_heartbeat_and_position() -> None:
    async with SimFleet(load_scenario(scenario_path("tiny")), speedup=5.0, base_port=0) as fleet:
        hb, pos, ack = await asyncio.wait_for(asyncio.to_thread(_talk, fleet.ports[1]), 20.0)
    assert hb is not None and hb.get_srcSystem() == 1  # type: ignore[attr-defined]
    assert pos is not None
    lat0, lon0, _ = fleet.truth.origin.to_geodetic(fleet.truth.position_world_m(1))
    assert pos.lat / 1e7 == pytest.approx(lat0, abs=3e-5)  # type: ignore[attr-defined]
    assert pos.lon / 1e7 == pytest.approx(lon0, abs=3e-5)  # type: ignore[attr-defined]
    assert ack is not None and ack.result == 0  # type: ignore[attr-defined]
