"""DroneAdapter: one vehicle on a MavlinkLink, as typed events, a state snapshot and actions.

    async with open_link("udpout://127.0.0.1:14541") as link:
        async with DroneAdapter(link, sysid=1) as drone:
            await drone.arm()
            async for ev in drone.events(PoseEvent):
                ...

On enter it waits (config.connect_timeout_s; live links only) for the vehicle's
HEARTBEAT, then asks for the telemetry streams it needs in the background (streams.py).
Messages reach it through the link's synchronous listener (no queue, no task switch per
message); telemetry.py turns them into the events of events.py and the adapter hands each
to every subscriber's bounded queue (`events(*types)`, `observations()`), where overflow
drops the oldest and is counted in `state.events_dropped`. `state` is a frozen snapshot
of the latest values (state.py).

Security: the link's refusals of frames claiming this sysid (signing, pinning, CRC,
truncation; security.py) arrive as SecurityEvents on the event stream and are counted in
`state.security`.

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

from droneswarm.aio import cancel_all
from droneswarm.errors import ConfigError
from droneswarm.mavlink import profiles, streams
from droneswarm.mavlink.commands import CommandAck, CommandClient
from droneswarm.mavlink.errors import CommandError, MavlinkError
from droneswarm.mavlink.events import (
    Event,
    LinkEvent,
    Observation,
)
from droneswarm.mavlink.health import LinkHealth
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.mission_protocol import MissionClient, MissionConfig, UploadResult
from droneswarm.mavlink.observe import ObservationBuilder, ObservationConfig
from droneswarm.mavlink.state import AdapterState, VehicleState
from droneswarm.mavlink.subscription import Subscription
from droneswarm.mavlink.telemetry import Telemetry
from droneswarm.mavlink.transport import MavlinkLink, Received

log = logging.getLogger(__name__)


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
    # commands (arm, mode, take-off, mission start, ...): wait this long for each ACK and
    # resend this many times (droneswarm.mavlink.commands: sized for lossy radios)
    command_timeout_s: float = 1.0
    command_retries: int = 7
    home_timeout_s: float = 3.0  # PX4 takeoff waits this long for HOME_POSITION
    queue_size: int = 1000  # per events() subscriber
    target_component: int = 1
    observation: ObservationConfig = ObservationConfig()
    mission: MissionConfig = MissionConfig()

    def __post_init__(self) -> None:
        positive = (
            "connect_timeout_s", "heartbeat_timeout_s", "health_check_period_s",
            "stream_request_timeout_s", "home_timeout_s", "queue_size", "command_timeout_s",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value > 0):
                raise ConfigError(f"AdapterConfig.{name} must be > 0, got {value!r}")
        for name in ("command_retries", "stream_request_retries"):
            if getattr(self, name) < 0:
                raise ConfigError(
                    f"AdapterConfig.{name} must be >= 0, got {getattr(self, name)!r}"
                )
        for msg, rate in self.stream_rates_hz.items():
            if not isinstance(rate, int | float) or rate != rate:
                raise ConfigError(f"AdapterConfig.stream_rates_hz[{msg!r}] is not a rate: {rate!r}")


class _EventSub:
    """A subscriber, held weakly: an abandoned Subscription is dropped, not kept filling."""

    __slots__ = ("ref", "types")

    def __init__(
        self, ref: weakref.ReferenceType[Subscription[Any]], types_: tuple[type, ...] | None
    ) -> None:
        self.ref = ref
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
        self._s = VehicleState(sysid)
        self._subs: list[_EventSub] = []
        self._inboxes: dict[int, list[Subscription[Received]]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._unlisten: list[Callable[[], None]] = []
        self._health = LinkHealth(round(self.config.heartbeat_timeout_s * 1e6), self._on_health)
        self._obs = ObservationBuilder(sysid, self.config.observation, self._emit)
        self._commands = CommandClient(self, self.config.command_timeout_s,
                                       self.config.command_retries)
        self._missions = MissionClient(self, self.config.mission)
        self.streams_ready = asyncio.Event()
        self._telemetry = Telemetry(
            sysid, self.target_component, self._s, self._emit, self._obs,
            self.config.observation, self._health, link.now_us,
        )  # fmt: skip
        self._handlers = self._telemetry.handlers
        self._entered = False

    # ---- lifecycle ----------------------------------------------------------------------
    async def __aenter__(self) -> DroneAdapter:
        link = self.link
        self._listen()  # frames that arrive while we wait for the heartbeat are kept
        try:
            wait = self.config.wait_for_heartbeat
            if wait is None:
                wait = link.url.is_live
            if link.last_heartbeat(self.sysid) is None and wait:
                await link.wait_heartbeat(self.sysid, timeout_s=self.config.connect_timeout_s)
        except BaseException:  # timeout or cancellation: leave nothing attached
            self._detach()
            raise
        self._start()
        return self

    def attach(self) -> DroneAdapter:
        """Start following the vehicle now, synchronously, without waiting for a heartbeat:
        for a caller inside the link's dispatch of the vehicle's first HEARTBEAT (the
        supervisor), so exactly the frames after it are seen, live and on replay. Close
        with `aclose()` (or `async with`) as after entering."""
        self._listen()
        self._start()
        return self

    def _listen(self) -> None:
        link = self.link
        self._unlisten.append(link.listen(self.sysid, self._on_message))
        self._unlisten.append(link.on_tick(self._health.tick))
        self._unlisten.append(link.listen_security(self.sysid, self._emit))

    def _start(self) -> None:
        link = self.link
        hb = link.last_heartbeat(self.sysid)
        if hb is not None and self._s.heartbeats == 0:
            self._telemetry._on_heartbeat(hb, link.now_us())
        self._entered = True
        if link.url.is_live:
            self._spawn(self._health_loop(), "health")
        if self.config.request_streams and link.url.is_live:  # a replay cannot answer
            self._spawn(self._request_streams(), "stream requests")
        else:
            self.streams_ready.set()

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await cancel_all(self._tasks)
        self._detach()
        for es in list(self._subs):
            sub = es.ref()
            if sub is not None:
                sub.close()
        self._subs.clear()

    def _detach(self) -> None:
        for f in self._unlisten:
            f()
        self._unlisten.clear()

    def detach(self) -> None:
        """Stop taking frames from the link, at once and synchronously: no event after this
        call comes from a frame received after it (events already queued still arrive).
        The supervisor uses it to cut all drones at one instant before its final build."""
        self._detach()

    def _spawn(self, coro: Any, name: str) -> None:
        self._tasks.append(asyncio.create_task(coro, name=f"sysid {self.sysid} {name}"))

    async def _health_loop(self) -> None:
        period = self.config.health_check_period_s
        while True:
            await asyncio.sleep(period)
            self._health.tick(self.link.now_us())

    async def _request_streams(self) -> None:
        """SET_MESSAGE_INTERVAL per stream (the caller's rates plus the profile's extras);
        REQUEST_DATA_STREAM for the groups of refused ones where the profile falls back."""
        d = self.dialect
        cfg = self.config
        prof = self.profile
        failed: list[str] = []
        for name, rate_hz in {**prof.extra_rates_hz, **cfg.stream_rates_hz}.items():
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
        if failed and prof.data_stream_fallback:
            rates = {**prof.extra_rates_hz, **cfg.stream_rates_hz}
            for group, rate_hz in streams.data_stream_groups(failed, rates).items():
                await self.send(
                    d.MAVLink_request_data_stream_message(
                        self.sysid, self.target_component, group, max(1, round(rate_hz)), 1
                    )
                )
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
        subs = self._subs

        def forget(_ref: object) -> None:
            with contextlib.suppress(ValueError):
                subs.remove(es)

        es = _EventSub(weakref.ref(sub, forget), types_)
        subs.append(es)
        sub._on_close = lambda _s: forget(None)
        return sub

    def _emit(self, ev: Any) -> None:
        for es in self._subs:
            t = es.types
            if t is None or isinstance(ev, t):
                sub = es.ref()
                if sub is not None:
                    sub.put(ev)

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
    def profile(self) -> profiles.AutopilotProfile:
        """How this vehicle's firmware is flown (profiles.py), from its latest HEARTBEAT."""
        return profiles.profile_for(self._s.autopilot, self._s.vehicle_type)

    @property
    def mode(self) -> str:
        return self._s.mode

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
            time_resets=self._obs.time_resets, global_positions_no_fix=s.global_positions_no_fix,
            security=self.link.security_counts(self.sysid),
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

    # ---- actions ------------------------------------------------------------------------
    async def command(
        self, cmd_id: int, *params: float, timeout_s: float | None = None,
        retries: int | None = None,
    ) -> CommandAck:
        """COMMAND_LONG cmd_id until its ACK (droneswarm.mavlink.commands); None: the
        config's command_timeout_s and command_retries."""
        return await self._commands.command(cmd_id, *params, timeout_s=timeout_s, retries=retries)

    async def arm(self) -> CommandAck:
        return await self._commands.arm()

    async def disarm(self) -> CommandAck:
        return await self._commands.disarm()

    async def takeoff(self, alt_m: float) -> CommandAck:
        """Take off to alt_m above home (PX4: first waits for home, asking for it)."""
        if self.profile.takeoff_alt_amsl and self.home_global is None:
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

    async def reposition(
        self, lat_deg: float, lon_deg: float, rel_alt_m: float, speed_mps: float = -1.0
    ) -> CommandAck:
        """Guided go-to (MAV_CMD_DO_REPOSITION, altitude above home; see commands.py)."""
        return await self._commands.reposition(lat_deg, lon_deg, rel_alt_m, speed_mps)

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
