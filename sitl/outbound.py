"""The telemetry messages a sim vehicle sends, built from its current state.

One function per MAVLink message, `BUILDERS` maps message ids to them (None = nothing to
send now, e.g. GLOBAL_POSITION_INT without a GPS fix). GPS noise is drawn per message
from the vehicle's GPS stream; local position and attitude are what the vehicle believes
(sitl.sensors.Odometry), in its local frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from droneswarm.mavlink import modes
from sitl import telemetry as tm

if TYPE_CHECKING:
    from sitl.vehicle import SimVehicle

from droneswarm.mavlink.enums import (  # noqa: E402
    MAV_STATE_ACTIVE,
    MAV_STATE_STANDBY,
    MAV_TYPE_QUADROTOR,
)

_S = {  # MAV_SYS_STATUS_SENSOR bits
    "gyro": 1, "accel": 2, "mag": 4, "baro": 8, "gps": 32, "vision": 128,
    "rate": 1024, "att": 2048, "yaw": 4096, "z": 8192, "xy": 16384, "motors": 32768,
    "ahrs": 0x200000, "battery": 0x2000000, "prearm": 0x10000000,
}  # fmt: skip
CAPABILITIES = 1 | 2 | 4 | 8 | 16 | 128 | 256 | 8192 | 16384 | 32768
# MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT, PARAM_ENCODE_BYTEWISE,
# SET_POSITION_TARGET_LOCAL_NED / GLOBAL_INT, MAVLINK2, MISSION_FENCE, MISSION_RALLY


def _gps_fix(v: SimVehicle) -> tuple[float, float, float]:
    n = v.rng.gps.normal(0.0, v.spec.gps.std_m, 2)
    pos = v.position_world_m
    pos[0] += n[0]
    pos[1] += n[1]
    return v.origin.to_geodetic(pos)


def heartbeat(v: SimVehicle) -> Any:
    ap = v.autopilot
    base, custom = modes.encode_mode(modes.MAV_AUTOPILOT_PX4, ap.mode)
    base |= 16 | 8  # STABILIZE_ENABLED | GUIDED_ENABLED
    if ap.mode in ("AUTO", "RTL", "LAND", "TAKEOFF"):
        base |= 4  # AUTO_ENABLED
    if ap.armed:
        base |= modes.MAV_MODE_FLAG_SAFETY_ARMED
    return v.dialect.MAVLink_heartbeat_message(
        MAV_TYPE_QUADROTOR,
        modes.MAV_AUTOPILOT_PX4,
        base,
        custom,
        MAV_STATE_ACTIVE if ap.armed else MAV_STATE_STANDBY,
        3,
    )


def sys_status(v: SimVehicle) -> Any:
    s = _S
    present = (
        s["gyro"]
        | s["accel"]
        | s["mag"]
        | s["baro"]
        | s["rate"]
        | s["att"]
        | s["yaw"]
        | s["z"]
        | s["xy"]
        | s["motors"]
        | s["ahrs"]
        | s["battery"]
        | s["prearm"]
    )
    if v.spec.gps.enabled:
        present |= s["gps"]
    else:
        present |= s["vision"]
    health = present if v.gps_ok or not v.spec.gps.enabled else present & ~s["gps"]
    b = v.battery
    tx = v.pipes[0]
    sent = max(1, v.endpoint.stats.tx_frames if v.endpoint else 1)
    drop = min(10000, int(10000 * tx.lost / sent))
    return v.dialect.MAVLink_sys_status_message(
        present,
        present,
        health,
        200,
        int(b.voltage_v * 1000),
        int(b.current_a * 100),
        int(b.remaining_pct),
        drop,
        0,
        0,
        0,
        0,
        0,
    )


def system_time(v: SimVehicle) -> Any:
    return v.dialect.MAVLink_system_time_message(v.unix_us, v.now_us // 1000)


def gps_raw_int(v: SimVehicle) -> Any:
    if not v.spec.gps.enabled:
        return v.dialect.MAVLink_gps_raw_int_message(
            v.unix_us, 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0
        )
    if not v.gps_ok:
        return v.dialect.MAVLink_gps_raw_int_message(
            v.unix_us, 1, 0, 0, 0, 65535, 65535, 65535, 65535, 0
        )
    lat, lon, alt = _gps_fix(v)
    vel = v.mc.vel
    speed = math.hypot(vel[0], vel[1])
    cog = int(math.degrees(math.atan2(vel[1], vel[0])) % 360 * 100) if speed > 0.2 else 65535
    eph = int(max(1.0, v.spec.gps.std_m) * 100)
    return v.dialect.MAVLink_gps_raw_int_message(
        v.unix_us,
        3,
        int(lat * 1e7),
        int(lon * 1e7),
        int(alt * 1000),
        eph,
        eph,
        int(speed * 100),
        cog,
        12,
    )


def global_position_int(v: SimVehicle) -> Any:
    if not v.gps_ok:
        return None
    lat, lon, alt = _gps_fix(v)
    vel = v.mc.vel
    rel_mm = int((alt - v.home_geo.alt_m) * 1000)
    hdg = int(math.degrees(v.mc.yaw_rad) % 360 * 100)
    return v.dialect.MAVLink_global_position_int_message(
        v.now_us // 1000,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(alt * 1000),
        rel_mm,
        int(vel[0] * 100),
        int(vel[1] * 100),
        int(vel[2] * 100),
        hdg,
    )


def local_position_ned(v: SimVehicle) -> Any:
    est = v.autopilot.est_local()
    sd = v.odom.noise_std_m
    if sd > 0:
        est = est + v.rng.gps.normal(0.0, sd, 3)
    vel = v.odom.vector_to_local(np.asarray(v.mc.vel))
    return v.dialect.MAVLink_local_position_ned_message(
        v.now_us // 1000,
        float(est[0]),
        float(est[1]),
        float(est[2]),
        float(vel[0]),
        float(vel[1]),
        float(vel[2]),
    )


def attitude(v: SimVehicle) -> Any:
    return v.dialect.MAVLink_attitude_message(
        v.now_us // 1000,
        v.mc.roll_rad,
        v.mc.pitch_rad,
        _wrap(v.yaw_local_rad()),
        0.0,
        0.0,
        v.mc.yaw_rate_rad_s,
    )


def attitude_quaternion(v: SimVehicle) -> Any:
    w, x, y, z = v.q_local_body()
    return v.dialect.MAVLink_attitude_quaternion_message(
        v.now_us // 1000, w, x, y, z, 0.0, 0.0, v.mc.yaw_rate_rad_s
    )


def mission_current(v: SimVehicle) -> Any:
    ap = v.autopilot
    mode = 1 if ap.mode == "AUTO" else 0
    return v.dialect.MAVLink_mission_current_message(
        ap.current_seq, len(ap.mission), ap.mission_state, mode
    )


def vfr_hud(v: SimVehicle) -> Any:
    vel = v.mc.vel
    hdg = int(math.degrees(v.mc.yaw_rad) % 360)
    alt = v.home_geo.alt_m - v.mc.pos[2] + v.spec.start_ned_m[2]
    return v.dialect.MAVLink_vfr_hud_message(
        math.hypot(vel[0], vel[1]),
        math.hypot(vel[0], vel[1]),
        hdg,
        50 if v.autopilot.armed else 0,
        alt,
        -vel[2],
    )


def altitude(v: SimVehicle) -> Any:
    amsl = v.origin.alt_m - v.mc.pos[2]
    rel = -(v.mc.pos[2] - v.spec.start_ned_m[2])
    return v.dialect.MAVLink_altitude_message(
        v.unix_us, amsl, amsl, 0.0, rel, -v.mc.pos[2], -v.mc.pos[2]
    )


def battery_status(v: SimVehicle) -> Any:
    b = v.battery
    cells = [int(b.voltage_v / b.CELLS * 1000)] * b.CELLS + [65535] * 6
    return v.dialect.MAVLink_battery_status_message(
        0,
        1,
        1,
        32767,
        cells,
        int(b.current_a * 100),
        int(b.consumed_mah),
        -1,
        int(b.remaining_pct),
    )


def home_position(v: SimVehicle) -> Any:
    h = v.home_geo
    return v.dialect.MAVLink_home_position_message(
        int(round(h.lat_deg * 1e7)),
        int(round(h.lon_deg * 1e7)),
        int(h.alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        v.unix_us,
    )


def gps_global_origin(v: SimVehicle) -> Any:
    h = v.home_geo
    return v.dialect.MAVLink_gps_global_origin_message(
        int(round(h.lat_deg * 1e7)),
        int(round(h.lon_deg * 1e7)),
        int(h.alt_m * 1000),
        v.unix_us,
    )


def extended_sys_state(v: SimVehicle) -> Any:
    return v.dialect.MAVLink_extended_sys_state_message(0, v.autopilot.landed_state)


def autopilot_version(v: SimVehicle) -> Any:
    """AUTOPILOT_VERSION: capabilities (MISSION_INT, MAVLINK2, ...), PX4-style version 1.15."""
    uid = 0x5349_544C_0000_0000 | v.sysid  # "SITL" + sysid
    flight_sw = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 official
    return v.dialect.MAVLink_autopilot_version_message(
        CAPABILITIES, flight_sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
    )


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


BUILDERS: dict[int, Callable[[SimVehicle], Any]] = {
    tm.HEARTBEAT: heartbeat,
    tm.SYS_STATUS: sys_status,
    tm.SYSTEM_TIME: system_time,
    tm.GPS_RAW_INT: gps_raw_int,
    tm.GLOBAL_POSITION_INT: global_position_int,
    tm.LOCAL_POSITION_NED: local_position_ned,
    tm.ATTITUDE: attitude,
    tm.ATTITUDE_QUATERNION: attitude_quaternion,
    tm.MISSION_CURRENT: mission_current,
    tm.VFR_HUD: vfr_hud,
    tm.ALTITUDE: altitude,
    tm.BATTERY_STATUS: battery_status,
    tm.HOME_POSITION: home_position,
    tm.GPS_GLOBAL_ORIGIN: gps_global_origin,
    tm.EXTENDED_SYS_STATE: extended_sys_state,
}
