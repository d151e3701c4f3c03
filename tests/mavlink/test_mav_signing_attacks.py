"""Attacks on a signed link, on loopback UDP: each must cost the vehicle nothing.

The link listens with udpin://127.0.0.1:0; a genuine vehicle and an attacker are two raw
sockets (mav_attacker.Peer). Counted by reason in LinkStats and per claimed sysid.
"""

from __future__ import annotations

import random

import pytest
from mav_attacker import (
    Peer,
    forged,
    heartbeat,
    position,
    send_all,
    signed,
    ticks_now,
)
from mav_fake_vehicle import D

from droneswarm.mavlink.events import SecurityEvent
from droneswarm.mavlink.signing import SigningConfig, key_from_passphrase
from droneswarm.mavlink.transport import open_link

KEY = key_from_passphrase("droneswarm attack tests")
OTHER = key_from_passphrase("the attacker's own key")
FAR_FUTURE = 2**48 - 1


def genuine(n: int, start: int, *, key: bytes = KEY, first: int = 0) -> list[bytes]:
    """n correctly signed LOCAL_POSITION_NED frames of sysid 1, timestamps start, start+1..."""
    return [signed(position(first + i), key, start + i, seq=first + i) for i in range(n)]


@pytest.mark.parametrize(
    "forged_ts",
    [FAR_FUTURE, "now+1h", "now", 0],
    ids=["far-future", "hour-ahead", "now", "zero"],
)
@pytest.mark.parametrize("how", ["random-signature", "other-key"])
async def test_one_forged_frame_costs_a_signed_vehicle_no_frame(
    forged_ts: object, how: str
) -> None:
    rng = random.Random(11)
    async with (
        open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link,
        Peer() as vehicle,
        Peer() as attacker,
    ):
        got: list[int] = []
        link.listen(1, lambda m, _t: got.append(m.time_boot_ms))
        start = ticks_now()
        await send_all(vehicle, genuine(1, start), link.local_port, link)  # the stream exists
        ts = {"now+1h": ticks_now(3600), "now": ticks_now()}.get(str(forged_ts), forged_ts)
        assert isinstance(ts, int)
        bad = (
            forged(heartbeat(), ts, rng=rng)
            if how == "random-signature"
            else signed(heartbeat(), OTHER, ts)
        )
        await send_all(attacker, [bad], link.local_port, link)
        await send_all(vehicle, genuine(1000, start + 1, first=1), link.local_port, link)
        assert got == list(range(1001))  # every genuine frame, none lost (>= 999 required)
        assert link.stats.bad_signature_dropped == 1
        assert link.security_counts(1) == {"bad_signature": 1}


async def test_pymavlink_own_check_is_broken_by_the_same_frame() -> None:
    """The baseline the test above guards against: pymavlink records then verifies."""
    rx = D.MAVLink(None)
    rx.robust_parsing = True
    start = ticks_now()
    rx.signing.secret_key = KEY
    rx.signing.timestamp = start

    def delivered(frames: list[bytes]) -> int:
        out = [rx.parse_buffer(f) or [] for f in frames]
        return sum(m.get_type() != "BAD_DATA" for ms in out for m in ms)

    assert delivered(genuine(1, start)) == 1
    assert delivered([forged(heartbeat(), FAR_FUTURE, rng=random.Random(1))]) == 0
    assert delivered(genuine(20, start + 1, first=1)) == 0  # locked out for good


async def test_a_wrong_key_gcs_with_a_correct_clock_cannot_lock_out_a_lagging_vehicle() -> None:
    """Another ground station (another key, our clock) claims the vehicle's stream while the
    vehicle's signing clock lags 30 s: its frames are refused, the vehicle's all pass."""
    async with (
        open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link,
        Peer() as vehicle,
        Peer() as other_gcs,
    ):
        got: list[int] = []
        link.listen(1, lambda m, _t: got.append(m.time_boot_ms))
        lag = ticks_now(-30)
        frames = genuine(1000, lag)
        for k in range(0, 1000, 100):  # the other station keeps talking in between
            noise = [signed(heartbeat(), OTHER, ticks_now()) for _ in range(5)]
            await send_all(other_gcs, noise, link.local_port, link)
            await send_all(vehicle, frames[k : k + 100], link.local_port, link)
        assert got == list(range(1000))
        assert link.stats.bad_signature_dropped == 50


async def test_replay_within_one_connection_is_refused() -> None:
    async with (
        open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link,
        Peer() as vehicle,
        Peer() as attacker,
    ):
        got: list[int] = []
        link.listen(1, lambda m, _t: got.append(m.time_boot_ms))
        captured = genuine(50, ticks_now())
        await send_all(vehicle, captured, link.local_port, link)
        await send_all(attacker, captured, link.local_port, link)  # captured, re-sent
        await send_all(vehicle, captured[-1:], link.local_port, link)  # and from the vehicle
        assert got == list(range(50))
        assert link.stats.replayed_dropped == 51
        assert link.security_counts(1) == {"replayed": 51}
        assert link.stats.bad_signature_dropped == 0


