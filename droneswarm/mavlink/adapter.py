"""DroneAdapter: one vehicle on a MavlinkLink, as typed events, a state snapshot and actions.

    async with open_link("udpout://127.0.0.1:14541") as link:
        async with DroneAdapter(link, sysid=1) as drone:
            await drone.arm()
            async for ev in drone.events(PoseEvent):
                ...

On enter it waits (config.connect_timeout_s; live links only) for the vehicle's HEARTBEAT,
then asks for
the telemetry streams it needs in the background (streams.py). Messages reach it through
the link's synchronous listener (no queue, no task switch per message); it turns them into
the events of events.py and hands each to every subscriber's bounded queue
(`events(*types)`, `observations()`), where overflow drops the oldest and is counted in
`state.events_dropped`. `state` is a frozen snapshot of the latest values.

Link health (health.py) follows `link.now_us()`: LinkEvent(up=False) after
config.heartbeat_timeout_s without HEARTBEAT, LinkEvent(up=True) when it returns.
Commands (commands.py) and the mission protocol (mission_protocol.py) use `expect()`,
a temporary per-message-id inbox on this vehicle's traffic.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import types
import weakref
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from droneswarm.mavlink import modes, streams
from droneswarm.mavlink.commands import CommandAck, CommandClient
from droneswarm.mavlink.errors import CommandError, MavlinkError
from droneswarm.mavlink.events import (
    AttitudeEvent,
    BatteryEvent,
    DetectionEvent,
    Event,
    GlobalPositionEvent,
    GpsEvent,
    LinkEvent,
    MissionProgressEvent,
    ModeEvent,
    Observation,
    ObservationKind,
    PoseEvent,
    StatusTextEvent,
)
from droneswarm.mavlink.health import LinkHealth
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.mission_protocol import MissionClient, MissionConfig, UploadResult
from droneswarm.mavlink.observe import ObservationBuilder, ObservationConfig
from droneswarm.mavlink.subscription import Subscription
from droneswarm.mavlink.transport import MavlinkLink, Received

log = logging.getLogger(__name__)

LANDING_TARGET_TYPE_VISION_FIDUCIAL = 2
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_FRD = 12
_UNIX_US_MIN = 10**15  # a timestamp above this is UNIX time (after 2001), below boot time
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, slots=True)
class AdapterConfig:
    connect_timeout_s: float = 5.0  # wait for the first HEARTBEAT on enter
    # None: wait on live links only; replay links (feed://, tlog://) start at once and the
    # first HEARTBEAT is processed when it arrives in recorded order
    wait_for_heartbeat: bool | None = None
    heartbeat_timeout_s: float = 3.0  # link-time without HEARTBEAT -> link down
    health_check_period_s: float = 0.2  # wall-clock polling on live links
    request_streams: bool = True
    stream_rates_hz: dict[str, float] = field(
        default_factory=lambda: dict(streams.DEFAULT_RATES_HZ)
    )
    stream_request_timeout_s: float = 0.5
    stream_request_retries: int = 4
    home_timeout_s: float = 3.0  # PX4 takeoff waits this long for HOME_POSITION
    queue_size: int = 1000  # per events() subscriber
    target_component: int = 1
    observation: ObservationConfig = ObservationConfig()
    mission: MissionConfig = MissionConfig()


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


class _Mutable:
    """The adapter's working state (a plain object; `AdapterState` is its frozen copy)."""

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


class _EventSub:
    __slots__ = ("sub", "types", "__weakref__")

    def __init__(self, sub: Subscription[Any], types_: tuple[type, ...] | None) -> None:
        self.sub = sub
        self.types = types_


