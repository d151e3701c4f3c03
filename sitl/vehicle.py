"""One simulated vehicle: physics, sensors, autopilot, and its MAVLink 2 endpoint.

Identity: sysid from the scenario, compid 1 (MAV_COMP_ID_AUTOPILOT1), MAV_TYPE_QUADROTOR,
MAV_AUTOPILOT_PX4 with PX4 custom modes (droneswarm.mavlink.modes), so MAVSDK drives it
with its PX4 logic. All frames come from droneswarm's generated dialect.

What it speaks (what MAVSDK and pymavlink need, see shared MAVLINK-NOTES):
HEARTBEAT 1 Hz; SYS_STATUS (sensor bits present/enabled/healthy, PREARM_CHECK);
GLOBAL_POSITION_INT and a 3D fix in GPS_RAW_INT only while GPS works; LOCAL_POSITION_NED
and ATTITUDE in the local odometry frame; EXTENDED_SYS_STATE; BATTERY_STATUS;
HOME_POSITION; SYSTEM_TIME (scenario epoch + sim time); MISSION_CURRENT; AUTOPILOT_VERSION
on request; TARGET_RELATIVE for every camera detection. COMMAND_LONG / COMMAND_INT are
all answered with COMMAND_ACK (MAV_RESULT_UNSUPPORTED for what it does not do); the
mission protocol (sitl.mission_server); PARAM_REQUEST_LIST / READ / SET; TIMESYNC.
Messages whose target_system is neither 0 nor this sysid are ignored (counted): one link
may carry many vehicles and MAVSDK sends every message to every one of them.

GPS-denied vehicles still send HOME_POSITION: their home is the geodetic point of their
start as the operator entered it (as with SET_GPS_GLOBAL_ORIGIN on a real one), but the
rotation of their local frame (yaw_offset_deg) is not told to anyone.

Signing: with a key, every frame is signed and an unsigned or wrongly signed frame in is
dropped and counted (stats.rx_bad_signature).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink import modes
from sitl import telemetry as tm
from sitl.autopilot import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    Autopilot,
    AutopilotEvents,
)
from sitl.camera import KIND_TAG, CameraMode, Detection, DownwardCamera
from sitl.dynamics import Multicopter
from sitl.geometry import euler_to_matrix, euler_to_quat_wxyz
from sitl.link import FaultyPipe, VehicleEndpoint, make_pipes
from sitl.mission_server import MissionServer
from sitl.params import ParamTable, decode_value, encode_value
from sitl.scenario import Scenario
from sitl.scenario import Vehicle as VehicleSpec
from sitl.sensors import BatteryModel, Odometry
from sitl.world import World

COMPID = 1
MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
RESULT_UNSUPPORTED = 3
TRAJECTORY_PERIOD_US = 100_000
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01, MAVLink signing timestamps count from it

_S = {  # MAV_SYS_STATUS_SENSOR bits
    "gyro": 1,
    "accel": 2,
    "mag": 4,
    "baro": 8,
    "gps": 32,
    "vision": 128,
    "rate": 1024,
    "att": 2048,
    "yaw": 4096,
    "z": 8192,
    "xy": 16384,
    "motors": 32768,
    "ahrs": 0x200000,
    "battery": 0x2000000,
    "prearm": 0x10000000,
}
CAPABILITIES = 1 | 2 | 4 | 8 | 16 | 128 | 256 | 8192 | 16384 | 32768
# MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT, PARAM_ENCODE_BYTEWISE,
# SET_POSITION_TARGET_LOCAL_NED / GLOBAL_INT, MAVLINK2, MISSION_FENCE, MISSION_RALLY


@dataclass
class VehicleStats:
    rx_messages: int = 0
    rx_ignored_target: int = 0  # addressed to another sysid
    rx_bad_data: int = 0  # CRC errors, garbage, unknown ids
    rx_bad_signature: int = 0  # unsigned or wrongly signed while signing is required
    commands: int = 0
    commands_unsupported: int = 0
    detections_sent: int = 0


class _Rng:
    """Independent seeded streams, so one consumer never shifts another's numbers."""

    def __init__(self, seed: int, sysid: int) -> None:
        ss = np.random.SeedSequence([seed, sysid])
        odo, gps, cam, tx, rx = ss.spawn(5)
        self.odometry = np.random.default_rng(odo)
        self.gps = np.random.default_rng(gps)
        self.camera = np.random.default_rng(cam)
        self.link_tx = np.random.default_rng(tx)
        self.link_rx = np.random.default_rng(rx)


