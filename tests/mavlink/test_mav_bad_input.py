"""Malformed, truncated, corrupted, unknown and foreign frames are counted, never raised,
and never cost the valid frames that follow; a fuzz test (hypothesis) checks the same."""

from __future__ import annotations

import asyncio
import logging
import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mav_fake_vehicle import D, FakeVehicle

from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.events import PoseEvent
from droneswarm.mavlink.raw import RawFrame
from droneswarm.mavlink.transport import open_link

TX = {s: D.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2)}


def frame(sysid: int, i: int) -> bytes:
    mav = TX[sysid]
    data: bytes = D.MAVLink_local_position_ned_message(i, float(i), 0, 0, 0, 0, 0).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def heartbeat(sysid: int) -> bytes:
    return D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3).pack(TX[sysid])


async def test_each_kind_of_bad_frame_is_counted_and_skipped(caplog) -> None:  # type: ignore[no-untyped-def]
    caplog.set_level(logging.WARNING)
    taps: list[RawFrame] = []
    async with open_link("feed://bad", raw_tap=taps.append) as link:
        got = []
        link.listen(1, lambda m, t: got.append(m))
        good = [frame(1, i) for i in range(6)]
        crc_bad = bytearray(good[1])
        crc_bad[14] ^= 0x55
        bad_flags = bytearray(good[2])
        bad_flags[2] = 0x80
        unknown = bytearray(D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3).pack(TX[1]))
        unknown[7] = 0xEE  # message id 0xEE_00_00 does not exist
        stream = (
            good[0] + bytes(crc_bad) + good[3] + bytes(bad_flags) + b"\x00\x11garbage"
            + bytes(unknown) + good[4] + good[5][: len(good[5]) - 3]
        )  # fmt: skip
        link.feed(stream, 1_000, boundary=True)
        assert [m.time_boot_ms for m in got] == [0, 3, 4]
        s = link.stats
        assert s.crc_errors == 1
        assert s.bad_frames == 1
        assert s.unknown_ids == 1
        assert s.truncated == 1
        assert s.frames == 3
        assert s.skipped_bytes > 0
        # bytes that failed to parse are on the tap too
        assert taps and taps[0].data == stream and taps[0].direction == "rx"
        assert link.now_us() == 1_000
        assert "crc_errors" in caplog.text and "unknown_ids" in caplog.text


async def test_frame_split_across_stream_chunks() -> None:
    async with open_link("feed://split") as link:
        got = []
        link.listen(None, lambda m, t: got.append((m.time_boot_ms, t)))
        data = b"".join(frame(1, i) for i in range(4))
        for k in range(0, len(data), 7):
            link.feed(data[k : k + 7], 10 + k)
        assert [g[0] for g in got] == [0, 1, 2, 3]
        assert link.stats.errors == 0


async def test_unknown_sysid_is_counted_not_delivered() -> None:
    async with open_link("feed://foreign") as link:
        got = []
        link.listen(1, lambda m, t: got.append(m))
        link.feed(frame(2, 0) + frame(1, 1) + heartbeat(2), 5)
        assert len(got) == 1
        assert link.stats.per_sysid == {2: 2, 1: 1}
        assert link.stats.unrouted == 2
        assert link.sysids_seen() == {2}


async def test_listener_exception_does_not_stop_other_vehicles(caplog) -> None:  # type: ignore[no-untyped-def]
    async with open_link("feed://boom") as link:
        got = []

        def boom(m: object, t: int) -> None:
            raise RuntimeError("consumer bug")

        link.listen(1, boom)
        link.listen(2, lambda m, t: got.append(m))
        link.feed(frame(1, 0) + frame(2, 1), 5)
        assert len(got) == 1 and "consumer bug" in caplog.text


