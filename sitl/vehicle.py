"""One simulated vehicle: physics, sensors, autopilot, and its MAVLink 2 endpoint.

Identity: sysid from the scenario, compid 1 (MAV_COMP_ID_AUTOPILOT1), MAV_TYPE_QUADROTOR,
MAV_AUTOPILOT_PX4 with PX4 custom modes (droneswarm.mavlink.modes), so MAVSDK drives it
with its PX4 logic. All frames come from droneswarm's generated dialect.

What it speaks (what MAVSDK and pymavlink need, see shared MAVLINK-NOTES):
HEARTBEAT 1 Hz; SYS_STATUS (sensor bits present/enabled/healthy, PREARM_CHECK);
GLOBAL_POSITION_INT and a 3D fix in GPS_RAW_INT only while GPS works; LOCAL_POSITION_NED
and ATTITUDE in the local odometry frame; EXTENDED_SYS_STATE; BATTERY_STATUS;
HOME_POSITION; SYSTEM_TIME (scenario epoch + sim time); MISSION_CURRENT; AUTOPILOT_VERSION
on request; TARGET_RELATIVE for every camera detection (builders: sitl.outbound; rates:
sitl.telemetry). COMMAND_LONG / COMMAND_INT are all answered with COMMAND_ACK
(sitl.commands; MAV_RESULT_UNSUPPORTED for what it does not do); the mission protocol
(sitl.mission_server); PARAM_REQUEST_LIST / READ / SET (sitl.params); TIMESYNC.
Messages whose target_system is neither 0 nor this sysid are ignored (counted): one link
may carry many vehicles and MAVSDK sends every message to every one of them.

GPS-denied vehicles still send HOME_POSITION: their home is the geodetic point of their
start as the operator entered it (as with SET_GPS_GLOBAL_ORIGIN on a real one), but the
rotation of their local frame (yaw_offset_deg) is not told to anyone.

Signing: with a key, droneswarm's LinkSigning (droneswarm.mavlink.signing) signs every
frame with a wall-clock timestamp and verifies every frame in before its stream timestamp
is recorded; a refused frame is dropped and counted (stats.rx_bad_signature, and by
reason in stats.rx_refused), so one forged frame cannot lock out the real ground station.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.signing import LinkSigning, SigningConfig
from sitl import commands, outbound
from sitl import telemetry as tm
from sitl.autopilot import (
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

COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
TRAJECTORY_PERIOD_US = 100_000


@dataclass
class VehicleStats:
    rx_messages: int = 0
    rx_ignored_target: int = 0  # addressed to another sysid
    rx_bad_data: int = 0  # CRC errors, garbage, unknown ids
    rx_bad_signature: int = 0  # refused by signing (any reason) while signing is required
    rx_refused: dict[str, int] = field(default_factory=dict)  # signing refusals by reason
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
        self.dialect = dialect
        self.origin: GeoOrigin = scenario.origin.geo()
        self.epoch_us = scenario.epoch_unix_us
        rng = _Rng(seed, spec.sysid)
        self.rng = rng
        self.stats = VehicleStats()
        self.now_us = 0
        self.gps_ok = spec.gps.enabled
        lat, lon, alt = self.origin.to_geodetic(np.array(spec.start_ned_m))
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
        self._signer: LinkSigning | None = None
        if signing_key is not None:
            self._setup_signing(signing_key)
        self.missions = MissionServer(dialect, self.send, self._on_mission_change)
        tx, rx = make_pipes(spec.link, rng.link_tx, rng.link_rx)
        self.pipes: tuple[FaultyPipe, FaultyPipe] = (tx, rx)
        self.endpoint: VehicleEndpoint | None = None
        self.traj_times_us: list[int] = []
        self.traj_positions_m: list[tuple[float, float, float]] = []
        self.detections: list[Detection] = []  # the last camera frame's, for tests
        self.reached_log: list[int] = []  # every MISSION_ITEM_REACHED seq sent, for tests
        self._record_trajectory()

    # --- signing ------------------------------------------------------------------------

    def _setup_signing(self, key: bytes) -> None:
        """droneswarm's signing: wall-clock stamps out, verify-first in (the parser has no
        key, so pymavlink's record-then-verify check never runs)."""
        if len(key) != 32:
            raise ValueError(f"signing_key: expected 32 bytes, got {len(key)}")
        self._signer = LinkSigning(SigningConfig(key))
        self._signer.attach(self.mav)

    # --- link ---------------------------------------------------------------------------

    def make_endpoint(self) -> VehicleEndpoint:
        tx, rx = self.pipes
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
        if self._signer is not None:
            self._signer.stamp(self.mav)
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
            p.expected_length = self.dialect.HEADER_LEN_V1 + 2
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
            if self._signer is not None:
                why = self._signer.check(msg.get_msgbuf())
                if why is not None:
                    st = self.stats
                    st.rx_bad_signature += 1
                    st.rx_refused[why] = st.rx_refused.get(why, 0) + 1
                    continue
            self.stats.rx_messages += 1
            try:
                self._handle(msg)
            except (ValueError, TypeError, OverflowError, KeyError, IndexError):
                self.stats.rx_bad_data += 1  # a well-formed frame with absurd fields

    # --- time ---------------------------------------------------------------------------

    @property
    def unix_us(self) -> int:
        return self.epoch_us + self.now_us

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
                    self.send_stream(mid)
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

    def q_local_body(self) -> tuple[float, float, float, float]:
        """(w,x,y,z) body FRD -> the vehicle's local NED frame (what it believes)."""
        return euler_to_quat_wxyz(self.mc.roll_rad, self.mc.pitch_rad, self.yaw_local_rad())

    # --- camera -------------------------------------------------------------------------

    def _camera_frame(self, now_us: int) -> None:
        dets = self.camera.observe(self.position_world_m, self.r_world_body(), now_us)
        self.detections = dets
        if not dets:
            return
        q = self.q_local_body()
        m = self.dialect
        for d in dets:
            tag = d.kind == KIND_TAG
            self.send(
                m.MAVLink_target_relative_message(
                    self.epoch_us + d.time_us,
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
        self.send(self.dialect.MAVLink_mission_item_reached_message(seq))

    def _on_current_changed(self, seq: int) -> None:
        self.missions.current_seq = seq
        self.send_stream(tm.MISSION_CURRENT)

    def _on_mission_change(self, mission_type: int) -> None:
        if mission_type == 0:
            self.autopilot.mission_changed(self.missions.missions[0])
            self.missions.current_seq = self.autopilot.current_seq
            self.send_stream(tm.MISSION_CURRENT)

    def _statustext(self, severity: int, text: str) -> None:
        self.send(self.dialect.MAVLink_statustext_message(severity, text[:50].encode()))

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
            commands.handle_command(self, msg, t == "COMMAND_INT")
        elif self.missions.handle(msg):
            pass
        elif t == "MISSION_SET_CURRENT":
            if self.autopilot.set_current(msg.seq):
                self.missions.current_seq = msg.seq
            self.send_stream(tm.MISSION_CURRENT)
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
                self.send(self.dialect.MAVLink_timesync_message(self.now_us * 1000, msg.ts1))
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
            self.dialect.MAVLink_param_value_message(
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

    def send_on_request(self, msg_id: int) -> bool:
        """REQUEST_MESSAGE: send msg_id once; False if this vehicle cannot."""
        if msg_id == tm.AUTOPILOT_VERSION:
            self.send(outbound.autopilot_version(self))
            return True
        if self.streams.known(msg_id):
            self.send_stream(msg_id)
            return True
        return False

    # --- outbound telemetry -------------------------------------------------------------

    def send_stream(self, mid: int) -> None:
        """Build and send one telemetry message now (if there is something to say)."""
        builder = outbound.BUILDERS.get(mid)
        if builder is not None:
            msg = builder(self)
            if msg is not None:
                self.send(msg)


__all__ = ["SimVehicle", "VehicleStats"]
