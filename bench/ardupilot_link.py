"""What droneswarm's stream requests cost on an ArduCopter SITL link, and how long
readiness and a verified mission upload take, each beside its baseline in the same run.

One ArduCopter SITL instance (../shared/ardupilot or $DRONESWARM_ARDUPILOT_DIR) at
--speedup X on a free loopback TCP port. Printed:
- readiness: the vehicle's boot time when wait_ready() passes, and the wall seconds
  from starting SITL (the instance runs from its start; start_sitl.sh returns after 1 s);
- traffic over --window-s wall seconds, per SITL second (the vehicle's clock, from its
  time_boot_ms: ArduPilot schedules streams on it, so this is what a real vehicle sends
  per second, whatever speed-up the loaded machine achieved), for droneswarm's
  per-message SET_MESSAGE_INTERVAL requests, then for the baseline that older ground
  stations send, REQUEST_DATA_STREAM(MAV_DATA_STREAM_ALL) at 4 Hz, on the same link
  right after;
- a 12-waypoint survey: upload_and_verify() (upload, download, ArduPilot-storage compare)
  wall time, beside MAVSDK-Python MissionRaw upload + download of the same rows on the
  vehicle's second port.

    nice -n 10 python bench/ardupilot_link.py [--speedup 10] [--window-s 5]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from droneswarm.geo import GeoOrigin  # noqa: E402
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter  # noqa: E402
from droneswarm.mavlink.mission_items import MissionItemInt  # noqa: E402
from droneswarm.mavlink.readiness import wait_ready  # noqa: E402
from droneswarm.mavlink.transport import open_link  # noqa: E402


def sitl_dir() -> Path:
    env = os.environ.get("DRONESWARM_ARDUPILOT_DIR")
    return Path(env) if env else ROOT.parent / "shared" / "ardupilot"


def free_base() -> int:
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base < 65000:
            ok = True
            for k in range(4):
                with socket.socket() as t:
                    try:
                        t.bind(("127.0.0.1", base + k))
                    except OSError:
                        ok = False
            if ok:
                return base
    raise SystemExit("no free port range")


def survey_rows(home: tuple[float, float, float], n: int = 12) -> list[MissionItemInt]:
    o = GeoOrigin(*home)
    rows = [MissionItemInt(0, 6, 22, param4=math.nan, x=round(home[0] * 1e7),
                           y=round(home[1] * 1e7), z=15.0)]  # fmt: skip
    for k in range(n):
        lat, lon, _ = o.to_geodetic((10.0 + 5 * (k // 2), 40.0 * (k % 2), -15.0))
        rows.append(MissionItemInt(k + 1, 6, 16, x=round(lat * 1e7), y=round(lon * 1e7), z=15.0))
    rows.append(MissionItemInt(n + 1, 2, 20))
    return rows


async def traffic(link, drone, window_s: float) -> tuple[float, float, float]:  # type: ignore[no-untyped-def]
    """frames and bytes per SITL second over a wall window, and the SITL/wall ratio."""
    f0, b0, t0, v0 = (
        link.stats.frames,
        link.stats.bytes_rx,
        time.monotonic(),
        drone.state.time_boot_us,
    )
    await asyncio.sleep(window_s)  # a measuring window, not a wait for an event
    dt, dv = time.monotonic() - t0, (drone.state.time_boot_us - v0) * 1e-6
    return (link.stats.frames - f0) / dv, (link.stats.bytes_rx - b0) / dv, dv / dt


async def mavsdk_upload(url: str, rows: list[MissionItemInt]) -> float:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.plugins.mission_raw import MissionItem

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        raw = MissionRawAsync(system)
        items = [MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, rows[0].x, rows[0].y, 0, 0)] + [
            MissionItem(r.seq + 1, r.frame, r.command, 0, 1, r.param1, r.param2, r.param3,
                        0.0 if math.isnan(r.param4) else r.param4, r.x, r.y, r.z, 0)
            for r in rows
        ]  # fmt: skip
        t0 = time.monotonic()
        await raw.upload_mission(items)
        down = await raw.download_mission()
        dt = time.monotonic() - t0
        assert len(down) == len(items)
        return dt


async def measure(base: int, window_s: float, started: float) -> None:
    cfg = AdapterConfig(connect_timeout_s=15.0)
    async with open_link(f"tcpout://127.0.0.1:{base}") as link, \
            DroneAdapter(link, 1, config=cfg) as drone:  # fmt: skip
        t0 = time.monotonic()
        await wait_ready(drone, timeout_s=60.0)
        now = time.monotonic()
        boot_s, conn_s = now - started, now - t0
        sitl_s = drone.state.time_boot_us * 1e-6
        print(
            f"readiness: passed at SITL boot time {sitl_s:.1f} s, {boot_s:.1f} s wall after "
            f"start_sitl.sh began, {conn_s:.2f} s after connecting (SITL runs from its start)"
        )
        ours = await traffic(link, drone, window_s)
        await drone.send(drone.dialect.MAVLink_request_data_stream_message(1, 1, 0, 4, 1))
        await asyncio.sleep(1.0)  # let the new schedule start before measuring
        flood = await traffic(link, drone, window_s)
        print("traffic per SITL second     frames   bytes  (SITL s per wall s)")
        print(f"  droneswarm streams       {ours[0]:7.0f} {ours[1]:7.0f}  ({ours[2]:.1f})")
        print(f"  baseline ALL @ 4 Hz      {flood[0]:7.0f} {flood[1]:7.0f}  ({flood[2]:.1f})")
        await drone.send(drone.dialect.MAVLink_request_data_stream_message(1, 1, 0, 4, 0))
        home = drone.state.home
        assert home is not None
        rows = survey_rows(home)
        t0 = time.monotonic()
        res = await drone.upload_and_verify(rows)
        ours_up = time.monotonic() - t0
    theirs_up = await mavsdk_upload(f"tcpout://127.0.0.1:{base + 2}", rows)
    print(
        f"upload + verify {len(rows)} items (+ home): droneswarm {ours_up:.2f} s "
        f"({res.resends} resends), MAVSDK MissionRaw upload + download {theirs_up:.2f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--speedup", type=int, default=10)
    ap.add_argument("--window-s", type=float, default=5.0)
    args = ap.parse_args()
    d = sitl_dir()
    if not (d / "start_sitl.sh").exists():
        raise SystemExit(f"no ArduCopter SITL at {d} (set DRONESWARM_ARDUPILOT_DIR)")
    base = free_base()
    with tempfile.TemporaryDirectory() as run:
        env = dict(os.environ, SITL_BASE_PORT=str(base), SITL_SPEEDUP=str(args.speedup))
        started = time.monotonic()
        subprocess.run([str(d / "start_sitl.sh"), run, "1"], env=env, check=True,
                       capture_output=True)  # fmt: skip
        try:
            asyncio.run(measure(base, args.window_s, started))
        finally:
            subprocess.run([str(d / "stop_sitl.sh"), run], capture_output=True, check=False)


if __name__ == "__main__":
    main()