async def test_garbage_on_udp_does_not_hurt_other_vehicle() -> None:
    async with FakeVehicle([1, 2]) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        cfg = AdapterConfig(request_streams=False)
        async with DroneAdapter(link, 1, config=cfg) as d1, DroneAdapter(link, 2, config=cfg) as d2:
            rng = random.Random(5)
            for _ in range(20):
                fv.extra_frames.append(
                    bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
                )
                fv.extra_frames.append(b"\xfd\xff\x00" + bytes(40))  # a frame start that lies
            async with d1.events(PoseEvent) as s1, d2.events(PoseEvent) as s2:
                for _ in range(10):  # garbage goes out before the first of these poses
                    assert (await s1.get(timeout_s=2)).sysid == 1
                    assert (await s2.get(timeout_s=2)).sysid == 2
            assert link.stats.skipped_bytes > 0
            assert d1.state.link_up and d2.state.link_up


# ---- fuzz ---------------------------------------------------------------------------------


def _mutate(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randrange(1, 4)):
        op = rng.randrange(3)
        if op == 0 and b:
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            del b[rng.randrange(len(b)) :]
        else:
            b.insert(rng.randrange(len(b) + 1), rng.choice((0xFD, 0xFE, rng.randrange(256))))
    return bytes(b)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    noise=st.lists(st.binary(max_size=300), max_size=6),
    mutate_seed=st.integers(0, 2**32 - 1),
    n_mutated=st.integers(0, 6),
    chunk=st.integers(1, 400),
)
def test_fuzz_parser_stays_alive_and_delivers_what_follows(
    noise: list[bytes], mutate_seed: int, n_mutated: int, chunk: int
) -> None:
    asyncio.run(_fuzz_once(noise, mutate_seed, n_mutated, chunk))


async def _fuzz_once(noise: list[bytes], mutate_seed: int, n_mutated: int, chunk: int) -> None:
    rng = random.Random(mutate_seed)
    garbage = b"".join(noise) + b"".join(
        _mutate(frame(rng.choice((1, 2)), 9000 + i), rng) for i in range(n_mutated)
    )
    valid = [frame(1 + i % 2, i) for i in range(8)]
    tail = b"".join(valid)
    padding = b"".join(frame(2, 50_000 + i) for i in range(8))  # > one max frame: flushes
    async with open_link("feed://fuzz") as link:
        cfg = AdapterConfig(request_streams=False)
        link.feed(heartbeat(1) + heartbeat(2), 1)
        async with DroneAdapter(link, 1, config=cfg) as d1, DroneAdapter(link, 2, config=cfg) as d2:
            s1, s2 = d1.events(PoseEvent), d2.events(PoseEvent)
            data = garbage + tail + padding
            for k in range(0, len(data), chunk):
                link.feed(data[k : k + chunk], 2 + k)
            seen = {(e.sysid, e.time_us // 1000) for e in _drain(s1) + _drain(s2)}
            # every valid frame after the garbage got through, in its own vehicle's stream
            assert {(1 + i % 2, i) for i in range(8)} <= seen
            assert d1.state.link_up and d2.state.link_up
    # datagram mode (UDP): garbage datagrams, then one valid frame per datagram, no padding
    async with open_link("feed://fuzz-udp") as link:
        got: list[tuple[int, int]] = []
        link.listen(None, lambda m, t: got.append((m.get_srcSystem(), m.time_boot_ms)))
        for k in range(0, len(garbage), chunk):
            link.feed(garbage[k : k + chunk], 1, boundary=True)
        for f in valid:
            link.feed(f, 2, boundary=True)
        assert got[-8:] == [(1 + i % 2, i) for i in range(8)]


def _drain(sub) -> list:  # type: ignore[no-untyped-def, type-arg]
    out = []
    while len(sub):
        out.append(sub.get_nowait())
    return out


async def test_a_decoder_crash_is_counted_and_the_link_goes_on(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    async with open_link("feed://crash") as link:
        got = []
        link.listen(1, lambda m, t: got.append(m.time_boot_ms))
        real = link.mav.decode
        calls = {"n": 0}

        def flaky(buf):  # type: ignore[no-untyped-def]
            calls["n"] += 1
            if calls["n"] <= 2:  # the first frame, on both the fast and the general path
                raise IndexError("decoder bug")
            return real(buf)

        monkeypatch.setattr(link._framer, "_decode", flaky)
        link.feed(frame(1, 1), 1, boundary=True)
        link.feed(frame(1, 2), 2, boundary=True)
        assert got == [2] and link.stats.bad_frames == 1