class SimVehicle:
    """A simulated PX4-like multicopter. Stepped by the fleet; fed bytes by its endpoint."""

    def __init__(
        self,
        spec: VehicleSpec,
        scenario: Scenario,
        world: World,
        dialect: Any,
        *,
        seed: int = 0,
        signing_key: bytes | None = None,
        camera_mode: CameraMode = "geometric",
    ) -> None:
        self.spec = spec
        self.sysid = spec.sysid
        self._scenario = scenario
        self._m = dialect
        self._origin: GeoOrigin = scenario.origin.geo()
        self._epoch_us = scenario.epoch_unix_us
        rng = _Rng(seed, spec.sysid)
        self._rng = rng
        self.stats = VehicleStats()
        self.now_us = 0
        self.gps_ok = spec.gps.enabled
        lat, lon, alt = self._origin.to_geodetic(np.array(spec.start_ned_m))
        self.home_geo = GeoOrigin(lat, lon, alt)
        self.mc = Multicopter(
            spec.limits, spec.start_ned_m[0], spec.start_ned_m[1], math.radians(spec.start_yaw_deg)
        )
        self.mc.pos[2] = spec.start_ned_m[2]
        self.odom = Odometry(spec, rng.odometry)
        self.params = ParamTable(
            spec.sysid, spec.limits.cruise_speed_mps, spec.limits.max_speed_mps
        )
        self.battery = BatteryModel(
            spec.battery.capacity_mah,
            spec.battery.drain_pct_per_min,
            spec.battery.idle_drain_pct_per_min,
            spec.battery.start_pct,
        )
        self.autopilot = Autopilot(
            self.mc,
            self.odom,
            self.params,
            self.home_geo,
            spec.gps.enabled,
            AutopilotEvents(self._on_item_reached, self._on_current_changed, self._statustext),
        )
        self.camera = DownwardCamera(
            spec.camera, world, scenario.tag_size_m, rng.camera, camera_mode
        )
        self._next_frame_us = (spec.sysid * 37_000) % self.camera.period_us
        self.streams = tm.StreamSchedule(scenario.telemetry_rate_hz, spec.sysid)
        self.mav = dialect.MAVLink(None, srcSystem=spec.sysid, srcComponent=COMPID)
        self._parser = dialect.MAVLink(None)
        self._parser.robust_parsing = True
        self.signing = signing_key is not None
        if signing_key is not None:
            self._setup_signing(signing_key)
        self.missions = MissionServer(dialect, self.send, self._on_mission_change)
        tx, rx = make_pipes(spec.link, rng.link_tx, rng.link_rx)
        self._pipes: tuple[FaultyPipe, FaultyPipe] = (tx, rx)
        self.endpoint: VehicleEndpoint | None = None
        self.traj_times_us: list[int] = []
        self.traj_positions_m: list[tuple[float, float, float]] = []
        self.detections: list[Detection] = []  # the last camera frame's, for tests
        self.reached_log: list[int] = []  # every MISSION_ITEM_REACHED seq sent, for tests
        self._record_trajectory()

    # --- signing ------------------------------------------------------------------------

    def _setup_signing(self, key: bytes) -> None:
        if len(key) != 32:
            raise ValueError(f"signing_key: expected 32 bytes, got {len(key)}")
        stamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)
        for mav in (self.mav, self._parser):
            mav.signing.secret_key = key
            mav.signing.timestamp = stamp
            mav.signing.link_id = 0
            mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
        self.mav.signing.sign_outgoing = True

    # --- link ---------------------------------------------------------------------------

    def make_endpoint(self) -> VehicleEndpoint:
        tx, rx = self._pipes
        self.endpoint = VehicleEndpoint(self.on_bytes, tx, rx, lambda: self.now_us)
        return self.endpoint

    @property
    def link_dead(self) -> bool:
        return self.endpoint is not None and self.endpoint.dead

    def kill_link(self) -> None:
        """Test hook: stop answering and sending, as a vehicle out of radio range."""
        if self.endpoint is not None:
            self.endpoint.dead = True

    def revive_link(self) -> None:
        if self.endpoint is not None:
            self.endpoint.dead = False

    def send(self, msg: Any) -> None:
        if self.endpoint is None or self.endpoint.dead:
            return
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256  # pack() leaves that to MAVLink.send()
        self.endpoint.send(frame)

    def on_bytes(self, data: bytes) -> None:
        """One UDP datagram in: parse it whole (a frame never spans datagrams)."""
        p = self._parser
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises bare errors on some garbage even when robust
            msgs = []
            self.stats.rx_bad_data += 1
        if p.buf_len() > 0:  # a truncated frame: drop it, the next datagram starts afresh
            self.stats.rx_bad_data += 1
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = self._m.HEADER_LEN_V1 + 2
            p.have_prefix_error = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    self.stats.rx_bad_signature += 1
                else:
                    self.stats.rx_bad_data += 1
                continue
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                self.stats.rx_bad_data += 1
                continue
            self.stats.rx_messages += 1
            try:
                self._handle(msg)
            except (ValueError, TypeError, OverflowError, KeyError, IndexError):
                self.stats.rx_bad_data += 1  # a well-formed frame with absurd fields

    # --- time ---------------------------------------------------------------------------

    @property
    def unix_us(self) -> int:
        return self._epoch_us + self.now_us

    def step(self, dt_s: float, now_us: int) -> None:
        """Advance physics, sensors and autopilot to now_us; send what is due."""
        self.now_us = now_us
        gps_loss = self.spec.gps.loss_at_s
        if self.gps_ok and gps_loss is not None and now_us >= gps_loss * 1e6:
            self.gps_ok = False
            self.odom.aided = False
            self._statustext(3, "GPS lost: dead reckoning")
        ap = self.autopilot
        self.battery.step(dt_s, ap.armed and ap.in_air)
        if ap.armed and ap.in_air and self.battery.remaining_pct < self.spec.battery.land_pct:
            if ap.mode != "LAND":
                ap.land()
                self._statustext(2, "Battery critical: landing")
        self.odom.step(dt_s, self.mc.vel)
        ap.step(dt_s, now_us)
        if now_us >= self._next_frame_us:
            self._next_frame_us += self.camera.period_us
            if ap.in_air:
                self._camera_frame(now_us)
        if now_us - self.traj_times_us[-1] >= TRAJECTORY_PERIOD_US:
            self._record_trajectory()
        if self.endpoint is not None:
            if not self.endpoint.dead:
                for mid in self.streams.due(now_us):
                    self._send_stream(mid)
            self.endpoint.flush(now_us)  # frames in flight when the link died are lost

    def _record_trajectory(self) -> None:
        self.traj_times_us.append(self.now_us)
        self.traj_positions_m.append((self.mc.pos[0], self.mc.pos[1], self.mc.pos[2]))

    # --- derived state ------------------------------------------------------------------

    @property
    def position_world_m(self) -> np.ndarray:
        return np.array(self.mc.pos)

    def r_world_body(self) -> np.ndarray:
        return euler_to_matrix(self.mc.roll_rad, self.mc.pitch_rad, self.mc.yaw_rad)

    def yaw_local_rad(self) -> float:
        return self.odom.yaw_local_rad(self.mc.yaw_rad)

    def q_local_body(self) -> list[float]:
        """(w,x,y,z) body FRD -> the vehicle's local NED frame (what it believes)."""
        return euler_to_quat_wxyz(self.mc.roll_rad, self.mc.pitch_rad, self.yaw_local_rad())

    # --- camera -------------------------------------------------------------------------

    def _camera_frame(self, now_us: int) -> None:
        dets = self.camera.observe(self.position_world_m, self.r_world_body(), now_us)
        self.detections = dets
        if not dets:
            return
        q = self.q_local_body()
        m = self._m
        for d in dets:
            tag = d.kind == KIND_TAG
            self.send(
                m.MAVLink_target_relative_message(
                    self._epoch_us + d.time_us,
                    d.object_id & 0xFF,
                    m.TARGET_OBS_FRAME_BODY_FRD,
                    float(d.position_body_m[0]),
                    float(d.position_body_m[1]),
                    float(d.position_body_m[2]),
                    [float(v) for v in d.pos_std_m],
                    0.0,
                    [1.0, 0.0, 0.0, 0.0],
                    q,
                    m.LANDING_TARGET_TYPE_VISION_FIDUCIAL
                    if tag
                    else m.LANDING_TARGET_TYPE_VISION_OTHER,
                )
            )
            self.stats.detections_sent += 1

    # --- autopilot events ---------------------------------------------------------------

    def _on_item_reached(self, seq: int) -> None:
        self.reached_log.append(seq)
        self.send(self._m.MAVLink_mission_item_reached_message(seq))

    def _on_current_changed(self, seq: int) -> None:
        self.missions.current_seq = seq
        self._send_stream(tm.MISSION_CURRENT)

    def _on_mission_change(self, mission_type: int) -> None:
        if mission_type == 0:
            self.autopilot.mission_changed(self.missions.missions[0])
            self.missions.current_seq = self.autopilot.current_seq
            self._send_stream(tm.MISSION_CURRENT)

    def _statustext(self, severity: int, text: str) -> None:
        self.send(self._m.MAVLink_statustext_message(severity, text[:50].encode()))

    # --- inbound ------------------------------------------------------------------------

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, COMPID):
            self.stats.rx_ignored_target += 1
            return False
        return True

    def _handle(self, msg: Any) -> None:
        t = msg.get_type()
        if t in ("HEARTBEAT", "STATUSTEXT", "RADIO_STATUS"):
            return
        if not self._for_me(msg):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, t == "COMMAND_INT")
        elif self.missions.handle(msg):
            pass
        elif t == "MISSION_SET_CURRENT":
            if self.autopilot.set_current(msg.seq):
                self.missions.current_seq = msg.seq
            self._send_stream(tm.MISSION_CURRENT)
        elif t == "PARAM_REQUEST_LIST":
            for i in range(len(self.params)):
                self._send_param(i)
        elif t == "PARAM_REQUEST_READ":
            self._on_param_read(msg)
        elif t == "PARAM_SET":
            self._on_param_set(msg)
        elif t == "REQUEST_DATA_STREAM":
            self.streams.set_stream(
                msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop), self.now_us
            )
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self.send(self._m.MAVLink_timesync_message(self.now_us * 1000, msg.ts1))
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.coordinate_frame == 1 and not msg.type_mask & 0b111:
                self.autopilot.goto_local(np.array([msg.x, msg.y, msg.z]))
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            if not msg.type_mask & 0b111:
                self.autopilot.goto_local(
                    self.autopilot.item_local(
                        msg.coordinate_frame, msg.lat_int, msg.lon_int, msg.alt
                    )
                )

    def _name(self, raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _send_param(self, index: int) -> None:
        p = self.params.at(index)
        self.send(
            self._m.MAVLink_param_value_message(
                p.name.encode(), encode_value(p), p.type, len(self.params), index
            )
        )

    def _on_param_read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self.params):
                self._send_param(msg.param_index)
            return
        i = self.params.index(self._name(msg.param_id))
        if i is not None:
            self._send_param(i)

    def _on_param_set(self, msg: Any) -> None:
        name = self._name(msg.param_id)
        i = self.params.index(name)
        if i is None:
            self._statustext(4, f"unknown parameter {name}")
            return
        if name == "MAV_SYS_ID":  # read-only here: the scenario owns identity
            self._send_param(i)
            return
        p = self.params.at(i)
        value = decode_value(msg.param_value, p.type)
        if math.isfinite(value):
            self.params.set(name, value)
        self._send_param(i)

    # --- commands -----------------------------------------------------------------------

    def _on_command(self, msg: Any, is_int: bool) -> None:
        self.stats.commands += 1
        cmd = msg.command
        try:
            result = self._command(msg, cmd, is_int)
        except (ValueError, OverflowError):
            result = self._m.MAV_RESULT_DENIED
        if result == RESULT_UNSUPPORTED:
            self.stats.commands_unsupported += 1
        self.send(
            self._m.MAVLink_command_ack_message(
                cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _cmd_position(self, msg: Any, is_int: bool) -> tuple[int, int, int, float]:
        """(frame, x degE7, y degE7, z) of a positional command's params 5..7."""
        if is_int:
            return msg.frame, msg.x, msg.y, msg.z
        lat, lon = msg.param5, msg.param6
        x = int(round(lat * 1e7)) if math.isfinite(lat) else 0
        y = int(round(lon * 1e7)) if math.isfinite(lon) else 0
        return 0, x, y, msg.param7  # COMMAND_LONG: global, altitude AMSL

    def _command(self, msg: Any, cmd: int, is_int: bool) -> int:
        ap = self.autopilot
        p1, p2 = msg.param1, msg.param2
        if cmd == 400:  # COMPONENT_ARM_DISARM
            force = _int(p2) == 21196
            return ap.arm(force) if p1 >= 0.5 else ap.disarm(force)
        if cmd == 22:  # NAV_TAKEOFF
            frame, _x, _y, z = self._cmd_position(msg, is_int)
            alt_rel: float | None = None
            if math.isfinite(z) and z != 0.0:
                alt_rel = z - self.home_geo.alt_m if frame in (0, 5) else z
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
                self.missions.current_seq = _int(p1)
                self._send_stream(tm.MISSION_CURRENT)
            return RESULT_ACCEPTED if ok else RESULT_DENIED
        if cmd == 192:  # DO_REPOSITION
            frame, x, y, z = self._cmd_position(msg, is_int)
            if p1 > 0:
                ap.set_speed(p1)
            return ap.goto_local(ap.item_local(frame, x, y, z))
        if cmd == 178:  # DO_CHANGE_SPEED
            return ap.set_speed(p2)
        if cmd == 511:  # SET_MESSAGE_INTERVAL
            ok = self.streams.set_interval(_int(p1, -1), _int(p2), self.now_us)
            return RESULT_ACCEPTED if ok else RESULT_UNSUPPORTED
        if cmd == 512:  # REQUEST_MESSAGE
            return RESULT_ACCEPTED if self._send_on_request(_int(p1, -1)) else RESULT_UNSUPPORTED
        if cmd == 520:  # REQUEST_AUTOPILOT_CAPABILITIES
            self._send_on_request(tm.AUTOPILOT_VERSION)
            return RESULT_ACCEPTED
        if cmd == 410:  # GET_HOME_POSITION
            self._send_on_request(tm.HOME_POSITION)
            return RESULT_ACCEPTED
        return RESULT_UNSUPPORTED

    def _send_on_request(self, msg_id: int) -> bool:
        if msg_id == tm.AUTOPILOT_VERSION:
            self._send_autopilot_version()
            return True
        if self.streams.known(msg_id):
            self._send_stream(msg_id)
            return True
        return False

    # --- outbound telemetry -------------------------------------------------------------

    def _send_autopilot_version(self) -> None:
        uid = 0x5349_544C_0000_0000 | self.sysid  # "SITL" + sysid
        self.send(
            self._m.MAVLink_autopilot_version_message(
                CAPABILITIES,
                (1 << 24) | (15 << 16) | (0 << 8) | 255,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                uid,
            )
        )

    def _send_stream(self, mid: int) -> None:
        builder = _BUILDERS.get(mid)
        if builder is not None:
            msg = builder(self)
            if msg is not None:
                self.send(msg)

    def _gps_fix(self) -> tuple[float, float, float]:
        n = self._rng.gps.normal(0.0, self.spec.gps.std_m, 2)
        pos = self.position_world_m
        pos[0] += n[0]
        pos[1] += n[1]
        return self._origin.to_geodetic(pos)

    def msg_heartbeat(self) -> Any:
        ap = self.autopilot
        base, custom = modes.encode_mode(modes.MAV_AUTOPILOT_PX4, ap.mode)
        base |= 16 | 8  # STABILIZE_ENABLED | GUIDED_ENABLED
        if ap.mode in ("AUTO", "RTL", "LAND", "TAKEOFF"):
            base |= 4  # AUTO_ENABLED
        if ap.armed:
            base |= modes.MAV_MODE_FLAG_SAFETY_ARMED
        return self._m.MAVLink_heartbeat_message(
            MAV_TYPE_QUADROTOR,
            modes.MAV_AUTOPILOT_PX4,
            base,
            custom,
            MAV_STATE_ACTIVE if ap.armed else MAV_STATE_STANDBY,
            3,
        )

    def msg_sys_status(self) -> Any:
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
        if self.spec.gps.enabled:
            present |= s["gps"]
        else:
            present |= s["vision"]
        health = present if self.gps_ok or not self.spec.gps.enabled else present & ~s["gps"]
        b = self.battery
        tx = self._pipes[0]
        sent = max(1, self.endpoint.stats.tx_frames if self.endpoint else 1)
        drop = min(10000, int(10000 * tx.lost / sent))
        return self._m.MAVLink_sys_status_message(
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

    def msg_system_time(self) -> Any:
        return self._m.MAVLink_system_time_message(self.unix_us, self.now_us // 1000)

    def msg_gps_raw_int(self) -> Any:
        if not self.spec.gps.enabled:
            return self._m.MAVLink_gps_raw_int_message(
                self.unix_us, 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0
            )
        if not self.gps_ok:
            return self._m.MAVLink_gps_raw_int_message(
                self.unix_us, 1, 0, 0, 0, 65535, 65535, 65535, 65535, 0
            )
        lat, lon, alt = self._gps_fix()
        v = self.mc.vel
        speed = math.hypot(v[0], v[1])
        cog = int(math.degrees(math.atan2(v[1], v[0])) % 360 * 100) if speed > 0.2 else 65535
        eph = int(max(1.0, self.spec.gps.std_m) * 100)
        return self._m.MAVLink_gps_raw_int_message(
            self.unix_us,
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

    def msg_global_position_int(self) -> Any:
        if not self.gps_ok:
            return None
        lat, lon, alt = self._gps_fix()
        v = self.mc.vel
        rel_mm = int((alt - self.home_geo.alt_m) * 1000)
        hdg = int(math.degrees(self.mc.yaw_rad) % 360 * 100)
        return self._m.MAVLink_global_position_int_message(
            self.now_us // 1000,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(alt * 1000),
            rel_mm,
            int(v[0] * 100),
            int(v[1] * 100),
            int(v[2] * 100),
            hdg,
        )

    def msg_local_position_ned(self) -> Any:
        est = self.autopilot.est_local()
        sd = self.odom.noise_std_m
        if sd > 0:
            est = est + self._rng.gps.normal(0.0, sd, 3)
        v = self.odom.vector_to_local(np.asarray(self.mc.vel))
        return self._m.MAVLink_local_position_ned_message(
            self.now_us // 1000,
            float(est[0]),
            float(est[1]),
            float(est[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def msg_attitude(self) -> Any:
        return self._m.MAVLink_attitude_message(
            self.now_us // 1000,
            self.mc.roll_rad,
            self.mc.pitch_rad,
            _wrap(self.yaw_local_rad()),
            0.0,
            0.0,
            self.mc.yaw_rate_rad_s,
        )

    def msg_attitude_quaternion(self) -> Any:
        w, x, y, z = self.q_local_body()
        return self._m.MAVLink_attitude_quaternion_message(
            self.now_us // 1000, w, x, y, z, 0.0, 0.0, self.mc.yaw_rate_rad_s
        )

    def msg_mission_current(self) -> Any:
        ap = self.autopilot
        mode = 1 if ap.mode == "AUTO" else 0
        return self._m.MAVLink_mission_current_message(
            ap.current_seq, len(ap.mission), ap.mission_state, mode
        )

    def msg_vfr_hud(self) -> Any:
        v = self.mc.vel
        hdg = int(math.degrees(self.mc.yaw_rad) % 360)
        alt = self.home_geo.alt_m - self.mc.pos[2] + self.spec.start_ned_m[2]
        return self._m.MAVLink_vfr_hud_message(
            math.hypot(v[0], v[1]),
            math.hypot(v[0], v[1]),
            hdg,
            50 if self.autopilot.armed else 0,
            alt,
            -v[2],
        )

    def msg_altitude(self) -> Any:
        amsl = self._origin.alt_m - self.mc.pos[2]
        rel = -(self.mc.pos[2] - self.spec.start_ned_m[2])
        return self._m.MAVLink_altitude_message(
            self.unix_us, amsl, amsl, 0.0, rel, -self.mc.pos[2], -self.mc.pos[2]
        )

    def msg_battery_status(self) -> Any:
        b = self.battery
        cells = [int(b.voltage_v / b.CELLS * 1000)] * b.CELLS + [65535] * 6
        return self._m.MAVLink_battery_status_message(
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

    def msg_home_position(self) -> Any:
        h = self.home_geo
        return self._m.MAVLink_home_position_message(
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
            self.unix_us,
        )

    def msg_gps_global_origin(self) -> Any:
        h = self.home_geo
        return self._m.MAVLink_gps_global_origin_message(
            int(round(h.lat_deg * 1e7)),
            int(round(h.lon_deg * 1e7)),
            int(h.alt_m * 1000),
            self.unix_us,
        )

    def msg_extended_sys_state(self) -> Any:
        return self._m.MAVLink_extended_sys_state_message(0, self.autopilot.landed_state)


def _int(value: float, default: int = 0) -> int:
    """A command param as an int; NaN ("unset") and infinities give default."""
    return int(value) if math.isfinite(value) else default


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


_BUILDERS = {
    tm.HEARTBEAT: SimVehicle.msg_heartbeat,
    tm.SYS_STATUS: SimVehicle.msg_sys_status,
    tm.SYSTEM_TIME: SimVehicle.msg_system_time,
    tm.GPS_RAW_INT: SimVehicle.msg_gps_raw_int,
    tm.GLOBAL_POSITION_INT: SimVehicle.msg_global_position_int,
    tm.LOCAL_POSITION_NED: SimVehicle.msg_local_position_ned,
    tm.ATTITUDE: SimVehicle.msg_attitude,
    tm.ATTITUDE_QUATERNION: SimVehicle.msg_attitude_quaternion,
    tm.MISSION_CURRENT: SimVehicle.msg_mission_current,
    tm.VFR_HUD: SimVehicle.msg_vfr_hud,
    tm.ALTITUDE: SimVehicle.msg_altitude,
    tm.BATTERY_STATUS: SimVehicle.msg_battery_status,
    tm.HOME_POSITION: SimVehicle.msg_home_position,
    tm.GPS_GLOBAL_ORIGIN: SimVehicle.msg_gps_global_origin,
    tm.EXTENDED_SYS_STATE: SimVehicle.msg_extended_sys_state,
}

__all__ = ["SimVehicle", "VehicleStats"]
