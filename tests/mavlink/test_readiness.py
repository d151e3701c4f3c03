"""Readiness read from the vehicle: progress while waiting, an error naming what is missing."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import AsyncIterator
from typing import Any

import pytest

from droneswarm.mavlink import enums as E
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.profiles import AutopilotProfile, profile_for
from droneswarm.mavlink.readiness import Readiness, ReadinessError, wait_ready
from droneswarm.mavlink.state import AdapterState, VehicleState
from droneswarm.mavlink.subscription import Subscription

D = load_dialect()
SENSORS = 0x5371FC2F  # what ArduCopter SITL reports present (and, when healthy, health)
ENABLED = 0x52619C2F


class FakeSource:
    """Stands in for a DroneAdapter: a state and a feed of messages."""

    def __init__(self, autopilot: int = E.MAV_AUTOPILOT_ARDUPILOTMEGA) -> None:
        self.sysid = 1
        self.dialect = D
        self._profile = profile_for(autopilot, E.MAV_TYPE_QUADROTOR)
        s = VehicleState(1)
        self._state = AdapterState(
            sysid=1, autopilot=autopilot, vehicle_type=2, mode="STABILIZE", armed=False,
            system_status=3, link_up=True, time_boot_us=0, position_ned_m=(math.nan,) * 3,
            velocity_ned_mps=(0.0,) * 3, roll_rad=0, pitch_rad=0, yaw_rad=0, lat_deg=0.0,
            lon_deg=0.0, alt_m=0, relative_alt_m=0, home=None, battery_pct=100,
            voltage_v=12, gps_fix_type=0, satellites_visible=0, landed_state=1,
            mission_seq=-1, mission_total=0, mission_reached=-1, messages=0,
            heartbeats=1, link_losses=0, events_dropped=0, detections=0, observations=0,
            detections_rejected={}, streams_failed=(), handler_errors=0, time_resets=0,
        )  # fmt: skip
        del s
        self.boxes: list[Subscription[Any]] = []

    @property
    def profile(self) -> AutopilotProfile:
        return self._profile

    @property
    def state(self) -> AdapterState:
        return self._state

    def update(self, **kw: Any) -> None:
        self._state = dataclasses.replace(self._state, **kw)

    @contextlib.asynccontextmanager
    async def expect(self, *ids: int, maxsize: int = 64) -> AsyncIterator[Subscription[Any]]:
        box: Subscription[Any] = Subscription(maxsize)
        self.boxes.append(box)
        try:
            yield box
        finally:
            self.boxes.remove(box)

    def feed(self, msg: Any) -> None:
        for b in self.boxes:
            b.put((msg, 0))


def sys_status(health: int) -> Any:
    return D.MAVLink_sys_status_message(
        SENSORS, ENABLED, health, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0
    )


def gps(fix: int) -> Any:
    return D.MAVLink_gps_raw_int_message(0, fix, 0, 0, 0, 0, 0, 0, 0, 10)


def ekf(flags: int) -> Any:
    return D.MAVLink_ekf_status_report_message(flags, 0, 0, 0, 0, 0)


def text(t: str) -> Any:
    return D.MAVLink_statustext_message(3, t.encode())


async def _ticks(n: int = 3) -> None:
    for _ in range(n):
        await asyncio.sleep(0)


async def test_waits_reports_progress_then_ready() -> None:
    src = FakeSource()
    lines: list[Readiness] = []
    task = asyncio.create_task(wait_ready(src, timeout_s=5.0, on_progress=lines.append))
    await _ticks()
    assert lines and set(lines[0].missing) == {
        "sensors",
        "prearm",
        "gps",
        "ekf",
        "position",
        "home",
    }
    src.feed(sys_status(SENSORS & ~E.MAV_SYS_STATUS_PREARM_CHECK & ~E.MAV_SYS_STATUS_SENSOR_GPS))
    src.feed(gps(1))
    src.feed(ekf(0xA7))  # SITL before GPS lock: constant-position mode
    src.feed(text("PreArm: Need Position Estimate"))
    await _ticks()
    last = lines[-1]
    assert not last.ready
    assert "unhealthy: GPS" in {c.name: c.detail for c in last.checks}["sensors"]
    assert "CONST_POS_MODE" in {c.name: c.detail for c in last.checks}["ekf"]
    assert "PreArm: Need Position Estimate" in last.line()
    src.feed(sys_status(SENSORS))
    src.feed(gps(3))
    src.feed(ekf(0x33F))  # what SITL reports once the EKF uses GPS
    src.update(position_ned_m=(0.0, 0.0, 0.0), lat_deg=-35.36, lon_deg=149.16,
               home=(-35.36, 149.16, 584.0))  # fmt: skip
    src.feed(gps(3))  # any message makes it look again
    r = await asyncio.wait_for(task, 2.0)
    assert r.ready and lines[-1].ready and "ready after" in r.line()


async def test_timeout_names_everything_missing() -> None:
    src = FakeSource()
    src.feed(text("ignored: before the wait"))
    task = asyncio.create_task(wait_ready(src, timeout_s=0.3, progress_period_s=0.1))
    await _ticks()
    src.feed(sys_status(SENSORS))
    src.feed(ekf(0x33F & ~E.EKF_POS_HORIZ_ABS))
    src.feed(text("PreArm: GPS 1: Bad fix"))
    with pytest.raises(ReadinessError) as info:
        await task
    msg = str(info.value)
    assert "not ready after 0 s" in msg
    assert "gps: no GPS_RAW_INT yet" in msg
    assert "ekf: flags 0x32f: no POS_HORIZ_ABS" in msg
    assert "home: HOME_POSITION not received" in msg
    assert "position: no LOCAL_POSITION_NED yet" in msg
    assert "vehicle says: PreArm: GPS 1: Bad fix" in msg
    assert "sensors" not in info.value.readiness.missing
    assert isinstance(info.value, TimeoutError)


async def test_lat_lon_zero_is_not_a_position() -> None:
    src = FakeSource(E.MAV_AUTOPILOT_PX4)  # PX4: no EKF_STATUS_REPORT check
    src.update(position_ned_m=(0.0, 0.0, 0.0), home=(0.0, 0.0, 0.0))
    task = asyncio.create_task(wait_ready(src, timeout_s=0.2, progress_period_s=0.05))
    await _ticks()
    src.feed(D.MAVLink_sys_status_message(0x2F, 0x2F, 0x2F, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0))
    src.feed(gps(3))
    with pytest.raises(ReadinessError, match="lat = lon = 0") as info:
        await task
    assert info.value.readiness.missing == ("position",)
    names = [c.name for c in info.value.readiness.checks]
    assert (
        "ekf" not in names
        and {c.name: c.detail for c in info.value.readiness.checks}["prearm"]
        == "not reported by this vehicle"
    )


async def test_bad_arguments() -> None:
    from droneswarm.mavlink.errors import MavlinkError

    with pytest.raises(MavlinkError, match="timeout_s"):
        await wait_ready(FakeSource(), timeout_s=0)


async def test_gps_denied_vehicle_needs_no_fix() -> None:
    """A vehicle whose SYS_STATUS has no GPS present (the bundled fleet's GPS-denied
    drones) is ready on its local position alone."""
    src = FakeSource(E.MAV_AUTOPILOT_PX4)
    src.update(position_ned_m=(1.0, 2.0, -3.0), home=(47.0, 8.0, 400.0))
    task = asyncio.create_task(wait_ready(src, timeout_s=2.0))
    await _ticks()
    no_gps = 0x2F & ~E.MAV_SYS_STATUS_SENSOR_GPS
    src.feed(D.MAVLink_sys_status_message(no_gps, no_gps, no_gps, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0))
    r = await asyncio.wait_for(task, 2.0)
    detail = {c.name: c.detail for c in r.checks}
    assert r.ready and "no GPS" in detail["gps"] and "no GPS" in detail["position"]
