"""Typed, unit-named events a DroneAdapter yields, and the Observation it derives.

Time base: `time_us` is the vehicle's boot time in microseconds (time_boot_ms * 1000,
or time_usec where a message has it); TARGET_RELATIVE's UNIX timestamp is mapped onto
it with the offset from SYSTEM_TIME. `rx_time_us` is when the link received the frame
(wall clock live, the recorded time on replay). Positions are NED metres in the drone's
own local frame unless a name says otherwise. Array shapes are in the field comments.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

ObservationKind = Literal["tag", "target"]
SecurityReason = Literal[
    "unsigned", "bad_signature", "replayed", "clock_ahead", "spoofed_peer", "crc",
    "truncated", "repinned",
]  # fmt: skip


@dataclass(frozen=True, slots=True)
class PoseEvent:
    """LOCAL_POSITION_NED (+ latest ATTITUDE yaw)."""

    sysid: int
    time_us: int
    rx_time_us: int
    position_ned_m: np.ndarray  # (3,) local frame
    velocity_ned_mps: np.ndarray  # (3,)
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class AttitudeEvent:
    sysid: int
    time_us: int
    rx_time_us: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class GlobalPositionEvent:
    """GLOBAL_POSITION_INT."""

    sysid: int
    time_us: int
    rx_time_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL
    relative_alt_m: float
    velocity_ned_mps: np.ndarray  # (3,)
    heading_deg: float


@dataclass(frozen=True, slots=True)
class BatteryEvent:
    sysid: int
    rx_time_us: int
    remaining_pct: float
    voltage_v: float
    current_a: float


@dataclass(frozen=True, slots=True)
class ModeEvent:
    """HEARTBEAT changes: flight mode and armed state."""

    sysid: int
    rx_time_us: int
    mode: str  # "GUIDED", "AUTO", "LAND", "RTL", ... or "CUSTOM(n)"
    armed: bool
    system_status: int


@dataclass(frozen=True, slots=True)
class GpsEvent:
    """GPS_RAW_INT or the absence of a fix."""

    sysid: int
    rx_time_us: int
    fix_type: int
    satellites_visible: int


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """Link health changed: up=False after the heartbeat timeout, True when it is back."""

    sysid: int
    rx_time_us: int
    up: bool
    reason: str


@dataclass(frozen=True, slots=True)
class SecurityEvent:
    """Frames claiming `sysid` were refused for `reason` (or the sysid was re-pinned to a
    new peer address). Coalesced (security.py): `count` is the running total for this
    sysid and reason, so events may skip numbers but never lose them."""

    sysid: int  # the sysid the frame claims (unauthenticated when refused)
    rx_time_us: int
    reason: SecurityReason
    count: int
    detail: str  # e.g. "from ('127.0.0.1', 40112), pinned to ('127.0.0.1', 14541)"
    link: str  # the link's URL


@dataclass(frozen=True, slots=True)
class MissionProgressEvent:
    """MISSION_CURRENT / MISSION_ITEM_REACHED, numbered as the uploaded list (ArduPilot's
    home item 0 is not counted: its seq k is item k - 1 here, and total excludes it)."""

    sysid: int
    rx_time_us: int
    current_seq: int
    reached_seq: int | None  # set for MISSION_ITEM_REACHED
    total: int


@dataclass(frozen=True, slots=True)
class StatusTextEvent:
    sysid: int
    rx_time_us: int
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class DetectionEvent:
    """A raw TARGET_RELATIVE (or LANDING_TARGET) as received, before any frame change."""

    sysid: int
    time_us: int
    rx_time_us: int
    kind: ObservationKind  # "tag" for AprilTags (VISION_FIDUCIAL), "target" otherwise
    object_id: int
    frame: int  # TARGET_OBS_FRAME
    position_m: np.ndarray  # (3,) in `frame`
    pos_std_m: np.ndarray  # (3,)
    q_sensor_wxyz: np.ndarray  # (4,) sensor frame -> vehicle-carried NED, zeros if unset


@dataclass(frozen=True, slots=True)
class Observation:
    """A detection turned into a position in the drone's local NED frame, ready to fuse.

    (source, seq) is unique per drone and dense: seq counts this adapter's observations
    from 0, in the order the vehicle time-stamped them, so later stages can count each
    exactly once and see gaps.
    """

    source: int  # sysid of the observing drone
    seq: int
    time_us: int
    kind: ObservationKind
    object_id: int
    position_local_m: np.ndarray  # (3,) drone's local NED frame
    cov_m2: np.ndarray  # (3, 3) propagates pose and sensor uncertainty
    drone_position_local_m: np.ndarray  # (3,) the interpolated pose used
    drone_yaw_rad: float


Event = (
    PoseEvent
    | AttitudeEvent
    | GlobalPositionEvent
    | BatteryEvent
    | ModeEvent
    | GpsEvent
    | LinkEvent
    | SecurityEvent
    | MissionProgressEvent
    | StatusTextEvent
    | DetectionEvent
    | Observation
)
