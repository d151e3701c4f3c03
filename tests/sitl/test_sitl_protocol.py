"""The vehicle side of MAVLink: commands, params, streams, mission protocol, filtering.

A raw-dialect ground station (tests/sitl/gcs.py) talks to a paused fleet (speedup 0):
protocol answers come straight from the datagram handler, so nothing waits on sim time;
telemetry is produced only where a test steps the fleet.
"""

from __future__ import annotations

import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from droneswarm.mavlink.dialect import load_dialect
from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path

sys.path.insert(0, str(Path(__file__).parent))
from sitl_gcs import RawGcs  # noqa: E402

NAN = float("nan")


@pytest.fixture
async def fleet() -> AsyncIterator[SimFleet]:
    async with SimFleet(load_scenario(scenario_path("tiny")), speedup=0, base_port=0) as f:
        yield f


@pytest.fixture
async def gcs(fleet: SimFleet) -> AsyncIterator[RawGcs]:
    g = await RawGcs.connect(fleet.ports[1])
    g.heartbeat()
    await fleet.step_until(1.5)  # one heartbeat out
    await g.recv("HEARTBEAT")
    yield g
    g.close()


def cmd(g: RawGcs, command: int, *params: float, target: int = 1) -> None:
    p = list(params) + [NAN] * (7 - len(params))
    g.send(g.m.MAVLink_command_long_message(target, 1, command, 0, *p))


async def ack(g: RawGcs, command: int) -> Any:
    return await g.recv("COMMAND_ACK", where=lambda m: m.command == command)


async def barrier(g: RawGcs) -> None:
    """Everything the vehicle sent before now has arrived (UDP on loopback keeps order)."""
    cmd(g, 512, g.m.MAVLINK_MSG_ID_SYSTEM_TIME)
    await ack(g, 512)


async def test_heartbeat_identity(gcs: RawGcs) -> None:
    m = gcs.m
    hb = next(x for x in gcs.received if x.get_type() == "HEARTBEAT")
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == m.MAV_TYPE_QUADROTOR and hb.autopilot == m.MAV_AUTOPILOT_PX4
    assert hb.get_header().mlen > 0 and hb._header.incompat_flags is not None  # MAVLink 2


async def test_autopilot_version_capabilities(gcs: RawGcs) -> None:
    m = gcs.m
    cmd(gcs, 512, 148)
    assert (await ack(gcs, 512)).result == m.MAV_RESULT_ACCEPTED
    av = await gcs.recv("AUTOPILOT_VERSION")
    assert av.capabilities & m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert av.capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    cmd(gcs, 520, 1)  # the legacy request
    assert (await ack(gcs, 520)).result == m.MAV_RESULT_ACCEPTED
    await gcs.recv("AUTOPILOT_VERSION")


async def test_every_command_is_acked_unsupported_ones_too(gcs: RawGcs, fleet: SimFleet) -> None:
    m = gcs.m
    cmd(gcs, 31000)  # MAV_CMD_USER_1
    assert (await ack(gcs, 31000)).result == m.MAV_RESULT_UNSUPPORTED
    cmd(gcs, 12345)
    assert (await ack(gcs, 12345)).result == m.MAV_RESULT_UNSUPPORTED
    cmd(gcs, 400, 0)  # disarm when disarmed: fine
    assert (await ack(gcs, 400)).result == m.MAV_RESULT_ACCEPTED
    cmd(gcs, 22)  # takeoff while disarmed
    assert (await ack(gcs, 22)).result == m.MAV_RESULT_DENIED
    cmd(gcs, 300)  # mission start without a mission
    assert (await ack(gcs, 300)).result == m.MAV_RESULT_DENIED
    gcs.send(m.MAVLink_command_int_message(1, 1, 0, 400, 0, 0, 1, NAN, NAN, NAN, 0, 0, NAN))
    assert (await ack(gcs, 400)).result == m.MAV_RESULT_ACCEPTED
    assert fleet.vehicle(1).autopilot.armed


