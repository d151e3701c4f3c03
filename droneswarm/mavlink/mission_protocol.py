"""Mission protocol client: upload, download, clear, verify (MAVLink mission microservice).

Upload: MISSION_COUNT, then answer each MISSION_REQUEST_INT (or legacy MISSION_REQUEST,
answered with MISSION_ITEM_INT too) until MISSION_ACK. Download: MISSION_REQUEST_LIST ->
MISSION_COUNT, MISSION_REQUEST_INT per item -> MISSION_ITEM_INT, then our MISSION_ACK.
Every step has its own timeout (`item_timeout_s`); on a timeout the last message we sent
is sent again, up to `retries` times per step, so the protocol survives packet loss in
either direction; during an upload, every RESTART_AFTER-th silent timeout in a row sends
MISSION_COUNT instead, which restarts a transfer the vehicle has given up on. A
MISSION_ACK with an error, or a step that never gets an answer, raises
MissionProtocolError(result, reason) with the MAV_MISSION_RESULT (or TIMEOUT).

A MISSION_ACK of INVALID_SEQUENCE during an upload (a resent item that arrived after the
vehicle had moved on) is not fatal: the upload goes on with the vehicle's next request,
and starts over with MISSION_COUNT (the RESTART_AFTER rule) if none comes.

ArduPilot keeps home in mission seq 0 (the profile says so). The caller's list never
contains it: for an ArduPilot vehicle, upload sends a home item first (the vehicle's
HOME_POSITION if known, else zeros; ArduPilot overwrites it with its own home) and
shifts the caller's items by one, and download drops seq 0 and renumbers from 0. So the
same list round-trips on PX4, ArduPilot and the sitl fleet (PX4-style).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from droneswarm.errors import ConfigError
from droneswarm.mavlink.endpoint import Endpoint
from droneswarm.mavlink.errors import MissionProtocolError
from droneswarm.mavlink.mission_compare import first_difference
from droneswarm.mavlink.mission_items import (
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_MISSION_TYPE_MISSION,
    MissionItemInt,
)
from droneswarm.mavlink.results import MissionResult

log = logging.getLogger(__name__)

MSG_MISSION_ITEM = 39
MSG_MISSION_REQUEST = 40
MSG_MISSION_COUNT = 44
MSG_MISSION_ACK = 47
MSG_MISSION_REQUEST_INT = 51
MSG_MISSION_ITEM_INT = 73
RESTART_AFTER = 3  # upload: after this many silent timeouts in a row, resend MISSION_COUNT


@dataclass(frozen=True, slots=True)
class MissionConfig:
    item_timeout_s: float = 0.5  # wait per protocol step before resending
    retries: int = 8  # resends per step before giving up

    def __post_init__(self) -> None:
        if not self.item_timeout_s > 0:
            raise ConfigError(
                f"MissionConfig.item_timeout_s must be > 0, got {self.item_timeout_s!r}"
            )
        if self.retries < 0:
            raise ConfigError(f"MissionConfig.retries must be >= 0, got {self.retries!r}")


@dataclass(frozen=True, slots=True)
class UploadResult:
    count: int  # items on the wire (includes ArduPilot's home item)
    resends: int
    verified: bool = False


class MissionClient:
    def __init__(self, endpoint: Endpoint, config: MissionConfig | None = None) -> None:
        self._ep = endpoint
        self.config = config or MissionConfig()
        self._lock = asyncio.Lock()  # one transaction at a time per vehicle

    @property
    def _home_in_seq0(self) -> bool:
        return self._ep.profile.home_in_mission_seq0

    # ---- helpers ------------------------------------------------------------------------
    def _for_us(self, msg: Any, mission_type: int) -> bool:
        if getattr(msg, "target_system", 0) not in (0, self._ep.gcs_system):
            return False
        if msg.get_srcComponent() != self._ep.target_component:
            return False
        return getattr(msg, "mission_type", mission_type) == mission_type

    def _wire_items(self, items: Sequence[MissionItemInt]) -> list[MissionItemInt]:
        for i, it in enumerate(items):
            if not isinstance(it, MissionItemInt):
                raise MissionProtocolError(
                    MissionResult.INVALID, f"item {i} is a {type(it).__name__}, not MissionItemInt"
                )
            if it.seq != i:
                raise MissionProtocolError(
                    MissionResult.INVALID_SEQUENCE, f"item {i} has seq {it.seq}; expected {i}"
                )
        wire = list(items)
        if self._home_in_seq0:
            home = self._ep.home_global
            lat, lon, alt = home if home is not None else (0.0, 0.0, 0.0)
            home_item = MissionItemInt(
                seq=0,
                frame=MAV_FRAME_GLOBAL,
                command=MAV_CMD_NAV_WAYPOINT,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=float(alt),
                mission_type=items[0].mission_type if items else MAV_MISSION_TYPE_MISSION,
            )
            wire = [home_item] + [dataclasses.replace(it, seq=it.seq + 1) for it in items]
        return wire

    def _item_msg(self, it: MissionItemInt) -> Any:
        ep = self._ep
        return ep.dialect.MAVLink_mission_item_int_message(
            ep.sysid, ep.target_component, it.seq, it.frame, it.command, it.current,
            it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
            it.mission_type,
        )  # fmt: skip

    # ---- upload -------------------------------------------------------------------------
    async def upload(
        self, items: Sequence[MissionItemInt], *, mission_type: int = MAV_MISSION_TYPE_MISSION
    ) -> UploadResult:
        """Upload items (seq 0..n-1); raises MissionProtocolError on rejection or silence."""
        wire = self._wire_items(items)
        ep, d, cfg = self._ep, self._ep.dialect, self.config
        count = len(wire)
        resends = 0
        ids = (MSG_MISSION_REQUEST_INT, MSG_MISSION_REQUEST, MSG_MISSION_ACK)
        async with self._lock, ep.expect(*ids) as inbox:
            count_msg = d.MAVLink_mission_count_message(
                ep.sysid, ep.target_component, count, mission_type
            )
            last = count_msg
            await ep.send(last)
            requested: set[int] = set()
            tries = 0
            step = "MISSION_REQUEST for item 0" if count else "MISSION_ACK"
            while True:
                try:
                    msg, _t = await inbox.get(cfg.item_timeout_s)
                except TimeoutError:
                    tries += 1
                    if tries > cfg.retries:
                        err = MissionProtocolError(
                            MissionResult.TIMEOUT, f"no {step} after {tries} tries"
                        )
                        err.all_items_sent = len(requested) == count  # type: ignore[attr-defined]
                        raise err from None
                    if tries % RESTART_AFTER == 0:
                        last = count_msg  # start a transfer the vehicle gave up on over
                    await ep.send(last)
                    resends += 1
                    continue
                if not self._for_us(msg, mission_type):
                    continue
                if msg.get_msgId() == MSG_MISSION_ACK:
                    if msg.type == MissionResult.INVALID_SEQUENCE:
                        # a resent item arrived after the vehicle moved on; some autopilots
                        # then go on, others drop the transfer (then the restart rule below
                        # starts it over)
                        log.info("sysid %d: MISSION_ACK INVALID_SEQUENCE (%s)", ep.sysid, step)
                        continue
                    if msg.type != MissionResult.ACCEPTED:
                        raise MissionProtocolError(
                            msg.type, f"vehicle rejected the upload ({step})"
                        )
                    if len(requested) == count:
                        return UploadResult(count, resends)
                    log.debug("sysid %d: early MISSION_ACK ignored", ep.sysid)
                    continue
                seq = msg.seq
                if not 0 <= seq < count:
                    log.warning("sysid %d: vehicle asked for item %d of %d", ep.sysid, seq, count)
                    continue
                requested.add(seq)
                tries = 0
                last = self._item_msg(wire[seq])
                await ep.send(last)
                nxt = seq + 1
                step = f"MISSION_REQUEST for item {nxt}" if nxt < count else "MISSION_ACK"

    async def upload_and_verify(
        self, items: Sequence[MissionItemInt], *, mission_type: int = MAV_MISSION_TYPE_MISSION
    ) -> UploadResult:
        """Upload, then download and compare item by item as the vehicle stores them
        (mission_compare.py: float32 on PX4, ArduPilot's int / centimetre storage there).

        A lost final MISSION_ACK is not fatal here: if every item was sent, the download
        decides. A mismatch raises MissionProtocolError naming the first differing item.
        """
        try:
            result = await self.upload(items, mission_type=mission_type)
        except MissionProtocolError as exc:
            if exc.result != MissionResult.TIMEOUT or not getattr(exc, "all_items_sent", False):
                raise
            log.info("sysid %d: final MISSION_ACK lost; verifying by download", self._ep.sysid)
            result = UploadResult(len(items) + int(self._home_in_seq0), -1)
        back = await self.download(mission_type=mission_type)
        if len(back) != len(items):
            raise MissionProtocolError(
                MissionResult.ERROR, f"read back {len(back)} items, uploaded {len(items)}"
            )
        profile = self._ep.profile
        for a, b in zip(items, back, strict=True):
            diff = first_difference(a, b, profile)
            if diff is not None:
                raise MissionProtocolError(
                    MissionResult.ERROR,
                    f"item {a.seq} differs on read back in {diff} ({profile.name}): "
                    f"sent {a}, got {b}",
                )
        return dataclasses.replace(result, verified=True)

    # ---- download -----------------------------------------------------------------------
    async def download(
        self, *, mission_type: int = MAV_MISSION_TYPE_MISSION
    ) -> list[MissionItemInt]:
        """The vehicle's mission (ArduPilot: without the home item), seq 0..n-1."""
        ep, d = self._ep, self._ep.dialect
        ids = (MSG_MISSION_COUNT, MSG_MISSION_ITEM_INT, MSG_MISSION_ITEM, MSG_MISSION_ACK)
        async with self._lock, ep.expect(*ids) as inbox:
            ask = d.MAVLink_mission_request_list_message(
                ep.sysid, ep.target_component, mission_type
            )
            cmsg = await self._exchange(inbox, ask, mission_type, "MISSION_COUNT",
                                        lambda m: m.get_msgId() == MSG_MISSION_COUNT)  # fmt: skip
            count = cmsg.count
            items: list[MissionItemInt] = []
            for seq in range(count):
                req = d.MAVLink_mission_request_int_message(
                    ep.sysid, ep.target_component, seq, mission_type
                )
                m = await self._exchange(
                    inbox, req, mission_type, f"MISSION_ITEM_INT {seq}",
                    lambda m, s=seq: m.get_msgId() in (MSG_MISSION_ITEM_INT, MSG_MISSION_ITEM)
                    and m.seq == s,
                )  # fmt: skip
                items.append(_to_item(m))
            await ep.send(
                d.MAVLink_mission_ack_message(
                    ep.sysid, ep.target_component, MissionResult.ACCEPTED, mission_type
                )
            )
        if self._home_in_seq0 and items:
            items = [dataclasses.replace(it, seq=it.seq - 1) for it in items[1:]]
        return items

    async def _exchange(
        self, inbox: Any, ask: Any, mission_type: int, what: str, match: Any
    ) -> Any:
        """Send `ask` and wait for a message `match` accepts, resending on timeout."""
        ep, cfg = self._ep, self.config
        await ep.send(ask)
        tries = 0
        loop = asyncio.get_running_loop()
        deadline = loop.time() + cfg.item_timeout_s
        while True:
            try:
                msg, _t = await inbox.get(max(deadline - loop.time(), 0.0))
            except TimeoutError:
                tries += 1
                if tries > cfg.retries:
                    raise MissionProtocolError(
                        MissionResult.TIMEOUT, f"no {what} after {tries} tries"
                    ) from None
                await ep.send(ask)
                deadline = loop.time() + cfg.item_timeout_s
                continue
            if not self._for_us(msg, mission_type):
                continue
            if msg.get_msgId() == MSG_MISSION_ACK and msg.type != MissionResult.ACCEPTED:
                raise MissionProtocolError(msg.type, f"vehicle aborted while we waited for {what}")
            if match(msg):
                return msg

    # ---- clear --------------------------------------------------------------------------
    async def clear(self, *, mission_type: int = MAV_MISSION_TYPE_MISSION) -> None:
        ep, d = self._ep, self._ep.dialect
        async with self._lock, ep.expect(MSG_MISSION_ACK) as inbox:
            ask = d.MAVLink_mission_clear_all_message(ep.sysid, ep.target_component, mission_type)
            ack = await self._exchange(inbox, ask, mission_type, "MISSION_ACK", lambda m: True)
            if ack.type != MissionResult.ACCEPTED:
                raise MissionProtocolError(ack.type, "vehicle refused to clear the mission")


def _to_item(m: Any) -> MissionItemInt:
    """MISSION_ITEM_INT (or legacy float MISSION_ITEM) -> MissionItemInt."""
    if m.get_msgId() == MSG_MISSION_ITEM_INT:
        x, y = int(m.x), int(m.y)
    else:
        x, y = round(m.x * 1e7), round(m.y * 1e7)
    return MissionItemInt(
        seq=m.seq, frame=m.frame, command=m.command, current=m.current,
        autocontinue=m.autocontinue, param1=m.param1, param2=m.param2, param3=m.param3,
        param4=m.param4, x=x, y=y, z=m.z, mission_type=getattr(m, "mission_type", 0),
    )  # fmt: skip