async def test_frames_older_than_a_minute_start_no_stream() -> None:
    async with open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link:
        async with Peer() as attacker:
            old = genuine(3, ticks_now(-120))  # captured two minutes ago
            await send_all(attacker, old, link.local_port, link)
            assert link.stats.frames == 0 and link.stats.replayed_dropped == 3


async def test_replay_across_a_restart_is_refused_with_the_state_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cfg = SigningConfig(KEY, state_path=tmp_path / "key.state.json")
    captured = genuine(20, ticks_now())
    async with open_link("udpin://127.0.0.1:0", signing_key=cfg, gcs_heartbeat_hz=0) as link:
        async with Peer() as vehicle:
            await send_all(vehicle, captured, link.local_port, link)
            assert link.stats.frames == 20
    assert cfg.state_path is not None and cfg.state_path.exists()
    # the ground station restarts; the attacker re-sends what it captured
    async with open_link("udpin://127.0.0.1:0", signing_key=cfg, gcs_heartbeat_hz=0) as link:
        async with Peer() as attacker, Peer() as vehicle:
            await send_all(attacker, captured, link.local_port, link)
            assert link.stats.frames == 0 and link.stats.replayed_dropped == 20
            fresh = genuine(5, ticks_now(), first=20)
            await send_all(vehicle, fresh, link.local_port, link)
            assert link.stats.frames == 5


async def test_without_the_state_file_the_same_replay_is_accepted() -> None:
    """The attack the state file closes: a restarted receiver forgets its streams."""
    captured = genuine(20, ticks_now())
    for _run in range(2):
        async with open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link:
            async with Peer() as peer:
                await send_all(peer, captured, link.local_port, link)
                assert link.stats.frames == 20  # accepted again after the "restart"


async def test_a_key_holder_with_a_clock_far_ahead_is_refused() -> None:
    async with (
        open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link,
        Peer() as vehicle,
    ):
        await send_all(vehicle, genuine(3, ticks_now(3600)), link.local_port, link)
        assert link.stats.frames == 0 and link.stats.clock_ahead_dropped == 3
        await send_all(vehicle, genuine(3, ticks_now(), first=3), link.local_port, link)
        assert link.stats.frames == 3  # its stream was not advanced by the refused ones


async def test_random_and_truncated_bytes_cost_nothing_and_are_counted() -> None:
    rng = random.Random(5)
    async with (
        open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link,
        Peer() as vehicle,
        Peer() as attacker,
    ):
        got: list[int] = []
        link.listen(None, lambda m, _t: got.append(m.time_boot_ms))
        frames = genuine(200, ticks_now())
        cuts_with_header = 0
        for k, f in enumerate(frames):
            junk = [rng.randbytes(rng.randrange(1, 300))]
            if k % 3 == 0:
                cut = rng.randrange(1, len(f))
                junk.append(f[:cut])  # a genuine frame, cut short
                cuts_with_header += cut > 5
            if k % 7 == 0:
                junk.append(b"\xfd" + rng.randbytes(40))  # looks like a frame start
            await send_all(attacker, junk, link.local_port, link)
            await send_all(vehicle, [f], link.local_port, link)
        assert got == list(range(200))
        s = link.stats
        assert s.truncated >= 60 and s.crc_errors + s.bad_frames + s.unknown_ids > 0
        # a cut frame whose header survived is counted for the sysid it claims
        assert link.security_counts(1).get("truncated", 0) >= cuts_with_header > 30


async def test_refusals_reach_security_listeners_coalesced() -> None:
    """A flood of forged frames is counted exactly but reported about once a second."""
    rng = random.Random(3)
    async with (
        open_link("udpin://127.0.0.1:0", signing_key=KEY, gcs_heartbeat_hz=0) as link,
        Peer() as attacker,
    ):
        events: list[SecurityEvent] = []
        link.listen_security(1, events.append)
        flood = [forged(heartbeat(), ticks_now(), rng=rng) for _ in range(300)]
        await send_all(attacker, flood, link.local_port, link)
        assert link.stats.bad_signature_dropped == 300
        assert 1 <= len(events) <= 3  # the flood took well under 3 s
        assert events[0].reason == "bad_signature" and events[0].count == 1
        assert events[0].sysid == 1 and events[0].link.startswith("udpin://")


async def test_the_last_count_of_a_burst_is_reported_once_its_period_passes() -> None:
    """Coalescing never hides the final count: the first input after the period reports it."""
    rng = random.Random(4)
    t0 = 1_767_225_600_000_000
    ts = (t0 - 1_420_070_400_000_000) // 10
    async with open_link("feed://burst", signing_key=KEY) as link:
        events: list[SecurityEvent] = []
        link.listen_security(None, events.append)
        for i in range(50):  # 50 forged frames within 50 ms of link time
            link.feed(forged(heartbeat(), ts, rng=rng), t0 + i * 1000, boundary=True)
        assert [e.count for e in events] == [1]
        link.feed(signed(heartbeat(), KEY, ts + 200_000), t0 + 1_100_000, boundary=True)
        assert [e.count for e in events] == [1, 50] and link.stats.frames == 1
