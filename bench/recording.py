"""Recording overhead on the ingest path, and the fast-replay speed-up.

    .venv/bin/python bench/recording.py            # full run
    .venv/bin/python bench/recording.py --quick    # shorter streams, for development

1. Ingest overhead. The stream of bench/ingest.py (4 sitl-like vehicles, one frame per
   datagram) goes through the same two paths as there, each with and without
   `FlightRecorder.tap` as the link's raw tap, interleaved rounds in one process, process
   CPU time (both threads), best round of each:
     transport  MavlinkLink.feed: framing, pymavlink decode, routing
     adapter    MavlinkLink.feed -> a DroneAdapter per vehicle -> events consumed
   A recorded round ends when the writer thread has packed, compressed and written every
   frame (`flush`), so all recording work is inside it. Two ways to record: the link's
   `raw_sinks=recorder.raw_sink` (what the supervisor uses: (data, time_us) appended to
   a deque, no RawFrame per frame) and the older `raw_tap=recorder.tap` (a RawFrame per
   frame; its cost alone is measured with a no-op tap). Both include the writer thread.
2. Fast replay. A 10-minute flight of 4 drones at ~60 messages/s each (HEARTBEAT,
   SYS_STATUS, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, BATTERY_STATUS,
   TARGET_RELATIVE) is recorded, then `replay_frames` feeds it back through a feed://
   link (file reading, zstd, time-ordered merge, framing and decoding) as fast as it
   goes, on one core: frames/s and recorded seconds per wall second.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from droneswarm.logs import FlightLog, FlightRecorder, replay_frames
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.raw import RawFrame
from droneswarm.mavlink.transport import open_link

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ingest import N_VEHICLES, build_stream  # noqa: E402  (the ingest benchmark's stream)

LINK = "udpin://0.0.0.0:14550"
T0_US = 1_765_000_000_000_000
SCHEDULE = (("heartbeat", 1), ("sys_status", 2), ("global_position_int", 10),
            ("local_position_ned", 20), ("attitude", 20), ("battery_status", 1),
            ("target_relative", 6))  # (message, Hz per drone): 60 messages/s


def synth_flight(n_drones: int, seconds: float) -> list[RawFrame]:
    """Frames of a synthetic flight, in time order, exact microsecond receive times."""
    d = load_dialect()
    out: list[tuple[int, bytes]] = []
    for sysid in range(1, n_drones + 1):
        mav = d.MAVLink(None, srcSystem=sysid, srcComponent=1)
        for name, hz in SCHEDULE:
            for i in range(int(seconds * hz)):
                t_us = T0_US + int(i * 1e6 / hz) + 131 * sysid + 7 * len(name)
                t_ms = (t_us - T0_US) // 1000
                x = i / hz
                if name == "heartbeat":
                    m = d.MAVLink_heartbeat_message(2, 12, 89, 0, 4, 3)
                elif name == "sys_status":
                    m = d.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 1000, 90, 0, 0,
                                                     0, 0, 0, 0)
                elif name == "global_position_int":
                    m = d.MAVLink_global_position_int_message(
                        t_ms, 473977420 + int(100 * x), 85455940 + sysid * 1000, 538000,
                        50000, 100, 50, 0, 9000)
                elif name == "local_position_ned":
                    m = d.MAVLink_local_position_ned_message(t_ms, x, 0.5 * x, -50.0, 1.0,
                                                             0.5, 0.0)
                elif name == "attitude":
                    m = d.MAVLink_attitude_message(t_ms, 0.01, 0.02, math.sin(x), 0, 0, 0)
                elif name == "battery_status":
                    m = d.MAVLink_battery_status_message(0, 0, 1, 2500, [12000] + [65535] * 9,
                                                         -1, -1, -1, 80)
                else:
                    m = d.MAVLink_target_relative_message(
                        t_us, i % 12, 1, 3.0, -2.0, 40.0, [0.1, 0.1, 0.2], 0.05,
                        [1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 2)
                out.append((t_us, m.pack(mav)))
    out.sort(key=lambda tf: tf[0])
    return [RawFrame(t, LINK, "rx", data) for t, data in out]


Tap = Callable[[RawFrame], object] | None


def _link_args(tap: Tap, rec: FlightRecorder | None, sink: bool) -> dict[str, Any]:
    """open_link's recording arguments: the recorder's raw sinks, or a RawFrame tap."""
    if sink and rec is not None:
        return {"raw_sinks": rec.raw_sink}
    return {"raw_tap": tap}


async def transport_round(datagrams: list[bytes], tap: Tap, rec: FlightRecorder | None,
                          sink: bool = False) -> float:
    """CPU seconds to feed every datagram through a link whose raw tap is `tap`."""
    async with open_link("feed://bench-transport", **_link_args(tap, rec, sink)) as link:
        t0 = time.process_time()
        n = 0
        for i, d in enumerate(datagrams):
            n += link.feed(d, T0_US + i, boundary=True)
        if rec is not None:
            rec.flush()
        cpu = time.process_time() - t0
    assert n == len(datagrams), (n, len(datagrams))
    return cpu


async def adapter_round(datagrams: list[bytes], tap: Tap, rec: FlightRecorder | None,
                        sink: bool = False, batch: int = 200) -> float:
    """As bench/ingest.py's adapter path, with `tap` as the link's raw tap."""
    cfg = AdapterConfig(queue_size=4 * batch)
    async with open_link("feed://bench-adapter", **_link_args(tap, rec, sink)) as link:
        adapters = [DroneAdapter(link, s, config=cfg) for s in range(1, N_VEHICLES + 1)]
        for a in adapters:
            await a.__aenter__()
        subs = [a.events() for a in adapters]

        async def consume(i: int) -> None:
            async for _ev in subs[i]:
                pass

        tasks = [asyncio.create_task(consume(i)) for i in range(N_VEHICLES)]
        t0 = time.process_time()
        for k in range(0, len(datagrams), batch):
            for i, d in enumerate(datagrams[k : k + batch], start=k):
                link.feed(d, T0_US + i, boundary=True)
            await asyncio.sleep(0)
        for s in subs:
            s.close()
        await asyncio.gather(*tasks)
        if rec is not None:
            rec.flush()
        cpu = time.process_time() - t0
        dropped = sum(a.state.events_dropped for a in adapters)
        for a in adapters:
            await a.aclose()
    assert dropped == 0, f"{dropped} events dropped"
    return cpu


async def bench_ingest(datagrams: list[bytes], rounds: int, tmp: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for path_name, run in (("transport", transport_round), ("adapter", adapter_round)):
        plain, noop, recd, writer, sinkd, swriter = [], [], [], [], [], []
        for r in range(rounds):  # interleaved, so load from other processes hits all alike
            plain.append(await run(datagrams, None, None))
            noop.append(await run(datagrams, lambda f: None, None))
            with FlightRecorder(tmp / f"{path_name}{r}.mcap", config={"bench": True}) as rec:
                recd.append(await run(datagrams, rec.tap, rec))
            assert rec.frames == len(datagrams)
            writer.append(rec.writer_cpu_s)
            with FlightRecorder(tmp / f"{path_name}{r}s.mcap", config={"bench": True}) as rec:
                sinkd.append(await run(datagrams, None, rec, True))
            assert rec.frames == len(datagrams)
            swriter.append(rec.writer_cpu_s)
        n = len(datagrams)
        p, o, w, k = min(plain), min(noop), min(recd), min(sinkd)
        out[path_name] = {"plain_us": p / n * 1e6, "noop_us": o / n * 1e6, "rec_us": w / n * 1e6,
                          "overhead": w / p - 1.0, "rawframe": o / p - 1.0,
                          "writer_us": min(writer) / n * 1e6, "sink_us": k / n * 1e6,
                          "sink_overhead": k / p - 1.0, "sink_writer_us": min(swriter) / n * 1e6}
    return out


async def bench_replay(frames: list[RawFrame], tmp: Path) -> dict[str, float]:
    path = tmp / "flight.mcap"
    with FlightRecorder(path, config={"bench": True}) as rec:
        for f in frames:
            rec.tap(f)
    count = [0]

    def on_msg(msg: Any, t_us: int) -> None:
        count[0] += 1

    t = time.perf_counter()
    with FlightLog(path) as log:
        n_read = sum(1 for _ in log.raw_frames())
    read_s = time.perf_counter() - t
    async with open_link("feed://replay") as link:
        link.listen(None, on_msg)
        cpu = time.process_time()
        stats = await replay_frames(path, {LINK: link})
        cpu = time.process_time() - cpu
    assert count[0] == len(frames) == stats.frames == n_read
    return {"frames": stats.frames, "recorded_s": stats.recorded_s, "wall_s": stats.wall_s,
            "cpu_s": cpu, "fps": stats.frames / stats.wall_s, "speedup": stats.speedup,
            "cpu_speedup": stats.recorded_s / cpu, "read_fps": n_read / read_s,
            "mbytes": path.stat().st_size / 1e6}


def bench_writes(tmp: Path, n: int = 2000) -> dict[str, float]:
    """Caller-side (event loop) cost of the decoded-channel writes, in us per call."""
    import numpy as np

    from droneswarm.geo import GeoOrigin
    from droneswarm.world import DroneEstimate, LandmarkEstimate, TargetEstimate, WorldModel

    rng = np.random.default_rng(3)
    lms = {t: LandmarkEstimate(t, rng.normal(size=3) * 50, np.eye(3) * 0.02, 20, 1,
                               "information-sum") for t in range(12)}
    drones = {s: DroneEstimate(s, T0_US, rng.normal(size=3), 0.3, np.eye(4), True, 80.0,
                               "AUTO", True, True) for s in range(1, 5)}
    tgt = {1: TargetEstimate(1, T0_US, np.zeros(3), np.ones(3), np.eye(6), 9)}
    world = WorldModel(1, T0_US, GeoOrigin(47.4, 8.5, 500.0), lms, tgt, drones)
    out = {}
    with FlightRecorder(tmp / "writes.mcap", config={}) as rec:
        for name, call in (
            ("write_world (12 landmarks, 4 drones, 1 target)", lambda i: rec.write_world(world)),
            ("write_pose", lambda i: rec.write_pose(1, T0_US + i, np.zeros(3), 0.1)),
            ("write_location_fix", lambda i: rec.write_location_fix(1, T0_US + i, 47.4, 8.5,
                                                                    500.0, np.eye(3))),
        ):
            t = time.perf_counter()
            for i in range(n):
                call(i)
            out[name] = (time.perf_counter() - t) / n * 1e6
    return out


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ingest-seconds", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--flight-seconds", type=float, default=600.0)
    ap.add_argument("--quick", action="store_true", help="20 s ingest, 3 rounds, 60 s flight")
    a = ap.parse_args()
    if a.quick:
        a.ingest_seconds, a.rounds, a.flight_seconds = 20, 3, 60.0
    datagrams = build_stream(a.ingest_seconds)
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        ing = await bench_ingest(datagrams, a.rounds, tmp)
        print(f"ingest stream (bench/ingest.py): {N_VEHICLES} vehicles x {a.ingest_seconds} s, "
              f"{len(datagrams)} frames; CPU per frame, best of {a.rounds} interleaved rounds")
        for name, r in ing.items():
            print(f"  {name:<9} {r['plain_us']:.2f} us without recorder, {r['sink_us']:.2f} us "
                  f"recording through raw_sinks -> recording overhead "
                  f"{100 * r['sink_overhead']:.1f}% (writer thread {r['sink_writer_us']:.2f} "
                  f"us/frame); through raw_tap: {r['rec_us']:.2f} us -> "
                  f"{100 * r['overhead']:.1f}% (of which {100 * r['rawframe']:.1f}% is building "
                  f"RawFrames; writer {r['writer_us']:.2f} us/frame)")
        writes = bench_writes(tmp)
        print("caller cost of decoded writes (JSON encoding; packing is in the writer "
              "thread): " + ", ".join(f"{k} {v:.0f} us" for k, v in writes.items()))
        frames = synth_flight(4, a.flight_seconds)
        rep = await bench_replay(frames, tmp)
        print(f"fast replay: {rep['recorded_s']:.0f} s flight, 4 drones x "
              f"{rep['frames'] / 4 / rep['recorded_s']:.0f} msg/s = {rep['frames']} frames "
              f"({rep['mbytes']:.1f} MB MCAP): {rep['wall_s']:.2f} s wall, {rep['cpu_s']:.2f} s "
              f"CPU = {rep['fps']:,.0f} frames/s through replay_frames + link.feed + parse -> "
              f"{rep['speedup']:.0f}x real time ({rep['cpu_speedup']:.0f}x per CPU second); "
              f"reading alone {rep['read_fps']:,.0f} frames/s")


if __name__ == "__main__":
    asyncio.run(main())