async def test_messages_for_another_sysid_are_ignored(gcs: RawGcs, fleet: SimFleet) -> None:
    m = gcs.m
    v = fleet.vehicle(1)
    cmd(gcs, 400, 1, target=2)  # arm vehicle 2, sent to vehicle 1's port
    gcs.send(m.MAVLink_param_request_list_message(7, 1))
    cmd(gcs, 31000, target=1)  # then something that is for us
    assert (await ack(gcs, 31000)).result == m.MAV_RESULT_UNSUPPORTED
    assert not any(x.get_type() == "COMMAND_ACK" and x.command == 400 for x in gcs.received)
    assert not any(x.get_type() == "PARAM_VALUE" for x in gcs.received)
    assert not v.autopilot.armed
    assert v.stats.rx_ignored_target == 2
    cmd(gcs, 400, 1, target=0)  # broadcast is for everyone
    assert (await ack(gcs, 400)).result == m.MAV_RESULT_ACCEPTED


async def test_params_list_read_set(gcs: RawGcs, fleet: SimFleet) -> None:
    m = gcs.m
    gcs.send(m.MAVLink_param_request_list_message(1, 1))
    first = await gcs.recv("PARAM_VALUE")
    names = {first.param_id}
    while len(names) < first.param_count:
        names.add((await gcs.recv("PARAM_VALUE")).param_id)
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "NAV_ACC_RAD", "MAV_SYS_ID"} <= names
    gcs.send(m.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 12.5, 9))
    pv = await gcs.recv("PARAM_VALUE", where=lambda x: x.param_id == "MIS_TAKEOFF_ALT")
    assert pv.param_value == pytest.approx(12.5)
    gcs.send(m.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    pv = await gcs.recv("PARAM_VALUE", where=lambda x: x.param_id == "MIS_TAKEOFF_ALT")
    assert pv.param_value == pytest.approx(12.5)
    gcs.send(m.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert (await gcs.recv("PARAM_VALUE")).param_index == 0
    gcs.send(m.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    st = await gcs.recv("STATUSTEXT")
    assert "NO_SUCH_PARAM" in st.text
    assert fleet.vehicle(1).params.get("MIS_TAKEOFF_ALT") == 12.5


async def test_set_message_interval_and_data_streams(gcs: RawGcs, fleet: SimFleet) -> None:
    m = gcs.m
    cmd(gcs, 511, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)  # 50 Hz
    assert (await ack(gcs, 511)).result == m.MAV_RESULT_ACCEPTED
    cmd(gcs, 511, m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1)  # off
    await ack(gcs, 511)
    t0_ms = fleet.sim_time_us // 1000
    await fleet.step_until(t0_ms / 1000 + 2.0)
    end_ms = fleet.sim_time_us // 1000
    await barrier(gcs)
    n_local = sum(
        x.get_type() == "LOCAL_POSITION_NED" and t0_ms < x.time_boot_ms <= end_ms
        for x in gcs.received
    )
    n_global = sum(
        x.get_type() == "GLOBAL_POSITION_INT" and x.time_boot_ms > t0_ms for x in gcs.received
    )
    assert n_local == 100  # 2 s at 50 Hz, no link faults in this scenario
    assert n_global == 0
    gcs.send(m.MAVLink_request_data_stream_message(1, 1, 6, 2, 1))  # POSITION at 2 Hz
    t1_ms = fleet.sim_time_us // 1000
    await fleet.step_until(t1_ms / 1000 + 5.0)
    end_ms = fleet.sim_time_us // 1000
    await barrier(gcs)
    n_global = sum(
        x.get_type() == "GLOBAL_POSITION_INT" and x.time_boot_ms > t1_ms for x in gcs.received
    )
    assert 9 <= n_global <= 11
    cmd(gcs, 511, 9999, 1000)  # a message it cannot stream
    assert (await ack(gcs, 511)).result == m.MAV_RESULT_UNSUPPORTED


def _items(m: Any, n: int) -> list[Any]:
    return [
        m.MAVLink_mission_item_int_message(
            1, 1, i, 6, 16, 0, 1, 0.0, 2.0, 0.0, NAN, 473977420 + 100 * i, 85455940, 10.0 + i, 0
        )
        for i in range(n)
    ]


async def upload(g: RawGcs, items: list[Any], skip_first_request_of: int | None = None) -> Any:
    return await g.upload_mission(items, lose_request_of=skip_first_request_of)


async def test_mission_upload_download_clear(gcs: RawGcs, fleet: SimFleet) -> None:
    m = gcs.m
    items = _items(m, 4)
    res = await upload(gcs, items, skip_first_request_of=2)
    assert res.type == m.MAV_MISSION_ACCEPTED
    stored = fleet.vehicle(1).missions.missions[0]
    assert [(i.seq, i.x, i.z) for i in stored] == [(i.seq, i.x, i.z) for i in items]
    # download with MISSION_REQUEST_INT
    gcs.send(m.MAVLink_mission_request_list_message(1, 1, 0))
    assert (await gcs.recv("MISSION_COUNT")).count == 4
    for i in range(4):
        gcs.send(m.MAVLink_mission_request_int_message(1, 1, i, 0))
        it = await gcs.recv("MISSION_ITEM_INT")
        assert (it.seq, it.x, it.y, it.z, it.param2) == (i, items[i].x, items[i].y, items[i].z, 2.0)
    gcs.send(m.MAVLink_mission_ack_message(1, 1, 0, 0))
    # the legacy request gets the legacy (float) item
    gcs.send(m.MAVLink_mission_request_message(1, 1, 1, 0))
    legacy = await gcs.recv("MISSION_ITEM")
    assert legacy.x == pytest.approx(items[1].x / 1e7)
    gcs.send(m.MAVLink_mission_request_int_message(1, 1, 9, 0))
    bad = await gcs.recv("MISSION_ACK")
    assert bad.type == m.MAV_MISSION_INVALID_SEQUENCE
    # set current
    gcs.send(m.MAVLink_mission_set_current_message(1, 1, 2))
    cur = await gcs.recv("MISSION_CURRENT", where=lambda x: x.seq == 2)
    assert cur.total == 4
    # clear
    gcs.send(m.MAVLink_mission_clear_all_message(1, 1, 0))
    assert (await gcs.recv("MISSION_ACK")).type == m.MAV_MISSION_ACCEPTED
    gcs.send(m.MAVLink_mission_request_list_message(1, 1, 0))
    assert (await gcs.recv("MISSION_COUNT")).count == 0


async def test_mission_with_unsupported_item_is_refused(gcs: RawGcs, fleet: SimFleet) -> None:
    m = gcs.m
    items = _items(m, 3)
    items[1] = m.MAVLink_mission_item_int_message(1, 1, 1, 2, 999, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    res = await upload(gcs, items)
    assert res.type == m.MAV_MISSION_UNSUPPORTED
    assert fleet.vehicle(1).missions.missions[0] == []
    items = _items(m, 2)
    items[0] = m.MAVLink_mission_item_int_message(1, 1, 0, 12, 16, 0, 1, 0, 0, 0, 0, 0, 0, 10, 0)
    res = await upload(gcs, items)
    assert res.type == m.MAV_MISSION_UNSUPPORTED_FRAME


async def test_duplicate_item_gets_the_expected_request(gcs: RawGcs) -> None:
    m = gcs.m
    items = _items(m, 3)
    gcs.send(m.MAVLink_mission_count_message(1, 1, 3, 0))
    assert (await gcs.recv("MISSION_REQUEST_INT")).seq == 0
    gcs.send(items[0])
    assert (await gcs.recv("MISSION_REQUEST_INT")).seq == 1
    gcs.send(items[0])  # a duplicate
    assert (await gcs.recv("MISSION_REQUEST_INT")).seq == 1
    gcs.send(items[1])
    assert (await gcs.recv("MISSION_REQUEST_INT")).seq == 2
    gcs.send(items[2])
    assert (await gcs.recv("MISSION_ACK")).type == m.MAV_MISSION_ACCEPTED
    gcs.send(items[2])  # our ACK "was lost": the last item again gets the ACK again
    assert (await gcs.recv("MISSION_ACK")).type == m.MAV_MISSION_ACCEPTED


async def test_garbage_is_counted_and_the_vehicle_keeps_answering(
    gcs: RawGcs, fleet: SimFleet
) -> None:
    m = gcs.m
    good = m.MAVLink_command_long_message(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs.mav)
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # CRC error
    gcs.send_raw(bytes(corrupt))
    gcs.send_raw(b"\xfd\x05garbage\x00\x01\x02")
    gcs.send_raw(bytes(range(256)))
    gcs.send_raw(good)
    assert (await ack(gcs, 31000)).result == m.MAV_RESULT_UNSUPPORTED
    assert fleet.vehicle(1).stats.rx_bad_data >= 2


async def test_modes_guided_commands_and_timesync(gcs: RawGcs, fleet: SimFleet) -> None:
    m = gcs.m
    from droneswarm.mavlink import modes

    v = fleet.vehicle(1)
    ap = v.autopilot
    cmd(gcs, 400, 1)
    await ack(gcs, 400)
    base, custom = modes.encode_mode(modes.MAV_AUTOPILOT_PX4, "TAKEOFF")
    main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
    cmd(gcs, 176, base, main, sub)  # MAVSDK's PX4 DO_SET_MODE: param2 main, param3 sub
    assert (await ack(gcs, 176)).result == m.MAV_RESULT_ACCEPTED
    assert ap.mode == "TAKEOFF"
    await fleet.step_until(fleet.sim_time_s + 8.0)
    assert ap.mode == "GUIDED" and -fleet.truth.position_world_m(1)[2] > 9.0
    await barrier(gcs)
    hb = [x for x in gcs.received if x.get_type() == "HEARTBEAT"][-1]
    assert modes.decode_mode(hb.autopilot, hb.base_mode, hb.custom_mode) == "GUIDED"
    assert hb.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED
    gcs.send(
        m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0b110111111000, 5.0, -3.0, -12.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    await barrier(gcs)
    await fleet.step_until(fleet.sim_time_s + 10.0)
    assert np.allclose(fleet.truth.position_world_m(1), [5.0, -3.0, -12.0], atol=0.3)
    lat, lon, alt = fleet.truth.origin.to_geodetic(np.array([-4.0, 6.0, -15.0]))
    gcs.send(
        m.MAVLink_command_int_message(
            1, 1, 5, 192, 0, 0, -1, 1, 0, NAN, round(lat * 1e7), round(lon * 1e7), alt
        )
    )
    assert (await ack(gcs, 192)).result == m.MAV_RESULT_ACCEPTED
    await fleet.step_until(fleet.sim_time_s + 10.0)
    assert np.allclose(fleet.truth.position_world_m(1), [-4.0, 6.0, -15.0], atol=0.3)
    gcs.send(m.MAVLink_timesync_message(0, 123456789))
    ts = await gcs.recv("TIMESYNC")
    assert ts.ts1 == 123456789 and ts.tc1 == fleet.sim_time_us * 1000
    cmd(gcs, 410)  # GET_HOME_POSITION
    assert (await ack(gcs, 410)).result == m.MAV_RESULT_ACCEPTED
    home = await gcs.recv("HOME_POSITION")
    assert home.latitude == round(v.home_geo.lat_deg * 1e7)
    cmd(gcs, 21)  # land
    assert (await ack(gcs, 21)).result == m.MAV_RESULT_ACCEPTED
    await fleet.step_until(fleet.sim_time_s + 30.0)
    assert not ap.armed and not ap.in_air
    await barrier(gcs)
    ext = [x for x in gcs.received if x.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert ext.landed_state == m.MAV_LANDED_STATE_ON_GROUND


async def test_push_to_reaches_a_listener_that_never_spoke() -> None:
    import asyncio
    import socket

    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.setblocking(False)
    addr = listener.getsockname()
    loop = asyncio.get_running_loop()
    try:
        scen = load_scenario(scenario_path("tiny"))
        async with SimFleet(scen, speedup=0, base_port=0, push_to=(addr,)) as fleet:
            await fleet.step_until(1.1)
            data = await asyncio.wait_for(loop.sock_recv(listener, 300), 5.0)
            m = load_dialect()
            (msg,) = m.MAVLink(None).parse_buffer(data)
            assert msg.get_srcSystem() in (1, 2)
    finally:
        listener.close()
