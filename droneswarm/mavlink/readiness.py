"""Is a vehicle ready to arm and fly a mission? Read from the vehicle, not assumed.

A real autopilot needs tens of seconds after boot (ArduCopter SITL: 35-40 s at speed-up
1) before its estimator has a position; until GPS lock it reports lat = lon = 0. The
checks, each with what is missing in words:
- sensors: every SYS_STATUS sensor that is present and enabled is healthy;
- prearm: the MAV_SYS_STATUS_PREARM_CHECK bit is healthy, where the vehicle reports it
  (ArduPilot does; the refusal reasons arrive as "PreArm: ..." STATUSTEXTs, kept);
- gps: GPS_RAW_INT fix type 3D or better (passed, said so, where SYS_STATUS reports no
  GPS present: a GPS-denied vehicle flies on its local position);
- ekf (ArduPilot profiles): EKF_STATUS_REPORT has attitude, horizontal velocity,
  absolute horizontal and vertical position and a predicted absolute position, and is
  neither uninitialised nor in constant-position mode;
- position: LOCAL_POSITION_NED and a GLOBAL_POSITION_INT away from (0, 0);
- home: HOME_POSITION received.

`wait_ready(adapter, timeout_s=..., on_progress=...)` waits until all pass, calling
on_progress with a Readiness whenever a check or its detail changes, and every
progress_period_s otherwise; on timeout it raises ReadinessError naming every check
still failing, with its detail and the last PreArm messages.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from droneswarm.mavlink import enums as E
from droneswarm.mavlink.errors import MavlinkError
from droneswarm.mavlink.profiles import AutopilotProfile
from droneswarm.mavlink.state import AdapterState

MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_EKF_STATUS_REPORT = 193
MSG_STATUSTEXT = 253
EKF_REQUIRED = {
    "ATTITUDE": E.EKF_ATTITUDE,
    "VELOCITY_HORIZ": E.EKF_VELOCITY_HORIZ,
    "POS_HORIZ_ABS": E.EKF_POS_HORIZ_ABS,
    "POS_VERT_ABS": E.EKF_POS_VERT_ABS,
    "PRED_POS_HORIZ_ABS": E.EKF_PRED_POS_HORIZ_ABS,
}
EKF_FORBIDDEN = {"CONST_POS_MODE": E.EKF_CONST_POS_MODE, "UNINITIALIZED": E.EKF_UNINITIALIZED}


@dataclass(frozen=True, slots=True)
class Check:
    name: str
    ok: bool
    detail: str  # what is missing (or what was seen, when ok)


@dataclass(frozen=True, slots=True)
class Readiness:
    sysid: int
    elapsed_s: float
    checks: tuple[Check, ...]
    prearm_messages: tuple[str, ...]  # latest "PreArm: ..." STATUSTEXTs, oldest first

    @property
    def ready(self) -> bool:
        return all(c.ok for c in self.checks)

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.checks if not c.ok)

    def line(self) -> str:
        """One progress line: `sysid 1: ready after 3.2 s` or what is still missing."""
        if self.ready:
            return f"sysid {self.sysid}: ready after {self.elapsed_s:.1f} s"
        parts = [f"{c.name} ({c.detail})" for c in self.checks if not c.ok]
        text = f"sysid {self.sysid}: waiting {self.elapsed_s:.0f} s for " + ", ".join(parts)
        if self.prearm_messages:
            text += f"; last: {self.prearm_messages[-1]}"
        return text


class ReadinessError(MavlinkError, TimeoutError):
    """The vehicle did not become ready in time; `readiness` says what was missing."""

    def __init__(self, readiness: Readiness, timeout_s: float) -> None:
        self.readiness = readiness
        details = "; ".join(f"{c.name}: {c.detail}" for c in readiness.checks if not c.ok)
        text = f"sysid {readiness.sysid} not ready after {timeout_s:.0f} s: {details}"
        if readiness.prearm_messages:
            text += " (vehicle says: " + " | ".join(readiness.prearm_messages) + ")"
        super().__init__(text)


def _bit_names(mask: int, enum: dict[int, Any] | None) -> str:
    names = []
    for bit in range(32):
        if mask & (1 << bit):
            entry = enum.get(1 << bit) if enum else None
            name = entry.name if entry is not None else f"bit {bit}"
            names.append(
                name.removeprefix("MAV_SYS_STATUS_SENSOR_").removeprefix("MAV_SYS_STATUS_")
            )
    return ", ".join(names)


class ReadinessTracker:
    """Keeps the latest readiness messages of one vehicle and evaluates the checks."""

    def __init__(self, profile: AutopilotProfile, sensor_enum: dict[int, Any] | None) -> None:
        self.profile = profile
        self.sensor_enum = sensor_enum
        self.sys_status: tuple[int, int, int] | None = None  # present, enabled, health
        self.gps_fix: int | None = None
        self.ekf_flags: int | None = None
        self.prearm: deque[str] = deque(maxlen=3)

    def feed(self, msg: Any) -> None:
        mid = msg.get_msgId()
        if mid == MSG_SYS_STATUS:
            self.sys_status = (
                msg.onboard_control_sensors_present,
                msg.onboard_control_sensors_enabled,
                msg.onboard_control_sensors_health,
            )
        elif mid == MSG_GPS_RAW_INT:
            self.gps_fix = msg.fix_type
        elif mid == MSG_EKF_STATUS_REPORT:
            self.ekf_flags = msg.flags
        elif mid == MSG_STATUSTEXT:
            text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else msg.text
            if text.lower().startswith(("prearm", "arm:")):
                self.prearm.append(text.rstrip("\x00"))

    def checks(self, st: AdapterState) -> tuple[Check, ...]:
        out = [self._sensors(), self._prearm(), self._gps()]
        if self.profile.sends_ekf_status:
            out.append(self._ekf())
        out.append(self._position(st))
        out.append(
            Check(
                "home", st.home is not None, "HOME_POSITION" + ("" if st.home else " not received")
            )
        )
        return tuple(out)

    def _sensors(self) -> Check:
        if self.sys_status is None:
            return Check("sensors", False, "no SYS_STATUS yet")
        present, enabled, health = self.sys_status
        bad = present & enabled & ~health & ~E.MAV_SYS_STATUS_PREARM_CHECK
        if bad:
            return Check("sensors", False, "unhealthy: " + _bit_names(bad, self.sensor_enum))
        return Check("sensors", True, "all enabled sensors healthy")

    def _prearm(self) -> Check:
        if self.sys_status is None:
            return Check("prearm", False, "no SYS_STATUS yet")
        present, _enabled, health = self.sys_status
        if not present & E.MAV_SYS_STATUS_PREARM_CHECK:
            return Check("prearm", True, "not reported by this vehicle")
        ok = bool(health & E.MAV_SYS_STATUS_PREARM_CHECK)
        return Check("prearm", ok, "pre-arm checks " + ("pass" if ok else "fail"))

    def _has_gps(self) -> bool:
        """False only when SYS_STATUS says no GPS is present (a GPS-denied vehicle)."""
        return self.sys_status is None or bool(self.sys_status[0] & E.MAV_SYS_STATUS_SENSOR_GPS)

    def _gps(self) -> Check:
        if not self._has_gps():
            return Check("gps", True, "no GPS on this vehicle (SYS_STATUS)")
        if self.gps_fix is None:
            return Check("gps", False, "no GPS_RAW_INT yet")
        ok = self.gps_fix >= E.GPS_FIX_TYPE_3D_FIX
        return Check("gps", ok, f"fix type {self.gps_fix}" + ("" if ok else " (need 3D: 3)"))

    def _ekf(self) -> Check:
        f = self.ekf_flags
        if f is None:
            return Check("ekf", False, "no EKF_STATUS_REPORT yet")
        lacking = [n for n, bit in EKF_REQUIRED.items() if not f & bit]
        extra = [n for n, bit in EKF_FORBIDDEN.items() if f & bit]
        if lacking or extra:
            why = ", ".join([f"no {n}" for n in lacking] + extra)
            return Check("ekf", False, f"flags 0x{f:x}: {why}")
        return Check("ekf", True, f"flags 0x{f:x}")

    def _position(self, st: AdapterState) -> Check:
        if not all(math.isfinite(v) for v in st.position_ned_m):
            return Check("position", False, "no LOCAL_POSITION_NED yet")
        if not self._has_gps():
            return Check("position", True, "LOCAL_POSITION_NED (no GPS)")
        if not (math.isfinite(st.lat_deg) and (st.lat_deg, st.lon_deg) != (0.0, 0.0)):
            return Check("position", False, "GLOBAL_POSITION_INT still at lat = lon = 0")
        return Check("position", True, "LOCAL_POSITION_NED and GLOBAL_POSITION_INT")


class ReadinessSource(Protocol):
    """What wait_ready needs from a DroneAdapter."""

    sysid: int
    dialect: Any

    @property
    def profile(self) -> AutopilotProfile: ...

    @property
    def state(self) -> AdapterState: ...

    def expect(self, *msg_ids: int, maxsize: int = 64) -> Any: ...


async def wait_ready(
    adapter: ReadinessSource,
    *,
    timeout_s: float,
    on_progress: Callable[[Readiness], None] | None = None,
    progress_period_s: float = 2.0,
) -> Readiness:
    """Wait until every check passes; ReadinessError (naming what is missing) on timeout."""
    if not timeout_s > 0 or not progress_period_s > 0:
        raise MavlinkError(
            f"timeout_s and progress_period_s must be > 0 ({timeout_s}, {progress_period_s})"
        )
    loop = asyncio.get_running_loop()
    start = loop.time()
    tracker = ReadinessTracker(adapter.profile, adapter.dialect.enums.get("MAV_SYS_STATUS_SENSOR"))
    ids = (MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_EKF_STATUS_REPORT, MSG_STATUSTEXT)
    last_checks: tuple[Check, ...] | None = None
    last_report = -math.inf

    def evaluate() -> Readiness:
        tracker.profile = adapter.profile  # a first HEARTBEAT may name the autopilot late
        return Readiness(
            adapter.sysid, loop.time() - start, tracker.checks(adapter.state), tuple(tracker.prearm)
        )

    async with adapter.expect(*ids, maxsize=256) as inbox:
        while True:
            r = evaluate()
            now = loop.time()
            if on_progress is not None and (
                r.checks != last_checks or now - last_report >= progress_period_s
            ):
                on_progress(r)
                last_checks, last_report = r.checks, now
            if r.ready:
                return r
            remaining = start + timeout_s - now
            if remaining <= 0:
                raise ReadinessError(r, timeout_s)
            try:
                msg, _t = await inbox.get(min(remaining, progress_period_s))
            except TimeoutError:
                continue
            tracker.feed(msg)
            while len(inbox):
                tracker.feed(inbox.get_nowait()[0])
