"""Link faults (loss, duplication, delay, reordering), signing, a dead link, GPS loss.

Loss is measured the way a ground station sees it: gaps in the MAVLink sequence numbers
of the frames that arrive. Bounds are 4.5 binomial standard deviations.
"""

from __future__ import annotations

import asyncio
import copy
import json
import math
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sitl.fleet import SimFleet
from sitl.link import FaultyPipe
from sitl.scenario import load_scenario, scenario_path

sys.path.insert(0, str(Path(__file__).parent))
from sitl_gcs import RawGcs  # noqa: E402

NAN = float("nan")
KEY = bytes(range(32))


def tiny(**link: float) -> Any:
    d = json.loads(scenario_path("tiny").read_text())
    d = copy.deepcopy(d)
    d["vehicles"] = d["vehicles"][:1]
    if link:
        d["vehicles"][0]["link"] = link
    return load_scenario(d)


@asynccontextmanager
async def connected(scenario: Any, **kw: Any) -> AsyncIterator[tuple[SimFleet, RawGcs]]:
    key = kw.pop("gcs_key", None)
    async with SimFleet(scenario, speedup=0, base_port=0, **kw) as fleet:
        g = await RawGcs.connect(fleet.ports[1], key=key)
        g.heartbeat()
        try:
            yield fleet, g
        finally:
            g.close()


def seq_stats(msgs: list[Any]) -> tuple[int, int, int, int]:
    """(received, lost, duplicates, out_of_order) from MAVLink sequence numbers."""
    lost = dup = ooo = 0
    prev = None
    for m in msgs:
        s = m.get_seq()
        if prev is not None:
            d = (s - prev) % 256
            if d == 0:
                dup += 1
                continue
            if d > 128:
                ooo += 1
                continue
            lost += d - 1
        prev = s
    return len(msgs), lost, dup, ooo


def test_faulty_pipe_statistics() -> None:
    rng = np.random.default_rng(5)
    pipe = FaultyPipe(10.0, rng, duplicate_pct=5.0)
    n = 20_000
    out = sum(len(pipe.push(b"x", 0)) for _ in range(n))
    sd = math.sqrt(n * 0.1 * 0.9)
    assert abs(pipe.lost - 0.1 * n) < 4.5 * sd
    assert out == n - pipe.lost + pipe.duplicated
    delayed = FaultyPipe(0.0, rng, delay_ms=100.0)
    assert delayed.push(b"a", 1_000_000) == []
    assert delayed.due(1_050_000) == []
    assert delayed.due(1_100_000) == [b"a"]
    reorder = FaultyPipe(0.0, rng, reorder_pct=30.0, delay_ms=1.0)
    for i in range(200):
        reorder.push(bytes([i]), i * 1000)
    released = reorder.due(10_000_000)
    assert sorted(released) == [bytes([i]) for i in range(200)]
    assert released != sorted(released)


async def test_ten_percent_loss_seen_in_sequence_gaps() -> None:
    async with connected(tiny(loss_pct=10.0, uplink_loss_pct=0.0)) as (fleet, g):
        await fleet.step_until(60.0)
        await fleet.step_until(60.1)
        frames = [m for m in g.received if m.get_srcSystem() == 1]
        _, lost, dup, _ = seq_stats(frames)
        total = len(frames) + lost
        assert total > 1500
        sd = math.sqrt(total * 0.1 * 0.9)
        assert abs(lost - 0.1 * total) < 4.5 * sd, (lost, total)
        assert dup == 0
        ep = fleet.vehicle(1).endpoint
        assert ep is not None and ep.stats.tx_lost == pytest.approx(lost, abs=3)


async def test_duplication_and_reordering() -> None:
    async with connected(tiny(duplicate_pct=20.0, reorder_pct=10.0, delay_ms=5.0)) as (f, g):
        await f.step_until(30.0)
        await f.step_until(30.2)
        n, lost, dup, ooo = seq_stats(g.received)
        assert n > 800
        assert abs(dup - 0.2 * n / 1.2) < 4.5 * math.sqrt(n * 0.2 * 0.8)
        assert ooo > 0


async def test_delay_is_in_sim_time() -> None:
    async with connected(tiny(delay_ms=300.0)) as (fleet, g):
        await fleet.step_until(10.0)
        g.received.clear()
        await fleet.step_until(10.02)
        await fleet.step_until(10.04)
        ages = [
            fleet.sim_time_us / 1000 - m.time_boot_ms
            for m in g.received
            if m.get_type() == "LOCAL_POSITION_NED"
        ]
        assert ages and all(290 <= a <= 360 for a in ages), ages


