"""Flight-mode names <-> HEARTBEAT (base_mode, custom_mode) for PX4 and ArduCopter.

droneswarm speaks of five canonical modes: GUIDED (hold / fly to a commanded point),
AUTO (run the uploaded mission), LAND, RTL and TAKEOFF. PX4 encodes a mode as
main_mode << 16 | sub_mode << 24 in custom_mode; ArduCopter uses its mode number.
The bundled sitl fleet identifies as PX4 (MAV_AUTOPILOT_PX4), so MAVSDK drives it with
its PX4 logic; real ArduPilot vehicles decode through the ArduCopter table.
"""

from __future__ import annotations

from droneswarm.mavlink.enums import (
    MAV_AUTOPILOT_ARDUPILOTMEGA as MAV_AUTOPILOT_ARDUPILOTMEGA,
)
from droneswarm.mavlink.enums import MAV_AUTOPILOT_PX4 as MAV_AUTOPILOT_PX4
from droneswarm.mavlink.enums import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED as MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
)
from droneswarm.mavlink.enums import MAV_MODE_FLAG_SAFETY_ARMED as MAV_MODE_FLAG_SAFETY_ARMED

# PX4 main modes and AUTO sub modes (px4_custom_mode.h)
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

_PX4: dict[str, tuple[int, int]] = {
    "GUIDED": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    "AUTO": (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION),
    "LAND": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    "RTL": (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
    "TAKEOFF": (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF),
    "READY": (PX4_MAIN_AUTO, PX4_SUB_AUTO_READY),
    "POSCTL": (PX4_MAIN_POSCTL, 0),
    "ALTCTL": (PX4_MAIN_ALTCTL, 0),
    "MANUAL": (PX4_MAIN_MANUAL, 0),
    "OFFBOARD": (PX4_MAIN_OFFBOARD, 0),
}

_ARDUCOPTER: dict[str, int] = {
    "STABILIZE": 0,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "LAND": 9,
    "BRAKE": 17,
}


class UnknownModeError(ValueError):
    """A mode name this autopilot family has no encoding for."""


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


def encode_mode(autopilot: int, name: str) -> tuple[int, int]:
    """Canonical mode name -> (base_mode flags, custom_mode) for MAV_CMD_DO_SET_MODE."""
    key = name.upper()
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        if key not in _ARDUCOPTER:
            raise UnknownModeError(f"ArduCopter has no mode {name!r}; known: {sorted(_ARDUCOPTER)}")
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _ARDUCOPTER[key]
    if key not in _PX4:
        raise UnknownModeError(f"PX4 has no mode {name!r}; known: {sorted(_PX4)}")
    main, sub = _PX4[key]
    return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(main, sub)


def decode_mode(autopilot: int, base_mode: int, custom_mode: int) -> str:
    """HEARTBEAT fields -> canonical mode name, or "CUSTOM(n)" when unknown."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"BASE({base_mode})"
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        for name, num in _ARDUCOPTER.items():
            if num == custom_mode:
                return name
        return f"CUSTOM({custom_mode})"
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    for name, (m, s) in _PX4.items():
        if m == main and (s == sub or (s == 0 and m != PX4_MAIN_AUTO)):
            return name
    return f"CUSTOM({custom_mode})"
