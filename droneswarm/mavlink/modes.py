"""Flight-mode names <-> HEARTBEAT (base_mode, custom_mode), per autopilot and vehicle type.

droneswarm speaks of canonical modes that every profile maps: GUIDED (hold / fly to a
commanded point), AUTO (run the uploaded mission), LAND, RTL; a firmware's own names
(LOITER, POSHOLD, QLAND, HOLD, ...) work too. PX4 encodes a mode as
main_mode << 16 | sub_mode << 24 in custom_mode; ArduPilot uses one mode number per
firmware, and which firmware it is follows from HEARTBEAT.type (ArduCopter for
multirotors and helicopters, ArduPlane for fixed wing and VTOL, Rover for ground rovers
and boats, ArduSub for submarines). The tables are ArduPilot's `enum class Number`
(mode.h of each vehicle) and PX4's px4_custom_mode.h. The bundled sitl fleet identifies
as PX4 (MAV_AUTOPILOT_PX4), so MAVSDK drives it with its PX4 logic.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from droneswarm.mavlink import enums as E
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
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

_PX4: dict[str, tuple[int, int]] = {
    "GUIDED": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),  # first: decode prefers it to LOITER
    "AUTO": (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION),
    "LAND": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    "RTL": (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
    "TAKEOFF": (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF),
    "READY": (PX4_MAIN_AUTO, PX4_SUB_AUTO_READY),
    "LOITER": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    "POSCTL": (PX4_MAIN_POSCTL, 0),
    "ALTCTL": (PX4_MAIN_ALTCTL, 0),
    "MANUAL": (PX4_MAIN_MANUAL, 0),
    "ACRO": (PX4_MAIN_ACRO, 0),
    "OFFBOARD": (PX4_MAIN_OFFBOARD, 0),
    "STABILIZED": (PX4_MAIN_STABILIZED, 0),
}


def _table(**modes: int) -> Mapping[str, int]:
    return MappingProxyType(modes)


ARDUCOPTER = _table(
    STABILIZE=0, ACRO=1, ALT_HOLD=2, AUTO=3, GUIDED=4, LOITER=5, RTL=6, CIRCLE=7, LAND=9,
    DRIFT=11, SPORT=13, FLIP=14, AUTOTUNE=15, POSHOLD=16, BRAKE=17, THROW=18,
    AVOID_ADSB=19, GUIDED_NOGPS=20, SMART_RTL=21, FLOWHOLD=22, FOLLOW=23, ZIGZAG=24,
    SYSTEMID=25, AUTOROTATE=26, AUTO_RTL=27, TURTLE=28,
)  # fmt: skip
ARDUPLANE = _table(
    MANUAL=0, CIRCLE=1, STABILIZE=2, TRAINING=3, ACRO=4, FBWA=5, FBWB=6, CRUISE=7,
    AUTOTUNE=8, AUTO=10, RTL=11, LOITER=12, TAKEOFF=13, AVOID_ADSB=14, GUIDED=15,
    QSTABILIZE=17, QHOVER=18, QLOITER=19, QLAND=20, QRTL=21, QAUTOTUNE=22, QACRO=23,
    THERMAL=24, LOITER_ALT_QLAND=25,
)  # fmt: skip
ROVER = _table(
    MANUAL=0, ACRO=1, STEERING=3, HOLD=4, LOITER=5, FOLLOW=6, SIMPLE=7, DOCK=8, CIRCLE=9,
    AUTO=10, RTL=11, SMART_RTL=12, GUIDED=15, INITIALISING=16,
)  # fmt: skip
ARDUSUB = _table(
    STABILIZE=0, ACRO=1, ALT_HOLD=2, AUTO=3, GUIDED=4, CIRCLE=7, SURFACE=9, POSHOLD=16,
    MANUAL=19, MOTOR_DETECT=20, SURFTRAK=21,
)  # fmt: skip

_PLANE_TYPES = frozenset({E.MAV_TYPE_FIXED_WING, *range(19, 26)})  # 19..25: VTOL types
_ROVER_TYPES = frozenset({E.MAV_TYPE_GROUND_ROVER, E.MAV_TYPE_SURFACE_BOAT})


class UnknownModeError(ValueError):
    """A mode name this autopilot family has no encoding for."""


def ardupilot_firmware(vehicle_type: int) -> str:
    """HEARTBEAT.type of an ArduPilot vehicle -> "ArduCopter", "ArduPlane", "Rover", "ArduSub"."""
    if vehicle_type in _PLANE_TYPES:
        return "ArduPlane"
    if vehicle_type in _ROVER_TYPES:
        return "Rover"
    if vehicle_type == E.MAV_TYPE_SUBMARINE:
        return "ArduSub"
    return "ArduCopter"  # multirotors, helicopters, and anything unlisted


def ardupilot_table(vehicle_type: int) -> Mapping[str, int]:
    return {"ArduPlane": ARDUPLANE, "Rover": ROVER, "ArduSub": ARDUSUB}.get(
        ardupilot_firmware(vehicle_type), ARDUCOPTER
    )


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


def encode_mode(
    autopilot: int, name: str, vehicle_type: int = E.MAV_TYPE_QUADROTOR
) -> tuple[int, int]:
    """Mode name -> (base_mode flags, custom_mode) for MAV_CMD_DO_SET_MODE."""
    key = name.upper()
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        table = ardupilot_table(vehicle_type)
        if key not in table:
            fw = ardupilot_firmware(vehicle_type)
            raise UnknownModeError(f"{fw} has no mode {name!r}; known: {sorted(table)}")
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, table[key]
    if key not in _PX4:
        raise UnknownModeError(f"PX4 has no mode {name!r}; known: {sorted(_PX4)}")
    main, sub = _PX4[key]
    return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(main, sub)


def decode_mode(
    autopilot: int, base_mode: int, custom_mode: int, vehicle_type: int = E.MAV_TYPE_QUADROTOR
) -> str:
    """HEARTBEAT fields -> mode name, or "CUSTOM(n)" when unknown."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"BASE({base_mode})"
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        for name, num in ardupilot_table(vehicle_type).items():
            if num == custom_mode:
                return name
        return f"CUSTOM({custom_mode})"
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    for name, (m, s) in _PX4.items():
        if m == main and (s == sub or (s == 0 and m != PX4_MAIN_AUTO)):
            return name
    return f"CUSTOM({custom_mode})"
