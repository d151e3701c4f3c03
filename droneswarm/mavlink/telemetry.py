"""Telemetry: one vehicle's MAVLink messages -> VehicleState updates and typed events.

One method per message id (`handlers`), each small: update the state, build the event of
events.py with unit-named fields, hand it to `emit`. Detections (TARGET_RELATIVE,
LANDING_TARGET) become DetectionEvents and go on to the ObservationBuilder. Time base as
events.py says: time_us is vehicle boot time; a UNIX time stamp (TARGET_RELATIVE) is
mapped with the SYSTEM_TIME offset, a stamp below 1e15 us is taken as boot time already;
UNIX-stamped detections that arrive before the first SYSTEM_TIME wait for it (at most
ObservationConfig.max_pending of them; beyond that they are rejected as no_system_time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from droneswarm.mavlink import modes, profiles
from droneswarm.mavlink.events import (
    AttitudeEvent,
    BatteryEvent,
    DetectionEvent,
    GlobalPositionEvent,
    GpsEvent,
    MissionProgressEvent,
    ModeEvent,
    ObservationKind,
    PoseEvent,
    StatusTextEvent,
)
from droneswarm.mavlink.health import LinkHealth
from droneswarm.mavlink.observe import ObservationBuilder, ObservationConfig
from droneswarm.mavlink.state import VehicleState

LANDING_TARGET_TYPE_VISION_FIDUCIAL = 2
from droneswarm.mavlink.enums import (  # noqa: E402
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
)

_UNIX_US_MIN = 10**15  # a timestamp above this is UNIX time (after 2001), below boot time


class Telemetry:
    def __init__(
        self,
        sysid: int,
        component: int,
        state: VehicleState,
        emit: Callable[[Any], None],
        obs: ObservationBuilder,
        obs_config: ObservationConfig,
        health: LinkHealth,
        now_us: Callable[[], int],
    ) -> None:
        self.sysid = sysid
        self.component = component
        self.s = state
        self.emit = emit
        self.obs = obs
        self.obs_config = obs_config
        self.health = health
        self.now_us = now_us
        self._awaiting_time: list[tuple[Any, int]] = []
        self.handlers: dict[int, Callable[[Any, int], None]] = {
            0: self._on_heartbeat,
            1: self._on_sys_status,
            2: self._on_system_time,
            24: self._on_gps_raw,
            30: self._on_attitude,
            32: self._on_local_position,
            33: self._on_global_position,
            42: self._on_mission_current,
            46: self._on_mission_item_reached,
            147: self._on_battery_status,
            149: self._on_landing_target,
            242: self._on_home_position,
            245: self._on_extended_sys_state,
            253: self._on_statustext,
            511: self._on_target_relative,
        }

    def _on_heartbeat(self, m: Any, t: int) -> None:
        if m.get_srcComponent() != self.component:
            return
        s = self.s
        s.heartbeats += 1
        s.autopilot = m.autopilot
        s.vehicle_type = m.type
        self.health.heartbeat(self.now_us())
        mode = modes.decode_mode(m.autopilot, m.base_mode, m.custom_mode, m.type)
        armed = bool(m.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED)
        if mode != s.mode or armed != s.armed or m.system_status != s.system_status:
            s.mode, s.armed, s.system_status = mode, armed, m.system_status
            self.emit(ModeEvent(self.sysid, t, mode, armed, m.system_status))

    def _on_sys_status(self, m: Any, t: int) -> None:
        s = self.s
        if s.battery_status_seen:
            return
        pct = float(m.battery_remaining) if m.battery_remaining >= 0 else math.nan
        volt = m.voltage_battery / 1000.0 if m.voltage_battery != 0xFFFF else math.nan
        amp = m.current_battery / 100.0 if m.current_battery >= 0 else math.nan
        s.battery_pct, s.voltage_v = pct, volt
        self.emit(BatteryEvent(self.sysid, t, pct, volt, amp))

    def _on_battery_status(self, m: Any, t: int) -> None:
        s = self.s
        s.battery_status_seen = True
        pct = float(m.battery_remaining) if m.battery_remaining >= 0 else math.nan
        cells = [v for v in m.voltages if v != 0xFFFF]
        volt = sum(cells) / 1000.0 if cells else math.nan
        amp = m.current_battery / 100.0 if m.current_battery >= 0 else math.nan
        s.battery_pct, s.voltage_v = pct, volt
        self.emit(BatteryEvent(self.sysid, t, pct, volt, amp))

    def _on_system_time(self, m: Any, t: int) -> None:
        if m.time_unix_usec:
            self.s.unix_offset_us = m.time_unix_usec - m.time_boot_ms * 1000
            if self._awaiting_time:  # detections that came before the first SYSTEM_TIME
                waiting, self._awaiting_time = self._awaiting_time, []
                for msg, rx in waiting:
                    self.s.detections -= 1  # counted when first seen
                    self.handlers[msg.get_msgId()](msg, rx)

    def _wait_for_time(self, m: Any, t: int) -> None:
        """Hold a UNIX-stamped detection until SYSTEM_TIME gives the offset (bounded)."""
        if len(self._awaiting_time) < self.obs_config.max_pending:
            self._awaiting_time.append((m, t))
        else:
            self.obs.rejected.add("no_system_time")

    def _on_gps_raw(self, m: Any, t: int) -> None:
        s = self.s
        if m.fix_type != s.fix_type or m.satellites_visible != s.satellites:
            s.fix_type, s.satellites = m.fix_type, m.satellites_visible
            self.emit(GpsEvent(self.sysid, t, m.fix_type, m.satellites_visible))

    def _on_attitude(self, m: Any, t: int) -> None:
        s = self.s
        time_us = m.time_boot_ms * 1000
        s.roll, s.pitch, s.yaw = m.roll, m.pitch, m.yaw
        if time_us > s.time_boot_us:
            s.time_boot_us = time_us
        self.obs.add_attitude(time_us, m.roll, m.pitch, m.yaw)
        self.emit(AttitudeEvent(self.sysid, time_us, t, m.roll, m.pitch, m.yaw))

    def _on_local_position(self, m: Any, t: int) -> None:
        s = self.s
        time_us = m.time_boot_ms * 1000
        s.position = (m.x, m.y, m.z)
        s.velocity = (m.vx, m.vy, m.vz)
        if time_us > s.time_boot_us:
            s.time_boot_us = time_us
        self.emit(
            PoseEvent(self.sysid, time_us, t, np.array(s.position), np.array(s.velocity), s.yaw)
        )
        self.obs.add_pose(time_us, m.x, m.y, m.z)

    def _on_global_position(self, m: Any, t: int) -> None:
        s = self.s
        if m.lat == 0 and m.lon == 0:  # ArduPilot before GPS lock: no position, not (0, 0)
            s.global_positions_no_fix += 1
            return
        s.lat, s.lon = m.lat * 1e-7, m.lon * 1e-7
        s.alt, s.rel_alt = m.alt * 1e-3, m.relative_alt * 1e-3
        hdg = m.hdg / 100.0 if m.hdg != 0xFFFF else math.nan
        vel = np.array((m.vx * 0.01, m.vy * 0.01, m.vz * 0.01))
        self.emit(
            GlobalPositionEvent(
                self.sysid, m.time_boot_ms * 1000, t, s.lat, s.lon, s.alt, s.rel_alt, vel, hdg
            )
        )

    def _on_home_position(self, m: Any, t: int) -> None:
        self.s.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)

    def _on_extended_sys_state(self, m: Any, t: int) -> None:
        self.s.landed_state = m.landed_state

    def _home_items(self) -> int:
        """1 where mission seq 0 is home (ArduPilot): progress is reported in the caller's
        numbering (item 0 = the first uploaded item), as the mission protocol uploads."""
        s = self.s
        return int(profiles.profile_for(s.autopilot, s.vehicle_type).home_in_mission_seq0)

    def _on_mission_current(self, m: Any, t: int) -> None:
        s = self.s
        off = self._home_items()
        total = getattr(m, "total", 0xFFFF)
        if total != 0xFFFF:
            s.mission_total = max(total - off, 0)
        seq = m.seq - off
        if s.mission_total and seq >= s.mission_total:  # ArduPilot, mission over: one past
            seq = s.mission_total - 1
        if seq != s.mission_seq:
            s.mission_seq = seq
            self.emit(MissionProgressEvent(self.sysid, t, seq, None, s.mission_total))

    def _on_mission_item_reached(self, m: Any, t: int) -> None:
        s = self.s
        seq = m.seq - self._home_items()
        s.mission_reached = seq
        self.emit(MissionProgressEvent(self.sysid, t, s.mission_seq, seq, s.mission_total))

    def _on_statustext(self, m: Any, t: int) -> None:
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, bytes) else str(m.text)
        self.emit(StatusTextEvent(self.sysid, t, m.severity, text))

    # ---- detections ---------------------------------------------------------------------
    def _detection_time_us(self, stamp_us: int) -> int | None:
        """A sender's time stamp (UNIX or boot time) -> vehicle boot time, or None."""
        if stamp_us < _UNIX_US_MIN:
            return int(stamp_us)
        off = self.s.unix_offset_us
        return None if off is None else int(stamp_us - off)

    def _on_target_relative(self, m: Any, t: int) -> None:
        self.s.detections += 1
        time_us = self._detection_time_us(m.timestamp)
        if time_us is None:
            self._wait_for_time(m, t)
            return
        kind: ObservationKind = "tag" if m.type == LANDING_TARGET_TYPE_VISION_FIDUCIAL else "target"
        det = DetectionEvent(
            self.sysid, time_us, t, kind, m.id, m.frame,
            np.array((m.x, m.y, m.z)), np.array(m.pos_std, dtype=float),
            np.array(m.q_sensor, dtype=float),
        )  # fmt: skip
        self.emit(det)
        self.obs.add_detection(det)

    def _on_landing_target(self, m: Any, t: int) -> None:
        self.s.detections += 1
        rej = self.obs.rejected
        frame = {
            MAV_FRAME_LOCAL_NED: 0,
            MAV_FRAME_BODY_FRD: 1,
            MAV_FRAME_LOCAL_OFFSET_NED: 2,
            MAV_FRAME_BODY_NED: 2,
        }.get(m.frame)
        if not getattr(m, "position_valid", 0):
            rej.add("no_position")
            return
        if frame is None:
            rej.add("unsupported_frame")
            return
        time_us = self._detection_time_us(m.time_usec)
        if time_us is None:
            self._wait_for_time(m, t)
            return
        oc = self.obs_config
        pos = np.array((m.x, m.y, m.z))
        rng = float(np.linalg.norm(pos)) if frame != 0 else float(m.distance)
        std = np.asarray(oc.landing_target_base_std_m) + oc.landing_target_std_per_m * rng
        kind: ObservationKind = "tag" if m.type == LANDING_TARGET_TYPE_VISION_FIDUCIAL else "target"
        det = DetectionEvent(
            self.sysid, time_us, t, kind, m.target_num, frame, pos, std, np.zeros(4)
        )
        self.emit(det)
        self.obs.add_detection(det)
