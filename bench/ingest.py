"""MAVLink ingest throughput: transport + DroneAdapter (typed events out) vs bare parse_buffer.

The byte stream is what the sitl fleet sends (sitl/telemetry.py defaults at 10 Hz, plus
camera detections), built here with a fixed seed: per vehicle per second HEARTBEAT,
SYS_STATUS, SYSTEM_TIME, MISSION_CURRENT, BATTERY_STATUS, EXTENDED_SYS_STATE 1x;
HOME_POSITION 0.5x; VFR_HUD 2x; GPS_RAW_INT 5x; ATTITUDE, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT 10x; TARGET_RELATIVE 5 camera frames x 0-3 tags. One frame per
datagram, as the sitl endpoint sends them.

Three paths over the same bytes, in the same run, CPU time (time.process_time):
  bare       pymavlink MAVLink.parse_buffer per datagram (the reference)
  transport  MavlinkLink.feed: framing, decoding, stats, routing by sysid (no consumer)
  adapter    MavlinkLink.feed -> one DroneAdapter per vehicle -> events() consumed by an
             async-for task per vehicle (typed events, observations, health)
Signed (MAVLink 2 signing, every frame signed at its time, verified on the way in):
  bare signed       pymavlink parse_buffer with the key (its own check_signature)
  transport signed  MavlinkLink.feed with the key: verify-first signing (signing.py)
  adapter signed    as adapter, signed
Each path runs --rounds times, interleaved; the best (least CPU) run of each is shown.
Targets: adapter >= 0.6 x bare; transport signed >= 0.8 x bare signed.
Usage: python bench/ingest.py [--seconds S] [--rounds R]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import sys
import time
from typing import Any

from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.signing import key_from_passphrase, ticks_from_unix_us
from droneswarm.mavlink.transport import open_link

D = load_dialect()
EPOCH_US = 1_767_225_600_000_000
N_VEHICLES = 4
TARGET_RATIO = 0.6
TARGET_SIGNED_RATIO = 0.8
KEY = key_from_passphrase("bench/ingest.py")


def build_stream(seconds: int, seed: int = 7, key: bytes | None = None) -> list[bytes]:
    """Datagrams (one frame each) of N_VEHICLES sitl-like vehicles, in time order; with a
    key, each signed with the signing timestamp of its send time (EPOCH_US + t)."""
    return [d for _t, d in build_timed_stream(seconds, seed, key)]


def build_timed_stream(
    seconds: int, seed: int = 7, key: bytes | None = None
) -> list[tuple[int, bytes]]:
    """(unix time_us, datagram) pairs, as build_stream."""
    rng = random.Random(seed)
    events: list[tuple[int, int, Any]] = []  # (time_us, sysid, message)
    for sysid in range(1, N_VEHICLES + 1):
        x = y = 0.0
        yaw = rng.uniform(-math.pi, math.pi)
        phase = sysid * 7_919 % 100_000
        for k in range(seconds * 10):  # 10 Hz ticks
            t = k * 100_000 + phase
            ms = t // 1000
            x += rng.gauss(0.5, 0.05)
            y += rng.gauss(0.0, 0.05)
            yaw = (yaw + rng.gauss(0, 0.01) + math.pi) % (2 * math.pi) - math.pi
            msgs: list[Any] = [
                D.MAVLink_attitude_message(ms, 0.01, -0.02, yaw, 0.0, 0.0, 0.01),
                D.MAVLink_local_position_ned_message(ms, x, y, -15.0, 5.0, 0.0, 0.0),
                D.MAVLink_global_position_int_message(
                    ms, 473977420 + int(x * 90), 85455940 + int(y * 130), 503000, 15000,
                    500, 0, 0, int(math.degrees(yaw) % 360 * 100),
                ),
            ]  # fmt: skip
            if k % 2 == 0:
                msgs.append(D.MAVLink_gps_raw_int_message(t, 3, 473977420, 85455940, 503000,
                                                          80, 120, 500, 9000, 14))  # fmt: skip
                for tag in range(rng.randrange(4)):  # camera at 5 Hz, 0-3 tags in view
                    msgs.append(
                        D.MAVLink_target_relative_message(
                            EPOCH_US + t - 20_000, tag, D.TARGET_OBS_FRAME_BODY_FRD,
                            rng.uniform(-8, 8), rng.uniform(-6, 6), 15.0, [0.06, 0.06, 0.12],
                            0.0, [1, 0, 0, 0], [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)],
                            D.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
                        )
                    )  # fmt: skip
            if k % 5 == 0:
                msgs.append(D.MAVLink_vfr_hud_message(5.0, 5.0, 90, 50, 15.0, 0.0))
            if k % 10 == 0:
                msgs += [
                    D.MAVLink_heartbeat_message(2, 12, 129, (4 << 16) | (4 << 24), 4, 3),
                    D.MAVLink_sys_status_message(
                        0x3FF, 0x3FF, 0x3FF, 300, 15800, 1200, 90, 0, 0, 0, 0, 0, 0
                    ),  # fmt: skip
                    D.MAVLink_system_time_message(EPOCH_US + t, ms),
                    D.MAVLink_mission_current_message(k // 50),
                    D.MAVLink_battery_status_message(
                        0, 1, 1, 2500, [3950] * 4 + [65535] * 6, 1200, 1000, 9000, 90
                    ),  # fmt: skip
                    D.MAVLink_extended_sys_state_message(0, 2),
                ]
            if k % 20 == 0:
                home = (473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                msgs.append(D.MAVLink_home_position_message(*home))
            events += [(t, sysid, m) for m in msgs]
    events.sort(key=lambda e: (e[0], e[1]))
    packers = {s: D.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, N_VEHICLES + 1)}
    if key is not None:
        for mav in packers.values():
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
    out = []
    for t, sysid, m in events:
        mav = packers[sysid]
        if key is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, ticks_from_unix_us(EPOCH_US + t))
        out.append((EPOCH_US + t, m.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return out


def run_bare(datagrams: list[bytes], key: bytes | None = None) -> tuple[int, float]:
    mav = D.MAVLink(None)
    mav.robust_parsing = True
    if key is not None:  # as mavutil's setup_signing; the stream starts at EPOCH_US
        mav.signing.secret_key = key
        mav.signing.timestamp = ticks_from_unix_us(EPOCH_US)
    n = 0
    t0 = time.process_time()
    for d in datagrams:
        msgs = mav.parse_buffer(d)
        if msgs:
            n += sum(m.get_type() != "BAD_DATA" for m in msgs) if key else len(msgs)
    return n, time.process_time() - t0


async def run_transport(
    datagrams: list[bytes], times_us: list[int], key: bytes | None = None
) -> tuple[int, float]:
    async with open_link("feed://bench-transport", signing_key=key) as link:
        t0 = time.process_time()
        n = 0
        for t, d in zip(times_us, datagrams, strict=True):
            n += link.feed(d, t, boundary=True)
        return n, time.process_time() - t0


async def run_adapter(
    datagrams: list[bytes], times_us: list[int], key: bytes | None = None, batch: int = 200
) -> tuple[int, int, float, dict]:  # type: ignore[type-arg]
    """Returns (messages, events consumed, CPU s, counters)."""
    cfg = AdapterConfig(queue_size=4 * batch)
    async with open_link("feed://bench-adapter", signing_key=key) as link:
        adapters = [DroneAdapter(link, s, config=cfg) for s in range(1, N_VEHICLES + 1)]
        for a in adapters:
            await a.__aenter__()
        consumed = [0] * N_VEHICLES
        subs = [a.events() for a in adapters]

        async def consume(i: int) -> None:
            async for _ev in subs[i]:
                consumed[i] += 1

        tasks = [asyncio.create_task(consume(i)) for i in range(N_VEHICLES)]
        t0 = time.process_time()
        n = 0
        for k in range(0, len(datagrams), batch):
            for t, d in zip(times_us[k : k + batch], datagrams[k : k + batch], strict=True):
                n += link.feed(d, t, boundary=True)
            await asyncio.sleep(0)  # consumers drain their queues
        for s in subs:
            s.close()  # ends each async for once its queue is empty
        await asyncio.gather(*tasks)
        cpu = time.process_time() - t0
        counters = {
            "events_dropped": sum(a.state.events_dropped for a in adapters),
            "observations": sum(a.state.observations for a in adapters),
            "rejected": sum(sum(a.state.detections_rejected.values()) for a in adapters),
            "errors": link.stats.errors,
            "security": link.stats.security_dropped,
        }
        for a in adapters:
            await a.aclose()
        return n, sum(consumed), cpu, counters


def _row(name: str, n: int, secs: float, ref: float, ev: str) -> str:
    rate = n / secs
    return f"{name:<26}{n:>10}{secs:>9.3f}{rate:>10.0f}{rate / ref:>8.2f}{ev:>9}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=int, default=60, help="simulated seconds of traffic")
    ap.add_argument("--rounds", type=int, default=5, help="best of this many runs per path")
    args = ap.parse_args(argv)
    timed = build_timed_stream(args.seconds)
    timed_signed = build_timed_stream(args.seconds, key=KEY)
    times = [t for t, _d in timed]
    datagrams = [d for _t, d in timed]
    signed = [d for _t, d in timed_signed]
    mb, smb = sum(map(len, datagrams)) / 1e6, sum(map(len, signed)) / 1e6
    print(f"stream: {N_VEHICLES} vehicles x {args.seconds} s, {len(datagrams)} frames, "
          f"{mb:.2f} MB ({smb:.2f} MB signed), seed 7")  # fmt: skip
    paths = ("bare", "trans", "adapt", "sbare", "strans", "sadapt")
    runs: dict[str, list] = {k: [] for k in paths}  # type: ignore[type-arg]
    for _ in range(args.rounds):  # interleaved, so load from other processes hits all paths
        runs["bare"].append(run_bare(datagrams))
        runs["trans"].append(asyncio.run(run_transport(datagrams, times)))
        runs["adapt"].append(asyncio.run(run_adapter(datagrams, times)))
        runs["sbare"].append(run_bare(signed, KEY))
        runs["strans"].append(asyncio.run(run_transport(signed, times, KEY)))
        runs["sadapt"].append(asyncio.run(run_adapter(signed, times, KEY)))
    best = {k: min(v, key=lambda r: r[-2] if len(r) == 4 else r[1]) for k, v in runs.items()}
    bare, trans, sbare, strans = best["bare"], best["trans"], best["sbare"], best["strans"]
    n_msgs, n_events, cpu, counters = best["adapt"]
    sn_msgs, sn_events, scpu, scounters = best["sadapt"]
    ref = bare[0] / bare[1]
    print(f"{'path (ratio: to bare)':<26}{'messages':>10}{'CPU s':>9}{'msg/s':>10}{'ratio':>8}"
          f"{'events':>9}")  # fmt: skip
    print(_row("bare parse_buffer", bare[0], bare[1], ref, "-"))
    print(_row("transport (link.feed)", trans[0], trans[1], ref, "-"))
    print(_row("transport + adapter", n_msgs, cpu, ref, f"{n_events}"))
    sref = sbare[0] / sbare[1]
    print(f"{'signed (ratio: to bare signed)':<26}")
    print(_row("bare signed parse_buffer", sbare[0], sbare[1], sref, "-"))
    print(_row("transport signed", strans[0], strans[1], sref, "-"))
    print(_row("transport + adapter signed", sn_msgs, scpu, sref, f"{sn_events}"))
    ratio = (n_msgs / cpu) / ref
    sratio = (strans[0] / strans[1]) / sref
    print(f"observations {counters['observations']}, detections rejected "
          f"{counters['rejected']}, events dropped {counters['events_dropped']}, "
          f"link errors {counters['errors']}, signed refused {scounters['security']}")  # fmt: skip
    verdict = "meets" if ratio >= TARGET_RATIO else "MISSES"
    print(f"adapter path / bare parsing = {ratio:.2f} ({verdict} the {TARGET_RATIO} target)")
    verdict = "meets" if sratio >= TARGET_SIGNED_RATIO else "MISSES"
    print(f"signed transport / pymavlink signed parse_buffer = {sratio:.2f} "
          f"({verdict} the {TARGET_SIGNED_RATIO} target)")  # fmt: skip
    counts = {bare[0], trans[0], n_msgs, sbare[0], strans[0], sn_msgs}
    if len(counts) != 1 or counters["events_dropped"] or counters["errors"] or any(
        scounters[k] for k in ("events_dropped", "errors", "security")
    ):
        print("inconsistent run: message counts differ or events were dropped", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
