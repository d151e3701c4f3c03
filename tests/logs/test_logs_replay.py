"""Replay feeds the recorded bytes back through the real transport and gets the same messages."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path
from typing import Any

import pytest
from logs_fixtures import T0_US, D, flight_frames

from droneswarm.logs import FlightLog, FlightRecorder, LogError, recorded_links, replay_frames
from droneswarm.mavlink.raw import RawFrame
from droneswarm.mavlink.transport import open_link

Seen = list[tuple[int, int, bytes, int]]  # (sysid, msgid, frame bytes, rx_time_us)


def _collector(seen: Seen, done: asyncio.Event | None = None, want: int = 0) -> Any:
    def cb(msg: Any, t_us: int) -> None:
        seen.append((msg.get_srcSystem(), msg.get_msgId(), bytes(msg.get_msgbuf()), t_us))
        if done is not None and len(seen) >= want:
            done.set()
    return cb


async def test_udp_run_replays_to_the_same_messages(tmp_path: Path) -> None:
    frames = flight_frames(3, 20.0, 2.0)
    datagrams = [f.data for f in frames]
    datagrams[5] = datagrams[5] + datagrams[6]  # two frames in one datagram
    datagrams[6] = b"\xfd\x09garbage"  # a truncated frame: boundary=True drops it live
    n_valid = len(frames)  # frame 6 still arrives, inside datagram 5
    live: Seen = []
    path = tmp_path / "flight.mcap"
    async with FlightRecorder(path, config={}) as rec:
        async with open_link("udpin://127.0.0.1:0", raw_tap=rec.tap, gcs_heartbeat_hz=0) as link:
            done = asyncio.Event()
            link.listen(None, _collector(live, done, n_valid))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for d in datagrams:
                    s.sendto(d, ("127.0.0.1", link.local_port))
                    await asyncio.sleep(0)
                async with asyncio.timeout(10):
                    await done.wait()
            name = str(link.url)
    assert len(live) == n_valid
    replayed: Seen = []
    async with open_link("feed://replay") as flink:
        flink.listen(None, _collector(replayed))
        stats = await replay_frames(path, {name: flink})
    assert stats.frames == len(datagrams) and stats.unrouted == 0
    assert recorded_links(path) == [name]
    assert replayed == live  # same frames, same order, same receive times


async def test_fast_replay_of_a_synthetic_flight_through_feed_links(tmp_path: Path) -> None:
    frames = flight_frames(4, 25.0, 20.0)  # 2000 frames
    path = tmp_path / "f.mcap"
    live: Seen = []
    with FlightRecorder(path, config={}) as rec:
        async with open_link("feed://live", raw_tap=rec.tap) as link:
            link.listen(None, _collector(live))
            for f in frames:
                link.feed(f.data, f.time_us)
    replayed: Seen = []
    async with open_link("feed://replay") as flink:
        flink.listen(None, _collector(replayed))
        with FlightLog(path) as log:
            stats = await replay_frames(log, {"feed://live": flink}, start_us=None)
    assert replayed == live and len(live) == 2000
    assert stats.speedup > 50 and stats.per_link == {"feed://live": 2000}


async def test_rate_paces_by_recorded_time_and_range_limits(tmp_path: Path) -> None:
    frames = [RawFrame(T0_US + i * 10_000, "feed://a", "rx",
                       D.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(D.MAVLink(None)))
              for i in range(31)]  # 0.3 s of flight
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, config={}) as rec:
        for f in frames:
            rec.tap(f)
        rec.tap(RawFrame(T0_US + 1, "feed://a", "tx", b"\xfe\x00"))
    got: list[RawFrame] = []
    stats = await replay_frames(path, got.append, rate=2.0)  # 0.3 s at 2x -> >= 0.15 s
    assert stats.wall_s >= 0.15 * 0.95 and stats.skipped_tx == 1
    assert got == frames
    part: list[RawFrame] = []
    await replay_frames(path, part.append, start_us=T0_US + 100_000, end_us=T0_US + 200_000)
    assert [f.time_us for f in part] == [T0_US + i * 10_000 for i in range(10, 20)]
    with pytest.raises(LogError, match="rate"):
        await replay_frames(path, got.append, rate=0.0)


async def test_unrouted_links_are_counted(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, config={}) as rec:
        for f in flight_frames(1, 10.0, 1.0):
            rec.tap(f)
    stats = await replay_frames(path, {})
    assert stats.unrouted == 10 and stats.frames == 0


async def test_replay_keeps_the_live_order_when_the_clock_steps_back(tmp_path: Path) -> None:
    frames = flight_frames(1, 10.0, 2.0)
    stepped = [RawFrame(f.time_us - (3_000_000 if i >= 10 else 0), f.link, f.direction, f.data)
               for i, f in enumerate(frames)]  # an NTP step of -3 s after frame 10
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, config={}) as rec:
        for f in stepped:
            rec.tap(f)
    with FlightLog(path) as log:
        assert list(log.raw_frames()) == stepped  # the order live processing saw
        by_time = [m.decoded for m in log.messages()]
    assert by_time == sorted(stepped, key=lambda f: f.time_us)
    got: list[RawFrame] = []
    await replay_frames(path, got.append)
    assert got == stepped


async def test_small_batches_keep_the_order_and_a_failing_feed_stops_cleanly(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Frames are read from the log in batches, in a thread: across many small batches
    they still arrive exactly as recorded, and a feed that raises mid-way ends the replay
    with its error, the log intact for the next replay."""
    import droneswarm.logs.replay as replay_mod

    monkeypatch.setattr(replay_mod, "_BATCH", 7)
    frames = flight_frames(2, 20.0, 3.0)  # 120 frames: 18 batches
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, config={}) as rec:
        for f in frames:
            rec.tap(f)
    got: list[RawFrame] = []
    stats = await replay_frames(path, got.append)
    assert got == frames and stats.frames == len(frames)

    class Boom(Exception):
        pass

    fed: list[RawFrame] = []

    def failing(fr: RawFrame) -> None:
        if len(fed) == 30:
            raise Boom("feed failed")
        fed.append(fr)

    with pytest.raises(Boom):
        await replay_frames(path, failing)
    assert fed == frames[:30]
    got2: list[RawFrame] = []  # the log is intact and replays again
    await replay_frames(path, got2.append)
    assert got2 == frames


async def test_a_cancelled_replay_ends_cancelled(tmp_path: Path) -> None:
    frames = flight_frames(2, 20.0, 3.0)
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, config={}) as rec:
        for f in frames:
            rec.tap(f)
    first = asyncio.Event()

    def feed(fr: RawFrame) -> None:
        first.set()

    task = asyncio.create_task(replay_frames(path, feed, rate=1.0))  # paced: 3 s of flight
    async with asyncio.timeout(10):
        await first.wait()
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert task.cancelled()