class DroneAdapter:
    """One vehicle (sysid) on a link. An async context manager; see the module docstring."""

    def __init__(
        self, link: MavlinkLink, sysid: int, *, config: AdapterConfig | None = None
    ) -> None:
        if not 1 <= sysid <= 255:
            raise MavlinkError(f"sysid must be in 1..255, got {sysid}")
        self.link = link
        self.sysid = sysid
        self.config = config or AdapterConfig()
        self.target_component = self.config.target_component
        self.gcs_system = link.source_system
        self.dialect: types.ModuleType = link.dialect
        self._s = _Mutable(sysid)
        self._subs: list[_EventSub] = []
        self._inboxes: dict[int, list[Subscription[Received]]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._unlisten: list[Callable[[], None]] = []
        self._health = LinkHealth(round(self.config.heartbeat_timeout_s * 1e6), self._on_health)
        self._obs = ObservationBuilder(sysid, self.config.observation, self._emit)
        self._commands = CommandClient(self)
        self._missions = MissionClient(self, self.config.mission)
        self.streams_ready = asyncio.Event()
        self._handlers: dict[int, Callable[[Any, int], None]] = {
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
        self._entered = False

    # ---- lifecycle ----------------------------------------------------------------------
    async def __aenter__(self) -> DroneAdapter:
        link = self.link
        self._unlisten.append(link.listen(self.sysid, self._on_message))
        self._unlisten.append(link.on_tick(self._health.tick))
        try:
            hb = link.last_heartbeat(self.sysid)
            wait = self.config.wait_for_heartbeat
            if wait is None:
                wait = link.url.is_live
            if hb is None and wait:
                await link.wait_heartbeat(self.sysid, timeout_s=self.config.connect_timeout_s)
                hb = link.last_heartbeat(self.sysid)
            if hb is not None and self._s.heartbeats == 0:
                self._on_heartbeat(hb, link.now_us())
        except BaseException:  # timeout or cancellation: leave nothing attached
            self._detach()
            raise
        self._entered = True
        if link.url.is_live:
            self._spawn(self._health_loop(), "health")
        if self.config.request_streams and link.url.is_live:  # a replay cannot answer
            self._spawn(self._request_streams(), "stream requests")
        else:
            self.streams_ready.set()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        self._detach()
        for es in list(self._subs):
            es.sub.close()
        self._subs.clear()

    def _detach(self) -> None:
        for f in self._unlisten:
            f()
        self._unlisten.clear()

    def _spawn(self, coro: Any, name: str) -> None:
        self._tasks.append(asyncio.create_task(coro, name=f"sysid {self.sysid} {name}"))

    async def _health_loop(self) -> None:
        period = self.config.health_check_period_s
        while True:
            await asyncio.sleep(period)
            self._health.tick(self.link.now_us())

    async def _request_streams(self) -> None:
        d = self.dialect
        cfg = self.config
        failed: list[str] = []
        if self._s.autopilot == modes.MAV_AUTOPILOT_ARDUPILOTMEGA:
            rate = max(cfg.stream_rates_hz.values(), default=0.0)
            await self.send(
                d.MAVLink_request_data_stream_message(
                    self.sysid, self.target_component, streams.MAV_DATA_STREAM_ALL,
                    max(1, round(rate)), 1,
                )
            )  # fmt: skip
        for name, rate_hz in cfg.stream_rates_hz.items():
            msg_id = getattr(d, f"MAVLINK_MSG_ID_{name}", None)
            if msg_id is None:
                log.warning("sysid %d: no message %s in the dialect", self.sysid, name)
                failed.append(name)
                continue
            try:
                await self.command(
                    streams.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, streams.interval_us(rate_hz),
                    timeout_s=cfg.stream_request_timeout_s, retries=cfg.stream_request_retries,
                )  # fmt: skip
            except CommandError as exc:
                log.info("sysid %d: stream %s not set: %s", self.sysid, name, exc)
                failed.append(name)
        with contextlib.suppress(CommandError):
            await self.command(
                streams.MAV_CMD_REQUEST_MESSAGE, d.MAVLINK_MSG_ID_HOME_POSITION,
                timeout_s=cfg.stream_request_timeout_s, retries=cfg.stream_request_retries,
            )  # fmt: skip
        self._s.streams_failed = failed
        self.streams_ready.set()

    # ---- subscriptions ------------------------------------------------------------------
    def events(self, *types_: type, maxsize: int | None = None) -> Subscription[Event]:
        """A bounded stream of this vehicle's events (only `types_` if given).

        Registered when called (nothing between this call and the first `async for` is
        missed); closed with the adapter, or by `close()` / leaving `async with`.
        """
        return self._subscribe(types_ or None, maxsize or self.config.queue_size)

    def observations(self, *, maxsize: int | None = None) -> Subscription[Observation]:
        """A bounded stream of Observations (numbered (source=sysid, seq))."""
        return self._subscribe((Observation,), maxsize or self.config.queue_size)  # type: ignore[return-value]

    def _subscribe(self, types_: tuple[type, ...] | None, maxsize: int) -> Subscription[Any]:
        s = self._s

        def on_drop() -> None:
            s.events_dropped += 1

        sub: Subscription[Any] = Subscription(maxsize, on_drop=on_drop)
        es = _EventSub(sub, types_)
        self._subs.append(es)
        ref = weakref.ref(es)

        def on_close(_s: Subscription[Any]) -> None:
            e = ref()
            if e is not None and e in self._subs:
                self._subs.remove(e)

        sub._on_close = on_close
        return sub

    def _emit(self, ev: Any) -> None:
        for es in self._subs:
            t = es.types
            if t is None or isinstance(ev, t):
                es.sub.put(ev)

    @contextlib.asynccontextmanager
    async def expect(
        self, *msg_ids: int, maxsize: int = 64
    ) -> AsyncIterator[Subscription[Received]]:
        """While open, every message with one of msg_ids from this vehicle, in order."""
        sub: Subscription[Received] = Subscription(maxsize)
        for mid in msg_ids:
            self._inboxes.setdefault(mid, []).append(sub)
        try:
            yield sub
        finally:
            for mid in msg_ids:
                lst = self._inboxes.get(mid)
                if lst is not None:
                    with contextlib.suppress(ValueError):
                        lst.remove(sub)
                    if not lst:
                        del self._inboxes[mid]
            sub.close()

    async def send(self, msg: Any) -> None:
        await self.link.send(msg)

    # ---- state --------------------------------------------------------------------------
    @property
    def autopilot(self) -> int:
        return self._s.autopilot

    @property
    def home_global(self) -> tuple[float, float, float] | None:
        s = self._s
        if s.home is not None:
            return s.home
        if math.isfinite(s.alt) and math.isfinite(s.rel_alt):  # home alt = alt - relative
            return (s.lat, s.lon, s.alt - s.rel_alt)
        return None

    @property
    def link_up(self) -> bool:
        return self._health.up

    @property
    def state(self) -> AdapterState:
        s = self._s
        return AdapterState(
            sysid=s.sysid, autopilot=s.autopilot, vehicle_type=s.vehicle_type, mode=s.mode,
            armed=s.armed, system_status=s.system_status, link_up=self._health.up,
            time_boot_us=s.time_boot_us, position_ned_m=s.position, velocity_ned_mps=s.velocity,
            roll_rad=s.roll, pitch_rad=s.pitch, yaw_rad=s.yaw, lat_deg=s.lat, lon_deg=s.lon,
            alt_m=s.alt, relative_alt_m=s.rel_alt, home=s.home, battery_pct=s.battery_pct,
            voltage_v=s.voltage_v, gps_fix_type=s.fix_type, satellites_visible=s.satellites,
            landed_state=s.landed_state, mission_seq=s.mission_seq, mission_total=s.mission_total,
            mission_reached=s.mission_reached, messages=s.messages, heartbeats=s.heartbeats,
            link_losses=self._health.losses, events_dropped=s.events_dropped,
            detections=s.detections, observations=self._obs.next_seq,
            detections_rejected=dict(self._obs.rejected.by_reason),
            streams_failed=tuple(s.streams_failed), handler_errors=s.handler_errors,
            time_resets=self._obs.time_resets,
        )  # fmt: skip

    # ---- receive path -------------------------------------------------------------------
    def _on_message(self, msg: Any, rx_time_us: int) -> None:
        self._s.messages += 1
        mid = msg.get_msgId()
        inboxes = self._inboxes.get(mid)
        if inboxes:
            for box in inboxes:
                box.put((msg, rx_time_us))
        h = self._handlers.get(mid)
        if h is not None:
            try:
                h(msg, rx_time_us)
            except Exception:  # a value the handler cannot take: count, log, go on
                s = self._s
                s.handler_errors += 1
                if s.handler_errors <= 5:
                    log.exception("sysid %d: cannot handle %s", self.sysid, msg.get_type())

    def _on_health(self, up: bool, reason: str, now_us: int) -> None:
        level = logging.INFO if up else logging.WARNING
        log.log(level, "sysid %d: link %s (%s)", self.sysid, "up" if up else "down", reason)
        self._emit(LinkEvent(self.sysid, now_us, up, reason))

    def _on_heartbeat(self, m: Any, t: int) -> None:
        if m.get_srcComponent() != self.target_component:
            return
        s = self._s
        s.heartbeats += 1
        s.autopilot = m.autopilot
        s.vehicle_type = m.type
        self._health.heartbeat(self.link.now_us())
        mode = modes.decode_mode(m.autopilot, m.base_mode, m.custom_mode)
        armed = bool(m.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED)
        if mode != s.mode or armed != s.armed or m.system_status != s.system_status:
            s.mode, s.armed, s.system_status = mode, armed, m.system_status
            self._emit(ModeEvent(self.sysid, t, mode, armed, m.system_status))

    def _on_sys_status(self, m: Any, t: int) -> None:
        s = self._s
        if s.battery_status_seen:
            return
        pct = float(m.battery_remaining) if m.battery_remaining >= 0 else math.nan
        volt = m.voltage_battery / 1000.0 if m.voltage_battery != 0xFFFF else math.nan
        amp = m.current_battery / 100.0 if m.current_battery >= 0 else math.nan
        s.battery_pct, s.voltage_v = pct, volt
        self._emit(BatteryEvent(self.sysid, t, pct, volt, amp))

    def _on_battery_status(self, m: Any, t: int) -> None:
        s = self._s
        s.battery_status_seen = True
        pct = float(m.battery_remaining) if m.battery_remaining >= 0 else math.nan
        cells = [v for v in m.voltages if v != 0xFFFF]
        volt = sum(cells) / 1000.0 if cells else math.nan
        amp = m.current_battery / 100.0 if m.current_battery >= 0 else math.nan
        s.battery_pct, s.voltage_v = pct, volt
        self._emit(BatteryEvent(self.sysid, t, pct, volt, amp))

    def _on_system_time(self, m: Any, t: int) -> None:
        if m.time_unix_usec:
            self._s.unix_offset_us = m.time_unix_usec - m.time_boot_ms * 1000

    def _on_gps_raw(self, m: Any, t: int) -> None:
        s = self._s
        if m.fix_type != s.fix_type or m.satellites_visible != s.satellites:
            s.fix_type, s.satellites = m.fix_type, m.satellites_visible
            self._emit(GpsEvent(self.sysid, t, m.fix_type, m.satellites_visible))

    def _on_attitude(self, m: Any, t: int) -> None:
        s = self._s
        time_us = m.time_boot_ms * 1000
        s.roll, s.pitch, s.yaw = m.roll, m.pitch, m.yaw
        if time_us > s.time_boot_us:
            s.time_boot_us = time_us
        self._obs.add_attitude(time_us, m.roll, m.pitch, m.yaw)
        self._emit(AttitudeEvent(self.sysid, time_us, t, m.roll, m.pitch, m.yaw))

    def _on_local_position(self, m: Any, t: int) -> None:
        s = self._s
        time_us = m.time_boot_ms * 1000
        s.position = (m.x, m.y, m.z)
        s.velocity = (m.vx, m.vy, m.vz)
        if time_us > s.time_boot_us:
            s.time_boot_us = time_us
        self._emit(
            PoseEvent(self.sysid, time_us, t, np.array(s.position), np.array(s.velocity), s.yaw)
        )
        self._obs.add_pose(time_us, m.x, m.y, m.z)

    def _on_global_position(self, m: Any, t: int) -> None:
        s = self._s
        s.lat, s.lon = m.lat * 1e-7, m.lon * 1e-7
        s.alt, s.rel_alt = m.alt * 1e-3, m.relative_alt * 1e-3
        hdg = m.hdg / 100.0 if m.hdg != 0xFFFF else math.nan
        vel = np.array((m.vx * 0.01, m.vy * 0.01, m.vz * 0.01))
        self._emit(
            GlobalPositionEvent(
                self.sysid, m.time_boot_ms * 1000, t, s.lat, s.lon, s.alt, s.rel_alt, vel, hdg
            )
        )

    def _on_home_position(self, m: Any, t: int) -> None:
        self._s.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)

    def _on_extended_sys_state(self, m: Any, t: int) -> None:
        self._s.landed_state = m.landed_state

    def _on_mission_current(self, m: Any, t: int) -> None:
        s = self._s
        total = getattr(m, "total", 0xFFFF)
        if total != 0xFFFF:
            s.mission_total = total
        if m.seq != s.mission_seq:
            s.mission_seq = m.seq
            self._emit(MissionProgressEvent(self.sysid, t, m.seq, None, s.mission_total))

    def _on_mission_item_reached(self, m: Any, t: int) -> None:
        s = self._s
        s.mission_reached = m.seq
        self._emit(MissionProgressEvent(self.sysid, t, s.mission_seq, m.seq, s.mission_total))

    def _on_statustext(self, m: Any, t: int) -> None:
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, bytes) else str(m.text)
        self._emit(StatusTextEvent(self.sysid, t, m.severity, text))

    # ---- detections ---------------------------------------------------------------------
    def _detection_time_us(self, stamp_us: int) -> int | None:
        """A sender's time stamp (UNIX or boot time) -> vehicle boot time, or None."""
        if stamp_us < _UNIX_US_MIN:
            return int(stamp_us)
        off = self._s.unix_offset_us
        return None if off is None else int(stamp_us - off)

    def _on_target_relative(self, m: Any, t: int) -> None:
        self._s.detections += 1
        time_us = self._detection_time_us(m.timestamp)
        if time_us is None:
            self._obs.rejected.add("no_system_time")
            return
        kind: ObservationKind = "tag" if m.type == LANDING_TARGET_TYPE_VISION_FIDUCIAL else "target"
        det = DetectionEvent(
            self.sysid, time_us, t, kind, m.id, m.frame,
            np.array((m.x, m.y, m.z)), np.array(m.pos_std, dtype=float),
            np.array(m.q_sensor, dtype=float),
        )  # fmt: skip
        self._emit(det)
        self._obs.add_detection(det)

    def _on_landing_target(self, m: Any, t: int) -> None:
        self._s.detections += 1
        rej = self._obs.rejected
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
            rej.add("no_system_time")
            return
        oc = self.config.observation
        pos = np.array((m.x, m.y, m.z))
        rng = float(np.linalg.norm(pos)) if frame != 0 else float(m.distance)
        std = np.asarray(oc.landing_target_base_std_m) + oc.landing_target_std_per_m * rng
        kind: ObservationKind = "tag" if m.type == LANDING_TARGET_TYPE_VISION_FIDUCIAL else "target"
        det = DetectionEvent(
            self.sysid, time_us, t, kind, m.target_num, frame, pos, std, np.zeros(4)
        )
        self._emit(det)
        self._obs.add_detection(det)

    # ---- actions ------------------------------------------------------------------------
    async def command(
        self, cmd_id: int, *params: float, timeout_s: float = 1.0, retries: int = 3
    ) -> CommandAck:
        return await self._commands.command(cmd_id, *params, timeout_s=timeout_s, retries=retries)

    async def arm(self) -> CommandAck:
        return await self._commands.arm()

    async def disarm(self) -> CommandAck:
        return await self._commands.disarm()

    async def takeoff(self, alt_m: float) -> CommandAck:
        """Take off to alt_m above home (PX4: first waits for home, asking for it)."""
        if self._s.autopilot != modes.MAV_AUTOPILOT_ARDUPILOTMEGA and self.home_global is None:
            with contextlib.suppress(CommandError):
                await self.command(
                    streams.MAV_CMD_REQUEST_MESSAGE, self.dialect.MAVLINK_MSG_ID_HOME_POSITION,
                    timeout_s=0.5, retries=2,
                )  # fmt: skip
            with contextlib.suppress(TimeoutError):
                await self.wait_for(
                    lambda s: s.home is not None, timeout_s=self.config.home_timeout_s
                )
        return await self._commands.takeoff(alt_m)

    async def land(self) -> CommandAck:
        return await self._commands.land()

    async def return_to_launch(self) -> CommandAck:
        return await self._commands.return_to_launch()

    async def set_mode(self, name: str) -> CommandAck:
        return await self._commands.set_mode(name)

    async def start_mission(self) -> CommandAck:
        return await self._commands.start_mission()

    async def hold(self) -> CommandAck:
        return await self._commands.hold()

    async def upload_mission(self, items: Sequence[MissionItemInt]) -> UploadResult:
        return await self._missions.upload(items)

    async def upload_and_verify(self, items: Sequence[MissionItemInt]) -> UploadResult:
        return await self._missions.upload_and_verify(items)

    async def download_mission(self) -> list[MissionItemInt]:
        return await self._missions.download()

    async def clear_mission(self) -> None:
        await self._missions.clear()

    async def wait_for(
        self, predicate: Callable[[AdapterState], bool], *, timeout_s: float
    ) -> AdapterState:
        """Wait until predicate(state) holds (checked on each event); TimeoutError else."""
        st = self.state
        if predicate(st):
            return st
        async with asyncio.timeout(timeout_s), self.events(maxsize=16) as sub:
            async for _ev in sub:
                st = self.state
                if predicate(st):
                    return st
        raise TimeoutError("adapter closed while waiting")

    def __repr__(self) -> str:
        s = self._s
        return f"<DroneAdapter sysid={self.sysid} mode={s.mode} link_up={self._health.up}>"