async def test_signing_rejects_unsigned_and_wrong_keys() -> None:
    async with connected(tiny(), signing_key=KEY, gcs_key=KEY) as (fleet, g):
        m = g.m
        v = fleet.vehicle(1)
        plain = RawGcs.__new__(RawGcs)
        RawGcs.__init__(plain)
        unsigned = m.MAVLink_command_long_message(1, 1, 400, 0, 1, NAN, 0, 0, 0, 0, 0)
        g.send_raw(unsigned.pack(plain.mav))
        wrong = RawGcs.__new__(RawGcs)
        RawGcs.__init__(wrong, key=bytes(32))
        # its own link id: pymavlink records a stream's timestamp before checking the
        # signature, so a forged frame on our stream would block our next real one
        wrong.mav.signing.link_id = 7
        g.send_raw(
            m.MAVLink_command_long_message(1, 1, 400, 0, 1, NAN, 0, 0, 0, 0, 0).pack(wrong.mav)
        )
        g.send(m.MAVLink_command_long_message(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
        ackmsg = await g.recv("COMMAND_ACK")
        assert ackmsg.command == 31000  # the unsigned / wrongly signed arm got no answer
        assert ackmsg.get_signed()  # and what the vehicle sends is signed with the key
        assert not v.autopilot.armed
        assert v.stats.rx_bad_signature == 2
        g.send(m.MAVLink_command_long_message(1, 1, 400, 0, 1, NAN, 0, 0, 0, 0, 0))
        assert (await g.recv("COMMAND_ACK")).result == m.MAV_RESULT_ACCEPTED
        assert v.autopilot.armed


async def test_a_forged_future_frame_on_our_stream_costs_the_real_gcs_nothing() -> None:
    """The attack pymavlink's record-then-verify check allowed: a wrongly signed frame on
    the ground station's own stream (same link id, sysid, compid) with a far-future
    timestamp. The vehicle must still answer every genuine command after it."""
    async with connected(tiny(), signing_key=KEY, gcs_key=KEY) as (fleet, g):
        m = g.m
        v = fleet.vehicle(1)
        forger = RawGcs.__new__(RawGcs)
        RawGcs.__init__(forger, key=bytes(32))  # another key, the ground station's ids
        forger.mav.signing.timestamp = 2**48 - 10  # far in the future
        g.send_raw(
            m.MAVLink_command_long_message(1, 1, 400, 0, 1, NAN, 0, 0, 0, 0, 0).pack(forger.mav)
        )
        for i in range(5):  # genuine commands after the forged one, all answered
            g.send(m.MAVLink_command_long_message(1, 1, 31000, i, 0, 0, 0, 0, 0, 0, 0))
            assert (await g.recv("COMMAND_ACK")).command == 31000
        assert not v.autopilot.armed
        assert v.stats.rx_refused == {"bad_signature": 1}
        g.send(m.MAVLink_command_long_message(1, 1, 400, 0, 1, NAN, 0, 0, 0, 0, 0))
        assert (await g.recv("COMMAND_ACK")).result == m.MAV_RESULT_ACCEPTED
        assert v.autopilot.armed


async def test_vehicle_signing_clock_follows_wall_time() -> None:
    """Frames the vehicle signs carry wall-clock timestamps, not setup time + 1 per frame."""
    async with connected(tiny(), signing_key=KEY, gcs_key=KEY) as (fleet, g):
        await fleet.step_until(2.0)
        await g.recv("HEARTBEAT")
        v = fleet.vehicle(1)
        hour_later_us = time.time_ns() // 1000 + 3_600_000_000
        assert v._signer is not None
        v._signer._clock_us = lambda: hour_later_us  # an hour passes with no frame sent
        v.send(g.m.MAVLink_statustext_message(6, b"clock"))
        msg = await g.recv("STATUSTEXT")
        sent = int.from_bytes(msg.get_msgbuf()[-12:-6], "little")
        assert sent == (hour_later_us - 1_420_070_400_000_000) // 10


async def test_dead_link_and_revival() -> None:
    async with connected(tiny()) as (fleet, g):
        v = fleet.vehicle(1)
        await fleet.step_until(2.0)
        await g.recv("HEARTBEAT")
        v.kill_link()
        g.send(g.m.MAVLink_command_long_message(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
        await fleet.step_until(5.0)
        dead_since = len(g.received)
        await fleet.step_until(8.0)
        assert len(g.received) == dead_since
        assert v.endpoint is not None and v.endpoint.stats.rx_dead >= 1
        v.revive_link()
        g.heartbeat()
        await fleet.step_until(10.0)
        hb = await g.recv("HEARTBEAT", where=lambda x: True)
        assert hb.get_srcSystem() == 1
        assert not any(x.get_type() == "COMMAND_ACK" for x in g.received)


async def test_gps_loss_stops_global_position() -> None:
    d = json.loads(scenario_path("tiny").read_text())
    d["vehicles"] = d["vehicles"][:1]
    d["vehicles"][0]["gps"] = {"enabled": True, "loss_at_s": 3.0}
    d["vehicles"][0]["odometry"] = {"drift_m_per_sqrt_s": 0.1}
    async with connected(load_scenario(d)) as (fleet, g):
        await fleet.step_until(6.0)
        await fleet.step_until(6.05)
        glob = [m.time_boot_ms for m in g.received if m.get_type() == "GLOBAL_POSITION_INT"]
        assert glob and max(glob) <= 3000
        fixes = [m.fix_type for m in g.received if m.get_type() == "GPS_RAW_INT"]
        assert fixes[0] == 3 and fixes[-1] < 2
        assert any(m.get_type() == "STATUSTEXT" and "GPS lost" in m.text for m in g.received)
        sys_status = [m for m in g.received if m.get_type() == "SYS_STATUS"][-1]
        assert sys_status.onboard_control_sensors_present & 32
        assert not sys_status.onboard_control_sensors_health & 32


async def test_uplink_loss_drops_commands() -> None:
    async with connected(tiny(loss_pct=0.0, uplink_loss_pct=25.0)) as (fleet, g):
        m = g.m
        v = fleet.vehicle(1)
        ep = v.endpoint
        assert ep is not None
        for burst in range(30):  # in bursts the receiving socket buffer can hold
            for _ in range(20):
                g.send(m.MAVLink_command_long_message(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
            async with asyncio.timeout(5):
                while ep.stats.rx_datagrams < 1 + 20 * (burst + 1):
                    await fleet.step_until(fleet.sim_time_s + 0.02)  # serves the socket
        n = ep.stats.rx_datagrams
        assert n == 601  # 600 commands + the heartbeat: none lost on the way
        lost = ep.stats.rx_lost
        assert abs(lost - 0.25 * n) < 4.5 * math.sqrt(n * 0.25 * 0.75)
        assert v.stats.rx_messages == n - lost
        cmd_for = m.MAVLINK_MSG_ID_SYSTEM_TIME
        while True:  # a barrier (retried, it may be lost too): all ACKs are in after it
            g.send(m.MAVLink_command_long_message(1, 1, 512, 0, cmd_for, 0, 0, 0, 0, 0, 0))
            try:
                await g.recv("COMMAND_ACK", timeout_s=0.5, where=lambda x: x.command == 512)
                break
            except TimeoutError:
                continue
        acks = [x for x in g.received if x.get_type() == "COMMAND_ACK" and x.command == 31000]
        assert len(acks) == v.stats.commands_unsupported


async def test_uplink_delay_holds_commands_in_sim_time() -> None:
    async with connected(tiny(delay_ms=100.0, uplink_delay_ms=250.0)) as (fleet, g):
        m = g.m
        v = fleet.vehicle(1)
        await fleet.step_until(1.0)
        g.send(m.MAVLink_command_long_message(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
        ep = v.endpoint
        assert ep is not None
        while ep.stats.rx_datagrams < 2:  # heartbeat + command arrived at the socket
            await fleet.step_until(fleet.sim_time_s + 0.02)
        t_rx = fleet.sim_time_s
        assert v.stats.commands == 0  # held by the uplink delay
        await fleet.step_until(t_rx + 0.2)
        assert v.stats.commands == 0
        await fleet.step_until(t_rx + 0.3)
        assert v.stats.commands == 1
        await fleet.step_until(t_rx + 0.45)
        ackmsg = await g.recv("COMMAND_ACK", timeout_s=2.0)
        assert ackmsg.command == 31000
