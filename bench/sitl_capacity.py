"""How many simulated drones one sitl process keeps in real time on one CPU core.

Each drone streams the default telemetry (position / attitude at 10 Hz, status at 1 Hz,
camera detections at 5 Hz) to a ground-station socket through the default scenario's
faults (10 % loss), is airborne, and flies between points over the default field; the
fleet is sitl.generate.grid_fleet(N) (the default mix of GPS, liar and GPS-denied
drones). For N drones the fleet steps `SIM_S` seconds of sim time
as fast as it can (speedup = inf) and we measure the process CPU time it took: the fleet
keeps up in real time while sim_s / cpu_s >= 1 (one core, one thread: the event loop).
CPU time rather than wall time, so other work on the machine does not skew the figure.
The largest N is then checked live at speedup 1 for a few wall seconds (lag = how far
sim time fell behind the wall clock).

The ground-station socket is never read, so its cost is not counted (the kernel drops
what overflows its buffer); every datagram is still packed, signed off and sent.

    python bench/sitl_capacity.py            # full table
    python bench/sitl_capacity.py --quick    # a short run for development
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import time
from typing import Any

import numpy as np

from droneswarm.mavlink.dialect import load_dialect
from sitl.fleet import SimFleet
from sitl.generate import MAX_VEHICLES, grid_fleet
from sitl.scenario import Scenario

MAX_SYSIDS = MAX_VEHICLES  # MAVLink sysids 1..250 per scenario


def fleet_scenario(n: int) -> Scenario:
    """The default field and fleet mix (GPS, liar, GPS-denied, 10 % loss) with n drones."""
    return grid_fleet(n)


def _announce(sink: socket.socket, fleet: SimFleet) -> None:
    """Make every vehicle know the sink as a peer (one heartbeat each)."""
    m = load_dialect()
    mav = m.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    for port in fleet.ports.values():
        sink.sendto(hb, ("127.0.0.1", port))


def _fly(fleet: SimFleet, rng: np.random.Generator) -> None:
    for v in fleet.vehicles:
        ap = v.autopilot
        if not ap.armed:
            ap.arm()
            ap.takeoff(20.0)
        elif ap.mode == "GUIDED" and ap.in_air:
            tgt = ap.target_local_m
            if tgt is None or np.linalg.norm(ap.est_local()[:2] - tgt[:2]) < 3.0:
                # arrived (or just took off): on to another point over the field
                ap.goto_local(v.odom.to_local(np.array([*rng.uniform(0, 100, 2), -20.0])))


async def measure(n: int, sim_s: float) -> dict[str, Any]:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    rng = np.random.default_rng(n)
    try:
        async with SimFleet(fleet_scenario(n), speedup=0, base_port=0) as fleet:
            _announce(sink, fleet)
            await fleet.step_until(0.1)
            _fly(fleet, rng)
            while fleet.sim_time_s < 15.0:  # airborne and over the field before we measure
                await fleet.step_until(fleet.sim_time_s + 1.0)
                _fly(fleet, rng)
            sent0 = sum(v.endpoint.stats.tx_sent for v in fleet.vehicles if v.endpoint)
            t_sim0 = fleet.sim_time_s
            cpu0 = time.process_time()
            wall0 = time.perf_counter()
            while fleet.sim_time_s < t_sim0 + sim_s:
                await fleet.step_until(fleet.sim_time_s + 1.0)
                _fly(fleet, rng)
            cpu = time.process_time() - cpu0
            wall = time.perf_counter() - wall0
            sim = fleet.sim_time_s - t_sim0
            sent = sum(v.endpoint.stats.tx_sent for v in fleet.vehicles if v.endpoint) - sent0
            dets = sum(v.stats.detections_sent for v in fleet.vehicles)
    finally:
        sink.close()
    return {
        "n": n,
        "sim_s": sim,
        "cpu_s": cpu,
        "wall_s": wall,
        "rt_factor": sim / cpu,
        "frames_per_sim_s": sent / sim,
        "cpu_ms_per_drone_sim_s": 1000.0 * cpu / sim / n,
        "detections": dets,
    }


async def live_check(n: int, wall_s: float) -> dict[str, Any]:
    """Run n drones at speedup 1 for wall_s seconds: does sim time keep up?"""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    rng = np.random.default_rng(0)
    try:
        async with SimFleet(fleet_scenario(n), speedup=1.0, base_port=0) as fleet:
            _announce(sink, fleet)
            await asyncio.sleep(1.0)  # start-up (sockets, first commands) is not measured
            fleet.max_lag_s = 0.0
            wall0 = time.perf_counter()
            cpu0 = time.process_time()
            sim0 = fleet.sim_time_s
            while time.perf_counter() - wall0 < wall_s:
                await asyncio.sleep(0.5)
                _fly(fleet, rng)
            wall = time.perf_counter() - wall0
            cpu = time.process_time() - cpu0
            return {
                "n": n,
                "wall_s": wall,
                "sim_s": fleet.sim_time_s - sim0,
                "max_lag_s": fleet.max_lag_s,
                "resyncs": fleet.resyncs,
                "cpu_load": cpu / wall,
            }
    finally:
        sink.close()


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (development)")
    ap.add_argument("--sim-s", type=float, default=10.0, help="sim seconds measured per N")
    args = ap.parse_args()
    sizes = [1, 10, 50] if args.quick else [1, 10, 25, 50, 100, 200, MAX_SYSIDS]
    sim_s = 3.0 if args.quick else args.sim_s
    print(f"sitl capacity: default telemetry at 10 Hz, {sim_s:g} sim s per row, one core")
    print(f"{'drones':>7} {'sim/cpu':>8} {'cpu ms/drone/s':>15} {'frames/s':>10} {'dets':>6}")
    rows = []
    for n in sizes:
        r = await measure(n, sim_s)
        rows.append(r)
        print(
            f"{n:>7} {r['rt_factor']:>8.2f} {r['cpu_ms_per_drone_sim_s']:>15.2f} "
            f"{r['frames_per_sim_s']:>10.0f} {r['detections']:>6}",
            flush=True,
        )
        if r["rt_factor"] < 0.7:
            break
    # cost is linear in N: N_max where sim/cpu = 1, from the largest-N row measured
    big = max(rows, key=lambda r: r["n"])
    per_drone_s = big["cpu_ms_per_drone_sim_s"] / 1000.0
    n_max = int(1.0 / per_drone_s)
    good = [r["n"] for r in rows if r["rt_factor"] >= 1.0]
    print(
        f"largest N measured in real time: {max(good) if good else 0}; "
        f"linear estimate at sim/cpu = 1: {n_max} drones "
        f"(a scenario holds at most {MAX_SYSIDS}: MAVLink sysids)"
    )
    check_n = max(1, min(MAX_SYSIDS, int(n_max * 0.9)))
    live = await live_check(check_n, 3.0 if args.quick else 8.0)
    print(
        f"live check at speed-up 1 with {check_n} drones: {live['sim_s']:.2f} sim s in "
        f"{live['wall_s']:.2f} wall s, max lag {live['max_lag_s']:.3f} s, "
        f"resyncs {live['resyncs']}, CPU load {live['cpu_load']:.2f}"
    )


if __name__ == "__main__":
    asyncio.run(main())
