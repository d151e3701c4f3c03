"""AdapterState (the frozen snapshot callers read) and VehicleState (what the adapter updates).

The adapter updates plain attributes of VehicleState on every message (cheap); `snapshot`
copies them into an immutable AdapterState only when someone asks for `adapter.state`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from droneswarm.mavlink import modes

_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, slots=True)
class AdapterState:
    """Latest values of one vehicle. Vectors are (3,) tuples, NED metres, local frame."""

    sysid: int
    autopilot: int
    vehicle_type: int
    mode: str
    armed: bool
    system_status: int
    link_up: bool
    time_boot_us: int  # latest vehicle time seen
    position_ned_m: tuple[float, float, float]
    velocity_ned_mps: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    home: tuple[float, float, float] | None  # (lat_deg, lon_deg, alt_amsl_m)
    battery_pct: float
    voltage_v: float
    gps_fix_type: int
    satellites_visible: int
    landed_state: int
    mission_seq: int
    mission_total: int
    mission_reached: int  # last MISSION_ITEM_REACHED seq, -1 before any
    messages: int
    heartbeats: int
    link_losses: int
    events_dropped: int
    detections: int
    observations: int
    detections_rejected: dict[str, int]
    streams_failed: tuple[str, ...]
    handler_errors: int  # messages whose values could not be turned into an event
    time_resets: int  # vehicle clock went back (reboot): pose history restarted
    global_positions_no_fix: int = 0  # GLOBAL_POSITION_INT at lat = lon = 0 (no fix), skipped
    # frames claiming this sysid refused by signing or pinning, CRC errors and truncated
    # frames, and re-pins, by reason (droneswarm.mavlink.security); absent reasons: 0
    security: dict[str, int] = field(default_factory=dict)


class VehicleState:
    """The adapter's working state (a plain object; AdapterState is its frozen copy)."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.autopilot = modes.MAV_AUTOPILOT_PX4
        self.vehicle_type = 0
        self.mode = "UNKNOWN"
        self.armed = False
        self.system_status = 0
        self.time_boot_us = 0
        self.position: tuple[float, float, float] = _NAN3
        self.velocity: tuple[float, float, float] = _NAN3
        self.roll = self.pitch = self.yaw = math.nan
        self.lat = self.lon = self.alt = self.rel_alt = math.nan
        self.home: tuple[float, float, float] | None = None
        self.battery_pct = self.voltage_v = math.nan
        self.battery_status_seen = False
        self.fix_type = 0
        self.satellites = 0
        self.landed_state = 0
        self.mission_seq = -1
        self.mission_total = 0
        self.mission_reached = -1
        self.messages = 0
        self.heartbeats = 0
        self.events_dropped = 0
        self.detections = 0
        self.unix_offset_us: int | None = None
        self.streams_failed: list[str] = []
        self.handler_errors = 0
        self.global_positions_no_fix = 0
