"""COMMAND_LONG / COMMAND_INT on a sim vehicle: what each MAV_CMD does, and its ACK.

Every command is answered with COMMAND_ACK (target = the sender): MAV_RESULT_ACCEPTED,
DENIED (not now, e.g. takeoff while disarmed) or UNSUPPORTED (a command sitl does not
implement). Params follow MAVSDK's PX4 conventions: DO_SET_MODE carries the PX4 main
mode in param2 and the sub mode in param3; NAV_TAKEOFF's param7 is AMSL in COMMAND_LONG;
NaN means "unset" everywhere.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from droneswarm.mavlink import modes
from sitl import telemetry as tm
from sitl.autopilot import RESULT_ACCEPTED, RESULT_DENIED

if TYPE_CHECKING:
    from sitl.vehicle import SimVehicle

RESULT_UNSUPPORTED = 3


def handle_command(v: SimVehicle, msg: Any, is_int: bool) -> None:
    """Execute a COMMAND_LONG / COMMAND_INT and answer it with COMMAND_ACK, always."""
    v.stats.commands += 1
    cmd = msg.command
    try:
        result = execute(v, msg, cmd, is_int)
    except (ValueError, OverflowError):
        result = v.dialect.MAV_RESULT_DENIED
    if result == RESULT_UNSUPPORTED:
        v.stats.commands_unsupported += 1
    v.send(
        v.dialect.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
    )


def _cmd_position(msg: Any, is_int: bool) -> tuple[int, int, int, float]:
    """(frame, x degE7, y degE7, z) of a positional command's params 5..7."""
    if is_int:
        return msg.frame, msg.x, msg.y, msg.z
    lat, lon = msg.param5, msg.param6
    x = int(round(lat * 1e7)) if math.isfinite(lat) else 0
    y = int(round(lon * 1e7)) if math.isfinite(lon) else 0
    return 0, x, y, msg.param7  # COMMAND_LONG: global, altitude AMSL


def execute(v: SimVehicle, msg: Any, cmd: int, is_int: bool) -> int:
    """The MAV_RESULT of one command (MAV_RESULT_UNSUPPORTED for what sitl does not do)."""
    ap = v.autopilot
    p1, p2 = msg.param1, msg.param2
    if cmd == 400:  # COMPONENT_ARM_DISARM
        force = _int(p2) == 21196
        return ap.arm(force) if p1 >= 0.5 else ap.disarm(force)
    if cmd == 22:  # NAV_TAKEOFF
        frame, _x, _y, z = _cmd_position(msg, is_int)
        alt_rel: float | None = None
        if math.isfinite(z) and z != 0.0:
            alt_rel = z - v.home_geo.alt_m if frame in (0, 5) else z
        return ap.takeoff(alt_rel)
    if cmd == 21:  # NAV_LAND
        return ap.land()
    if cmd == 20:  # NAV_RETURN_TO_LAUNCH
        return ap.rtl()
    if cmd == 176:  # DO_SET_MODE
        base = _int(p1)
        if not base & modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return RESULT_UNSUPPORTED
        custom = modes.px4_custom_mode(_int(p2), _int(msg.param3))
        name = modes.decode_mode(modes.MAV_AUTOPILOT_PX4, base, custom)
        return ap.set_mode(name)
    if cmd == 300:  # MISSION_START
        first = _int(p1) if p1 > 0 else None
        return ap.mission_start(first)
    if cmd == 224:  # DO_SET_MISSION_CURRENT
        ok = ap.set_current(_int(p1, -1))
        if ok:
            v.missions.current_seq = _int(p1)
            v.send_stream(tm.MISSION_CURRENT)
        return RESULT_ACCEPTED if ok else RESULT_DENIED
    if cmd == 192:  # DO_REPOSITION
        frame, x, y, z = _cmd_position(msg, is_int)
        if p1 > 0:
            ap.set_speed(p1)
        return ap.goto_local(ap.item_local(frame, x, y, z))
    if cmd == 178:  # DO_CHANGE_SPEED
        return ap.set_speed(p2)
    if cmd == 511:  # SET_MESSAGE_INTERVAL
        ok = v.streams.set_interval(_int(p1, -1), _int(p2), v.now_us)
        return RESULT_ACCEPTED if ok else RESULT_UNSUPPORTED
    if cmd == 512:  # REQUEST_MESSAGE
        return RESULT_ACCEPTED if v.send_on_request(_int(p1, -1)) else RESULT_UNSUPPORTED
    if cmd == 520:  # REQUEST_AUTOPILOT_CAPABILITIES
        v.send_on_request(tm.AUTOPILOT_VERSION)
        return RESULT_ACCEPTED
    if cmd == 410:  # GET_HOME_POSITION
        v.send_on_request(tm.HOME_POSITION)
        return RESULT_ACCEPTED
    return RESULT_UNSUPPORTED


def _int(value: float, default: int = 0) -> int:
    """A command param as an int; NaN ("unset") and infinities give default."""
    return int(value) if math.isfinite(value) else default
