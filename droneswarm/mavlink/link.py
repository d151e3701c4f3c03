"""MavlinkLink: the receive and send paths of one MAVLink connection, whatever carries it.

Bytes come in through `feed` (replay) or a transport's `_receive` (udp.py, tcp.py,
serialport.py, tlog.py); the Framer (pymavlink's decoder from `load_dialect()`) cuts them
into messages, which go to the listeners of their source sysid. One link may carry many
vehicles. Consumers:
- `link.subscribe(sysid)` -> Subscription of (msg, rx_time_us), bounded, drops counted;
- `link.listen(sysid, callback)` -> a synchronous callback (the DroneAdapter's fast path);
- `link.on_tick(callback)` -> called with now_us before a chunk of input is parsed (at
  most every TICK_PERIOD_US of link time), so health timers follow recorded time on replay;
- `link.on_received(callback)` -> called after every chunk is parsed and dispatched (for
  whoever waits until input was handled, e.g. tests, instead of sleeping).

Security (signing.py, pinning.py, security.py): with a signing key, the Framer verifies
each frame before it is delivered (signature first, then its stream's timestamp), and the
key's stream timestamps are loaded before the link opens and saved while it runs (live
links with a `state_path`). Refusals are counted per reason and claimed sysid
(`security_counts(sysid)`) and reported as coalesced SecurityEvents to
`listen_security(sysid, callback)`. udpin adds peer pinning (udp.py).

Time: `now_us()` is the wall clock on live links and the last fed time_us on feed:// and
tlog:// links. Every chunk received and every frame sent goes to `raw_tap` as a RawFrame
before parsing, so bytes that fail to parse are recorded too; `raw_sinks` (a recorder's
`raw_sink`) gets the same as (data, time_us) with no RawFrame built, the cheaper path.
TaskLink adds owned background tasks and a GCS HEARTBEAT at `gcs_heartbeat_hz` (peers
such as the sitl fleet reply to whoever talks to them).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import Any

from droneswarm.aio import cancel_all
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.errors import (
    HeartbeatTimeoutError,
    LinkClosedError,
    LinkError,
    MavlinkError,
)
from droneswarm.mavlink.framing import Framer
from droneswarm.mavlink.raw import Direction, RawFrame, RawSinks, RawTap
from droneswarm.mavlink.security import SecurityLedger, SecurityListener
from droneswarm.mavlink.signing import LinkSigning, SigningConfig
from droneswarm.mavlink.signing_state import SigningState, load_state, save_state
from droneswarm.mavlink.stats import LinkStats
from droneswarm.mavlink.subscription import Subscription
from droneswarm.mavlink.urls import LinkUrl

log = logging.getLogger(__name__)

Listener = Callable[[Any, int], None]
TickListener = Callable[[int], None]
Received = tuple[Any, int]  # (pymavlink message, rx_time_us)

from droneswarm.mavlink.enums import MAV_AUTOPILOT_INVALID, MAV_TYPE_GCS  # noqa: E402
from droneswarm.mavlink.enums import MAV_COMP_ID_AUTOPILOT1 as MAV_COMP_AP  # noqa: E402

MSG_ID_HEARTBEAT = 0
TICK_PERIOD_US = 50_000  # tick listeners run at most this often in link time


def wall_time_us() -> int:
    return time.time_ns() // 1000


class MavlinkLink:
    """A MAVLink connection. Create with `open_link`; the I/O part is set by the opener."""

    def __init__(
        self,
        url: LinkUrl,
        *,
        signing_key: bytes | SigningConfig | None = None,
        source_system: int = 255,
        source_component: int = 190,
        raw_tap: RawTap | None = None,
        raw_sinks: RawSinks | None = None,
    ) -> None:
        self.url = url
        self.dialect = load_dialect()
        self.mav = self.dialect.MAVLink(
            None, srcSystem=source_system, srcComponent=source_component
        )
        self.mav.robust_parsing = True
        self.source_system = source_system
        self.source_component = source_component
        self._live = url.is_live
        self._fed_time_us = 0
        config = SigningConfig.coerce(signing_key)
        self.signer: LinkSigning | None = None
        if config is not None:
            self.signer = LinkSigning(config, self.now_us)
            self.signer.attach(self.mav)  # self.mav packs; the Framer's decoder has no key
        self.signing = config is not None
        self.stats = LinkStats()
        self.security = SecurityLedger(self.stats, url.url)
        self._rx_time_us = 0
        rx_mav = self.dialect.MAVLink(None)
        rx_mav.robust_parsing = True
        self._framer = Framer(
            self.dialect, rx_mav, self.stats, url.url,
            verify=self.signer.check if self.signer is not None else None,
            reject=self._reject,
        )  # fmt: skip
        self._tap = raw_tap
        self._rx_sink = None if raw_sinks is None else raw_sinks(url.url, "rx")
        self._tx_sink = None if raw_sinks is None else raw_sinks(url.url, "tx")
        self.rx_chunks = 0  # chunks (datagrams, reads, fed buffers) received: a replay cut
        self._name = url.url
        self._listeners: dict[int, list[Listener]] = {}
        self._wild: list[Listener] = []
        self._ticks: list[TickListener] = []
        self._after: list[Callable[[], None]] = []
        self._heartbeats: dict[int, Any] = {}
        self._hb_waiters: list[tuple[int | None, asyncio.Future[int]]] = []
        self._next_tick_us = 0
        self._unrouted_seen: set[int] = set()
        self._closed = False
        self._writer: Callable[[bytes, int | None], None] | None = None
        self.tx_dropped = 0  # frames that had no peer to go to (not connected yet)
        self._tap_failed = False

    # ---- time -------------------------------------------------------------------------
    def now_us(self) -> int:
        """Wall clock (live) or the last fed time_us (feed:// and tlog://)."""
        return wall_time_us() if self._live else self._fed_time_us

    @property
    def closed(self) -> bool:
        return self._closed

    # ---- receive path -----------------------------------------------------------------
    def feed(self, data: bytes, time_us: int, *, boundary: bool = False) -> int:
        """Parse bytes as if received at time_us; returns how many messages they completed.

        boundary=True: no frame continues past `data` (one UDP datagram).
        """
        if not self._live:
            self._fed_time_us = time_us
        return self._receive(data, time_us, boundary)

    def _receive(self, data: bytes, time_us: int, boundary: bool, addr: Any = None) -> int:
        if self._closed:
            return 0
        self.rx_chunks += 1
        if self._rx_sink is not None:
            self._rx_sink(data if type(data) is bytes else bytes(data), time_us)
        if self._tap is not None:
            self._emit_tap(time_us, "rx", bytes(data))
        # time moves first, so a silence ends before the frame that breaks it; a clock that
        # went back (another recording) restarts the throttle
        nt = self._next_tick_us
        if time_us >= nt or time_us < nt - 2 * TICK_PERIOD_US:
            self._next_tick_us = time_us + TICK_PERIOD_US
            self.security.flush(time_us)
            for tick in self._ticks:
                try:
                    tick(time_us)
                except Exception:
                    log.exception("%s: tick listener failed", self._name)
        self._rx_time_us = time_us
        msgs = self._framer.push(data, boundary=boundary)
        per = self.stats.per_sysid
        listeners = self._listeners
        wild = self._wild
        for msg in msgs:
            sysid = msg.get_srcSystem()
            if addr is not None and not self._admit(sysid, addr, time_us):
                self.stats.frames -= 1  # decoded, but refused: never delivered
                continue
            per[sysid] = per.get(sysid, 0) + 1
            if msg.get_msgId() == MSG_ID_HEARTBEAT and msg.get_srcComponent() == MAV_COMP_AP:
                self._on_heartbeat(sysid, msg)
            own = listeners.get(sysid)
            if own:
                for cb in own:
                    try:
                        cb(msg, time_us)
                    except Exception:  # one consumer's bug must not stop the others
                        log.exception("%s: listener for sysid %d failed", self._name, sysid)
            elif not wild:
                self._unrouted(sysid)
            for cb in wild:
                try:
                    cb(msg, time_us)
                except Exception:
                    log.exception("%s: listener failed", self._name)
        for after in self._after:
            after()
        return len(msgs)

    def _unrouted(self, sysid: int) -> None:
        self.stats.unrouted += 1
        if sysid not in self._unrouted_seen:
            self._unrouted_seen.add(sysid)
            log.info("%s: frames from sysid %d, which no adapter follows", self._name, sysid)

    def _admit(self, sysid: int, addr: Any, time_us: int) -> bool:  # overridden by udp
        """May a frame from sysid at peer address addr be delivered? (learns the peer)"""
        return True

    def _reject(self, reason: str, sysid: int, detail: str) -> None:
        self.security.record(reason, sysid, self._rx_time_us, detail)

    def _on_heartbeat(self, sysid: int, msg: Any) -> None:
        first = sysid not in self._heartbeats
        self._heartbeats[sysid] = msg
        if first:
            log.info("%s: vehicle sysid %d discovered", self._name, sysid)
        if self._hb_waiters:
            keep: list[tuple[int | None, asyncio.Future[int]]] = []
            for want, fut in self._hb_waiters:
                if fut.done():
                    continue
                if want is None or want == sysid:
                    fut.set_result(sysid)
                else:
                    keep.append((want, fut))
            self._hb_waiters = keep

    # ---- consumers ----------------------------------------------------------------------
    def listen(self, sysid: int | None, callback: Listener) -> Callable[[], None]:
        """Call callback(msg, rx_time_us) for every message from sysid (None: from all).

        Returns a function that removes the listener.
        """
        if self._closed:
            raise LinkClosedError(f"{self._name}: link is closed")
        target = self._wild if sysid is None else self._listeners.setdefault(sysid, [])
        target.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                target.remove(callback)

        return remove

    def subscribe(self, sysid: int | None = None, *, maxsize: int = 1000) -> Subscription[Received]:
        """A bounded subscription of (msg, rx_time_us) from sysid (None: every sysid)."""

        def on_drop() -> None:
            self.stats.queue_drops += 1

        sub: Subscription[Received] = Subscription(maxsize, on_drop=on_drop)
        remove = self.listen(sysid, lambda msg, t: sub.put((msg, t)))
        sub._on_close = lambda _s: remove()
        return sub

    def on_tick(self, callback: TickListener) -> Callable[[], None]:
        """Call callback(now_us) when a chunk of input arrives, before it is parsed."""
        self._ticks.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._ticks.remove(callback)

        return remove

    def listen_security(
        self, sysid: int | None, callback: SecurityListener
    ) -> Callable[[], None]:
        """Call callback(SecurityEvent) for refusals claiming sysid (None: any sysid)."""
        target = self.security.listeners.setdefault(sysid, [])
        target.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                target.remove(callback)

        return remove

    def security_counts(self, sysid: int) -> dict[str, int]:
        """Refusals (and re-pins) of frames claiming sysid, by reason (security.py)."""
        return self.security.of(sysid)

    def on_received(self, callback: Callable[[], None]) -> Callable[[], None]:
        """Call callback() after each chunk of input has been parsed and dispatched."""
        self._after.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._after.remove(callback)

        return remove

    def sysids_seen(self) -> set[int]:
        """Systems that sent a HEARTBEAT from their autopilot component (compid 1)."""
        return set(self._heartbeats)

    def last_heartbeat(self, sysid: int) -> Any | None:
        return self._heartbeats.get(sysid)

    async def wait_heartbeat(self, sysid: int | None = None, *, timeout_s: float = 5.0) -> int:
        """Wait for a vehicle HEARTBEAT (from `sysid`, or any); returns the sysid."""
        if sysid is None and self._heartbeats:
            return next(iter(self._heartbeats))
        if sysid is not None and sysid in self._heartbeats:
            return sysid
        fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._hb_waiters.append((sysid, fut))
        try:
            async with asyncio.timeout(timeout_s):
                return await fut
        except TimeoutError:
            raise HeartbeatTimeoutError(sysid if sysid is not None else 0, timeout_s) from None
        finally:
            fut.cancel()

    # ---- send path ----------------------------------------------------------------------
    def pack(self, msg: Any) -> bytes:
        """Pack with this link's ids, sequence number and signing (clock on wall time)."""
        if self.signer is not None:
            self.signer.stamp(self.mav)
        data: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def send_nowait(self, msg: Any) -> None:
        """Pack and send without waiting (datagram links never block)."""
        if self._closed:
            raise LinkClosedError(f"{self._name}: link is closed")
        data = self.pack(msg)
        self.stats.frames_tx += 1
        self.stats.bytes_tx += len(data)
        if self._tx_sink is not None:
            self._tx_sink(data, self.now_us())
        if self._tap is not None:
            self._emit_tap(self.now_us(), "tx", data)
        if self._writer is None:
            if self._live:
                self.tx_dropped += 1
            return
        target = getattr(msg, "target_system", None)
        self._writer(data, target if isinstance(target, int) else None)

    async def send(self, msg: Any) -> None:
        """Send one message; on stream links waits until the OS has taken it."""
        self.send_nowait(msg)
        await self._drain()

    async def _drain(self) -> None:
        return None

    def _emit_tap(self, time_us: int, direction: Direction, data: bytes) -> None:
        tap = self._tap
        if tap is None:
            return
        try:
            tap(RawFrame(time_us, self._name, direction, data))
        except Exception:
            if not self._tap_failed:
                log.exception("%s: raw tap failed (further failures not logged)", self._name)
                self._tap_failed = True

    def gcs_heartbeat(self) -> Any:
        hb = self.dialect.MAVLink_heartbeat_message
        return hb(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)

    # ---- signing state ------------------------------------------------------------------
    @property
    def _state_path(self) -> Any:
        s = self.signer
        return s.config.state_path if s is not None and self._live else None

    async def _load_signing_state(self) -> None:
        """Before the link opens: the key's stream timestamps from the last runs."""
        path = self._state_path
        if path is not None and self.signer is not None:
            st = await asyncio.to_thread(load_state, path)
            self.signer.restore(st.streams, st.tx_timestamp)
            self.signer.attach(self.mav)  # outgoing clock after what was sent before

    async def _save_signing_state(self) -> None:
        path = self._state_path
        s = self.signer
        if path is None or s is None or not s.changed:
            return
        s.changed = False
        snap = SigningState(dict(s.streams), s.tx_timestamp)
        merged = await asyncio.to_thread(save_state, path, snap)
        s.restore(merged.streams, merged.tx_timestamp)

    # ---- lifecycle ----------------------------------------------------------------------
    async def _start(self) -> None:
        return None

    def _started(self) -> None:
        """After _start: background work that needs the link open (TaskLink)."""

    async def _stop(self) -> None:
        return None

    async def aclose(self) -> None:
        if self._closed:
            return
        self._closed = True
        for _want, fut in self._hb_waiters:
            fut.cancel()
        self._hb_waiters.clear()
        await self._stop()
        try:
            await self._save_signing_state()
        except MavlinkError:
            log.exception("%s: signing state not saved", self._name)

    def __repr__(self) -> str:
        return f"<MavlinkLink {self._name} frames={self.stats.frames}>"


class TaskLink(MavlinkLink):
    """A link that owns background tasks (reader, GCS heartbeat), cancelled on close."""

    def __init__(self, *args: Any, gcs_heartbeat_hz: float = 1.0, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self._tasks: list[asyncio.Task[None]] = []
        self._gcs_hz = gcs_heartbeat_hz

    def _spawn(self, coro: Any, name: str) -> None:
        self._tasks.append(asyncio.create_task(coro, name=f"{self._name} {name}"))

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self._gcs_hz
        while True:
            with contextlib.suppress(LinkError, OSError):
                self.send_nowait(self.gcs_heartbeat())
            await asyncio.sleep(period)

    def _start_heartbeat(self) -> None:
        if self._gcs_hz > 0:
            self._spawn(self._heartbeat_loop(), "gcs heartbeat")

    def _started(self) -> None:
        if self._state_path is not None and self.signer is not None:
            self._spawn(self._persist_loop(self.signer.config.persist_period_s), "signing state")

    async def _persist_loop(self, period_s: float) -> None:
        failed = False
        while True:
            await asyncio.sleep(period_s)
            try:
                await self._save_signing_state()
            except MavlinkError as exc:
                if not failed:
                    log.error("%s: %s (retrying every %.1f s)", self._name, exc, period_s)
                failed = True

    async def _stop(self) -> None:
        await cancel_all(self._tasks)
