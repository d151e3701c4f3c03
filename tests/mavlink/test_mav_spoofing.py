"""Sysid spoofing on an unsigned udpin link, on loopback: the spoofer claims sysid 1 from
another address and answers every command with a forged COMMAND_ACK ACCEPTED.

Guarantees tried: it never receives a command meant for the vehicle, its ACKs never
complete one, every frame of it is counted (spoofed_peer) and reported as SecurityEvents
on the adapter's stream and in its state; a vehicle that really moved is re-pinned only
by the stated rule, and that is reported too.
"""

from __future__ import annotations

from typing import Any

import pytest
from mav_attacker import Peer, eventually
from mav_fake_vehicle import D, FakeVehicle

from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.errors import CommandError
from droneswarm.mavlink.events import SecurityEvent
from droneswarm.mavlink.pinning import PeerPins
from droneswarm.mavlink.results import CommandResult
from droneswarm.mavlink.transport import open_link

CFG = AdapterConfig(request_streams=False, connect_timeout_s=2.0)
ARM = 400


def _spoof_answer(peer: Peer, msg: Any, addr: Any) -> None:
    """The spoofer's reply to a command: a forged ACCEPTED from sysid 1, compid 1."""
    if msg.get_type() == "COMMAND_LONG":
        mav = D.MAVLink(None, srcSystem=1, srcComponent=1)
        ack = D.MAVLink_command_ack_message(msg.command, 0, 0, 0, 255, 190)
        assert peer.transport is not None
        peer.transport.sendto(ack.pack(mav), addr)


def spoof_frames(n: int) -> list[bytes]:
    mav = D.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = D.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3).pack(mav)
    ack = D.MAVLink_command_ack_message(ARM, 0, 0, 0, 255, 190).pack(mav)
    return [hb, ack] * n


@pytest.mark.parametrize("vehicle_answers", [False, True], ids=["silent", "answers"])
async def test_spoofed_sysid_gets_no_command_and_its_acks_complete_none(
    vehicle_answers: bool,
) -> None:
    async with (
        open_link("udpin://127.0.0.1:0", gcs_heartbeat_hz=0) as link,
        FakeVehicle([1]) as fv,
        Peer(on_message=_spoof_answer) as spoofer,
    ):
        fv.peers.append(("127.0.0.1", link.local_port))  # the vehicle talks to us first
        if not vehicle_answers:
            fv.vehicles[1].command_script[ARM] = [None]  # never acknowledges
        async with DroneAdapter(link, 1, config=CFG) as drone:
            events = drone.events(SecurityEvent)
            for f in spoof_frames(20):  # takes over in a router that trusts the last address
                spoofer.sendto(f, link.local_port)
            await eventually(lambda: link.stats.spoofed_dropped >= 40, link)
            if vehicle_answers:
                ack = await drone.command(ARM, 1, timeout_s=1.0, retries=1)
                assert ack.attempts == 1 and fv.vehicles[1].armed
            else:
                with pytest.raises(CommandError) as err:
                    await drone.command(ARM, 1, timeout_s=0.3, retries=1)
                assert err.value.result == CommandResult.TIMEOUT
                assert len(fv.vehicles[1].commands_seen) == 2  # both tries reached the vehicle
            assert not [m for m in spoofer.received if m.get_type() == "COMMAND_LONG"]
            assert link.stats.spoofed_dropped >= 40
            st = drone.state
            assert st.security.get("spoofed_peer", 0) == link.stats.spoofed_dropped
            ev = await events.get(1.0)
            assert isinstance(ev, SecurityEvent) and ev.reason == "spoofed_peer"
            assert str(spoofer.addr[1]) in ev.detail and ev.sysid == 1


async def test_a_moved_vehicle_is_repinned_by_the_rule_and_reported() -> None:
    async with (
        open_link("udpin://127.0.0.1:0", gcs_heartbeat_hz=0) as link,
        Peer() as old_addr,
        Peer() as new_addr,
    ):
        seen: list[SecurityEvent] = []
        link.listen_security(1, seen.append)
        frames = spoof_frames(1)
        old_addr.sendto(frames[0], link.local_port)
        await eventually(lambda: link.stats.frames == 1, link)
        new_addr.sendto(frames[0], link.local_port)  # pinned peer heard just now: refused
        await eventually(lambda: link.stats.spoofed_dropped == 1, link)
        link._pins.repin_after_us = 0  # the pinned peer has now been silent long enough
        new_addr.sendto(frames[0], link.local_port)
        await eventually(lambda: link.stats.frames == 2, link)
        assert link.stats.repinned == 1 and [e.reason for e in seen] == [
            "spoofed_peer", "repinned",
        ]  # fmt: skip
        link.send_nowait(D.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        await eventually(
            lambda: any(m.get_type() == "COMMAND_LONG" for m in new_addr.received), new_addr
        )
        assert not [m for m in old_addr.received if m.get_type() == "COMMAND_LONG"]


def test_pin_rule_in_link_time() -> None:
    pins = PeerPins(repin_after_us=5_000_000)
    a, b = ("127.0.0.1", 1), ("127.0.0.1", 2)
    assert pins.check(1, a, 0) == "new"
    assert pins.check(1, b, 1_000_000) == "spoofed"
    assert pins.check(1, a, 4_000_000) == "ok"
    assert pins.check(1, b, 8_999_999) == "spoofed"  # a spoofer's own frames do not age the pin
    assert pins.check(1, b, 9_000_000) == "repinned"  # a silent 5 s: b takes over
    assert pins.peer(1) == b and pins.check(1, a, 9_000_001) == "spoofed"
    assert pins.check(2, a, 0) == "new"  # pins are per sysid


async def test_signed_udpin_follows_the_verified_address() -> None:
    """Signed, the signature is the authority: no pinning, routing follows verified frames."""
    from mav_attacker import signed, ticks_now

    key = bytes(range(32))
    async with (
        open_link("udpin://127.0.0.1:0", signing_key=key, gcs_heartbeat_hz=0) as link,
        Peer() as a,
        Peer() as b,
    ):
        hb = D.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3)
        a.sendto(signed(hb, key, ticks_now()), link.local_port)
        await eventually(lambda: link.stats.frames == 1, link)
        b.sendto(signed(hb, key, ticks_now() + 1), link.local_port)
        await eventually(lambda: link.stats.frames == 2, link)
        assert link.stats.spoofed_dropped == 0
        link.send_nowait(D.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        await eventually(lambda: any(m.get_type() == "COMMAND_LONG" for m in b.received), b)
