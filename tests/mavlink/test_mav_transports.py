"""Each URL scheme moves frames: udpin, tcpout (with reconnect), serial (a pty), tlog replay
(time follows the file, so link health does too), and feed replay of a raw tap."""

from __future__ import annotations

import asyncio
import os
import socket
import struct
from pathlib import Path

import pytest
from mav_fake_vehicle import D

from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import LinkError
from droneswarm.mavlink.events import LinkEvent, PoseEvent
from droneswarm.mavlink.raw import RawFrame
from droneswarm.mavlink.transport import TlogLink, UdpLink, open_link

CFG = AdapterConfig(request_streams=False, heartbeat_timeout_s=3.0)


def packer(sysid: int = 1):  # type: ignore[no-untyped-def]
    mav = D.MAVLink(None, srcSystem=sysid, srcComponent=1)

    def pack(msg: object) -> bytes:
        data: bytes = msg.pack(mav)  # type: ignore[attr-defined]
        mav.seq = (mav.seq + 1) % 256
        return data

    return pack


HB = D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3)


def pose(ms: int) -> object:
    return D.MAVLink_local_position_ned_message(ms, ms / 1000, 0, 0, 0, 0, 0)


async def test_udpin_learns_the_vehicle_address_and_replies() -> None:
    pack = packer()
    async with open_link("udpin://127.0.0.1:0", gcs_heartbeat_hz=0) as link:
        assert isinstance(link, UdpLink)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        loop = asyncio.get_running_loop()
        try:
            await loop.sock_sendto(sock, pack(HB), ("127.0.0.1", link.local_port))
            assert await link.wait_heartbeat(1, timeout_s=2) == 1
            await link.send(D.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            data = await asyncio.wait_for(loop.sock_recv(sock, 512), 2)
            (msg,) = D.MAVLink(None).parse_buffer(data)
            assert msg.get_type() == "COMMAND_LONG" and msg.get_srcSystem() == 255
        finally:
            sock.close()


async def test_tcpout_reads_writes_and_reconnects() -> None:
    pack = packer()
    conns: list[asyncio.StreamWriter] = []
    got = asyncio.Queue[bytes]()

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conns.append(writer)
        writer.write(pack(HB) + pack(pose(100)))
        while data := await reader.read(1024):
            got.put_nowait(data)

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        async with open_link(f"tcpout://127.0.0.1:{port}", gcs_heartbeat_hz=0) as link:
            link.reconnect_max_s = 0.2  # type: ignore[attr-defined]
            async with DroneAdapter(link, 1, config=CFG) as drone:
                await drone.send(HB)
                assert D.MAVLink(None).parse_buffer(await asyncio.wait_for(got.get(), 2))
                conns[0].close()  # the server drops us: the link reconnects by itself
                async with drone.events(PoseEvent) as poses:
                    ev = await poses.get(timeout_s=5)  # sent on the new connection
                assert ev.time_us == 100_000 and len(conns) == 2
    finally:
        for w in conns:
            w.close()
        server.close()
        await server.wait_closed()


async def test_tcpout_refused_is_a_link_error() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(LinkError, match="cannot connect"):
        async with open_link(f"tcpout://127.0.0.1:{port}"):
            pass


async def test_serial_over_a_pty() -> None:
    pack = packer()
    master, slave = os.openpty()
    path = os.ttyname(slave)
    try:
        async with open_link(f"serial://{path}:115200", gcs_heartbeat_hz=0) as link:
            os.write(master, pack(HB) + pack(pose(250)))
            async with DroneAdapter(link, 1, config=CFG) as drone:
                assert drone.state.heartbeats == 1
                await drone.send(HB)
                data = await asyncio.wait_for(asyncio.to_thread(os.read, master, 512), 2)
                assert D.MAVLink(None).parse_buffer(data)
    finally:
        os.close(master)
        os.close(slave)


async def test_serial_bad_device_is_named() -> None:
    with pytest.raises(LinkError, match="/dev/does-not-exist"):
        async with open_link("serial:///dev/does-not-exist:57600"):
            pass


def write_tlog(path: Path, records: list[tuple[int, bytes]]) -> None:
    path.write_bytes(b"".join(struct.pack(">Q", t) + f for t, f in records))


async def test_tlog_replay_follows_recorded_time(tmp_path: Path) -> None:
    pack = packer()
    t0 = 1_700_000_000_000_000
    recs: list[tuple[int, bytes]] = []
    for i in range(30):  # 3 s of heartbeats + poses, then a 5 s gap, then 1 s more
        t = t0 + i * 100_000 + (5_000_000 if i >= 20 else 0)
        if i % 10 == 0 or i == 20:
            recs.append((t, pack(HB)))
        recs.append((t, pack(pose(i * 100))))
    write_tlog(tmp_path / "f.tlog", recs)
    async with open_link(f"tlog://{tmp_path / 'f.tlog'}") as link:
        assert isinstance(link, TlogLink)
        assert link.sysids_in_file == {1} and link.stats.frames == 0  # nothing played yet
        async with DroneAdapter(link, 1, config=CFG) as drone:
            events = drone.events(LinkEvent)
            await asyncio.wait_for(link.wait_eof(), 5)
            assert link.now_us() == recs[-1][0]
            downs = []
            while len(events):
                downs.append(events.get_nowait())
            assert [e.up for e in downs] == [True, False, True]
            assert downs[0].reason == "first heartbeat"
            # down at the first frame more than 3 s of file time after the last heartbeat
            assert downs[1].rx_time_us == t0 + 2_000_000 + 5_000_000
            assert downs[2].rx_time_us == t0 + 2_000_000 + 5_000_000 and downs[2].up
            assert link.stats.frames == len(recs)
            assert drone.state.heartbeats == 3 and drone.state.messages == len(recs)


async def test_raw_tap_replays_into_a_feed_link_identically() -> None:
    pack = packer()
    taps: list[RawFrame] = []
    stream = [pack(HB)] + [pack(pose(i * 50)) for i in range(10)]
    async with open_link("feed://live", raw_tap=taps.append) as live:
        async with DroneAdapter(live, 1, config=CFG) as d:
            sub = d.events(PoseEvent)
            for i, f in enumerate(stream):
                live.feed(f, 1000 + i)
            first = [(e.time_us, e.rx_time_us) for e in _drain(sub)]
    async with open_link("feed://replay") as rep:
        for fr in taps:
            if fr.direction == "rx":
                rep.feed(fr.data, fr.time_us)
        # the heartbeat arrived before an adapter existed: it is still known to the link
        async with DroneAdapter(rep, 1, config=CFG) as d2:
            assert d2.state.heartbeats == 1
    assert len(first) == 10 and rep.stats.frames == live.stats.frames == len(stream)
    assert [t for t in taps if t.direction == "tx"] == []  # nothing was sent


def _drain(sub):  # type: ignore[no-untyped-def]
    out = []
    while len(sub):
        out.append(sub.get_nowait())
    return out
