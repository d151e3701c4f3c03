"""MAVLink 2 signing: signed both ways with the right key; unsigned, wrongly signed and
replayed frames are dropped and counted separately (attacks: test_mav_signing_attacks.py)."""

from __future__ import annotations

import asyncio
import time

import pytest
from mav_fake_vehicle import D, FakeVehicle

from droneswarm.errors import ConfigError
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import HeartbeatTimeoutError
from droneswarm.mavlink.raw import RawFrame
from droneswarm.mavlink.signing import key_from_passphrase
from droneswarm.mavlink.transport import open_link

KEY = key_from_passphrase("droneswarm test key")
OTHER = key_from_passphrase("someone else")
CFG = AdapterConfig(request_streams=False, connect_timeout_s=1.0)


async def _wait_for(link, cond, timeout_s: float = 2.0) -> None:  # type: ignore[no-untyped-def]
    """Wait until cond() holds, checked after each datagram the link receives."""
    done = asyncio.Event()
    remove = link.on_tick(lambda _now: done.set() if cond() else None)
    try:
        async with asyncio.timeout(timeout_s):
            await done.wait()
    finally:
        remove()


async def test_signed_link_talks_to_signed_vehicle() -> None:
    taps: list[RawFrame] = []
    async with FakeVehicle([1], signing_key=KEY) as fv:
        async with open_link(
            fv.url, signing_key=KEY, raw_tap=taps.append, gcs_heartbeat_hz=20
        ) as link:
            async with DroneAdapter(link, 1, config=CFG) as drone:
                await drone.arm()
                assert fv.vehicles[1].armed
            assert link.stats.unsigned_dropped == 0 and link.stats.bad_signature_dropped == 0
    tx = [t for t in taps if t.direction == "tx"]
    assert tx and all(t.data[0] == 0xFD and t.data[2] & 1 for t in tx)  # signed flag
    assert all(m._signed for m in fv.received)


async def test_unsigned_vehicle_is_dropped_and_counted() -> None:
    async with (
        FakeVehicle([1]) as fv,
        open_link(fv.url, signing_key=KEY, gcs_heartbeat_hz=20) as link,
    ):
        with pytest.raises(HeartbeatTimeoutError):
            async with DroneAdapter(link, 1, config=CFG):
                pass
        assert link.stats.unsigned_dropped > 5
        assert link.stats.bad_signature_dropped == 0 and link.stats.frames == 0


async def test_wrong_key_is_dropped_and_counted() -> None:
    async with FakeVehicle([1], signing_key=OTHER) as fv:
        async with open_link(fv.url, signing_key=KEY, gcs_heartbeat_hz=20) as link:
            await _wait_for(link, lambda: link.stats.bad_signature_dropped > 5)
            assert link.stats.unsigned_dropped == 0 and link.stats.frames == 0
            assert link.sysids_seen() == set()


async def test_replayed_signed_frame_is_dropped() -> None:
    vmav = D.MAVLink(None, srcSystem=1, srcComponent=1)
    from droneswarm.mavlink.signing import setup_signing

    setup_signing(vmav, KEY)
    hb = D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3).pack(vmav)
    now_us = time.time_ns() // 1000  # a replay link's clock is the time fed with the bytes
    async with open_link("feed://signed", signing_key=KEY) as link:
        link.feed(hb, now_us)
        link.feed(hb, now_us + 1)  # same timestamp again: a replay
        assert link.stats.frames == 1 and link.stats.replayed_dropped == 1
        assert link.stats.bad_signature_dropped == 0
        assert link.security_counts(1) == {"replayed": 1}


async def test_key_must_be_32_bytes() -> None:
    with pytest.raises(ConfigError, match="32 bytes"):
        async with open_link("feed://k", signing_key=b"short"):
            pass


def test_outgoing_stamps_follow_the_clock_and_never_repeat() -> None:
    from droneswarm.mavlink.signing import LinkSigning, SigningConfig, ticks_from_unix_us

    clock = {"us": 1_767_225_600_000_000}
    signing = LinkSigning(SigningConfig(KEY), clock_us=lambda: clock["us"])
    mav = D.MAVLink(None, srcSystem=255, srcComponent=190)
    signing.attach(mav)

    def send() -> int:
        signing.stamp(mav)
        frame = D.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
        return int.from_bytes(frame[-12:-6], "little")

    t0 = ticks_from_unix_us(clock["us"])
    assert [send(), send(), send()] == [t0, t0 + 1, t0 + 2]  # a burst: +1 each
    clock["us"] += 3_600_000_000  # an hour without sending
    assert send() == t0 + 360_000_000  # on the wall clock, not t0 + 3
    clock["us"] -= 7_200_000_000  # the wall clock steps back two hours
    assert send() == t0 + 360_000_001  # still strictly increasing


async def test_live_link_saves_its_streams_while_running_and_resumes_its_clock(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from mav_attacker import Peer, eventually, send_all, signed, ticks_now

    from droneswarm.mavlink.signing import SigningConfig
    from droneswarm.mavlink.signing_state import load_state

    cfg = SigningConfig(KEY, state_path=tmp_path / "k.state.json", persist_period_s=0.02)
    ts = ticks_now()
    hb = D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3)
    async with open_link("udpin://127.0.0.1:0", signing_key=cfg, gcs_heartbeat_hz=0) as link:
        async with Peer() as vehicle:
            await send_all(vehicle, [signed(hb, KEY, ts)], link.local_port, link)
            link.send_nowait(hb)  # to the vehicle: our clock moves
            sent = link.signer.tx_timestamp if link.signer else 0

            saves = 0
            done = asyncio.Event()
            real_save = link._save_signing_state

            async def counted_save() -> None:
                nonlocal saves
                await real_save()
                saves += 1
                done.set()

            link._save_signing_state = counted_save  # type: ignore[method-assign]
            async with asyncio.timeout(5):  # the running link saves (a crash loses <= 20 ms)
                await done.wait()
            st = await asyncio.to_thread(load_state, cfg.state_path)  # type: ignore[arg-type]
            assert st.streams.get((0, 1, 1)) == ts and st.tx_timestamp == sent
    async with open_link("udpin://127.0.0.1:0", signing_key=cfg, gcs_heartbeat_hz=0) as link:
        assert link.signer is not None
        assert link.signer.streams[(0, 1, 1)] == ts
        assert link.mav.signing.timestamp > sent
        async with Peer() as attacker:
            await send_all(attacker, [signed(hb, KEY, ts)], link.local_port, link)
            await eventually(lambda: link.stats.replayed_dropped == 1, link)
