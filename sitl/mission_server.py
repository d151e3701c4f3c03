"""The vehicle side of the MAVLink mission protocol (upload, download, clear).

Upload: MISSION_COUNT -> the vehicle asks for each item with MISSION_REQUEST_INT (never
the legacy MISSION_REQUEST: MAVSDK NACKs that) -> MISSION_ITEM_INT -> MISSION_ACK. A
request that goes unanswered is re-sent after REQUEST_TIMEOUT_S of wall time (the client
is on wall time, not sim time), up to MAX_RETRIES, then the upload is cancelled.
Duplicated or out-of-order items are answered by re-requesting the expected seq; an item
arriving after the upload completed gets the final ACK again (its ACK may have been lost).
Download is stateless: MISSION_REQUEST_LIST -> MISSION_COUNT, then any
MISSION_REQUEST_INT / MISSION_REQUEST seq -> that item. Missions of each mission_type
(mission, fence, rally) are stored apart; only type 0 is flown.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

REQUEST_TIMEOUT_S = 0.4
MAX_RETRIES = 10
MAX_ITEMS = 2000

GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}  # GLOBAL(_INT), RELATIVE_ALT(_INT), TERRAIN_ALT(_INT)
LOCAL_FRAMES = {1, 7}  # LOCAL_NED, LOCAL_OFFSET_NED (x, y in metres * 1e4)
NAV_COMMANDS = {16, 17, 19, 20, 21, 22}  # WAYPOINT, LOITER_UNLIM, LOITER_TIME, RTL, LAND, TAKEOFF
NAV_DELAY = 93  # wait param1 seconds where the vehicle is (MAVSDK's loiter_time_s)


def command_supported(command: int) -> bool:
    """NAV commands the executor flies; DO_* / camera / gimbal items are accepted as no-ops."""
    return (
        command in NAV_COMMANDS
        or command == NAV_DELAY
        or 176 <= command <= 252
        or 1000 <= command <= 1100
        or (2000 <= command <= 2600)
    )


def frame_supported(frame: int, command: int) -> bool:
    if command in NAV_COMMANDS:
        return frame in GLOBAL_FRAMES or frame in LOCAL_FRAMES or (command == 20 and frame == 2)
    return True


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[Any] = field(default_factory=list)
    retries: int = 0


class MissionServer:
    """Mission storage + protocol state for one vehicle.

    `send(msg)` sends a dialect message; `on_change(mission_type)` is called when a new
    mission was stored or cleared.
    """

    def __init__(
        self,
        dialect: Any,
        send: Callable[[Any], None],
        on_change: Callable[[int], None],
    ) -> None:
        self._m = dialect
        self._send = send
        self._on_change = on_change
        self.missions: dict[int, list[Any]] = {0: [], 1: [], 2: []}
        self._upload: _Upload | None = None
        self._last_done: tuple[tuple[int, int], int, int] | None = None
        self._timer: asyncio.TimerHandle | None = None
        self.uploads_done = 0
        self.uploads_failed = 0
        self.current_seq = 0

    # --- messages in --------------------------------------------------------------------

    def handle(self, msg: Any) -> bool:
        """Handle a mission-protocol message; False if it is not one."""
        t = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if t == "MISSION_COUNT":
            self._on_count(partner, msg.count, getattr(msg, "mission_type", 0))
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(partner, msg, t == "MISSION_ITEM")
        elif t == "MISSION_REQUEST_LIST":
            mt = getattr(msg, "mission_type", 0)
            items = self.missions.get(mt, [])
            self._send(self._m.MAVLink_mission_count_message(*partner, len(items), mt))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(
                partner, msg.seq, getattr(msg, "mission_type", 0), t == "MISSION_REQUEST"
            )
        elif t == "MISSION_CLEAR_ALL":
            mt = getattr(msg, "mission_type", 0)
            for k in self.missions if mt == 255 else [mt]:
                if k in self.missions:
                    self.missions[k] = []
                    self._on_change(k)
            self._ack(partner, self._m.MAV_MISSION_ACCEPTED, mt)
        elif t == "MISSION_ACK":
            pass  # the end of a download; nothing to do
        else:
            return False
        return True

    def _ack(self, partner: tuple[int, int], result: int, mission_type: int) -> None:
        self._send(self._m.MAVLink_mission_ack_message(*partner, result, mission_type))

    def _on_count(self, partner: tuple[int, int], count: int, mission_type: int) -> None:
        self._cancel_timer()
        if mission_type not in self.missions:
            self._ack(partner, self._m.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if count > MAX_ITEMS:
            self._ack(partner, self._m.MAV_MISSION_NO_SPACE, mission_type)
            return
        if count == 0:
            self._upload = None
            self.missions[mission_type] = []
            self._on_change(mission_type)
            self._ack(partner, self._m.MAV_MISSION_ACCEPTED, mission_type)
            return
        self._upload = _Upload(partner, mission_type, count)
        self._last_done = None
        self._request_next()

    def _on_item(self, partner: tuple[int, int], msg: Any, legacy: bool) -> None:
        up = self._upload
        mt = getattr(msg, "mission_type", 0)
        if up is None or up.partner != partner or up.mission_type != mt:
            if self._last_done == (partner, mt, msg.seq + 1):
                self._ack(partner, self._m.MAV_MISSION_ACCEPTED, mt)  # our ACK was lost
            return
        if msg.seq != len(up.items):
            self._request_next()  # duplicate or skipped: ask for the one we need
            return
        item = self._to_int_item(msg) if legacy else msg
        if not command_supported(item.command):
            self._fail(self._m.MAV_MISSION_UNSUPPORTED)
            return
        if not frame_supported(item.frame, item.command):
            self._fail(self._m.MAV_MISSION_UNSUPPORTED_FRAME)
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_next()
            return
        self._cancel_timer()
        self.missions[mt] = up.items
        self._upload = None
        self._last_done = (partner, mt, up.count)
        self.uploads_done += 1
        self._on_change(mt)
        self._ack(partner, self._m.MAV_MISSION_ACCEPTED, mt)

    def _fail(self, result: int) -> None:
        up = self._upload
        assert up is not None
        self._cancel_timer()
        self._upload = None
        self.uploads_failed += 1
        self._ack(up.partner, result, up.mission_type)

    def _request_next(self) -> None:
        up = self._upload
        if up is None:
            return
        seq = len(up.items)
        self._send(self._m.MAVLink_mission_request_int_message(*up.partner, seq, up.mission_type))
        self._cancel_timer()
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        self._timer = loop.call_later(REQUEST_TIMEOUT_S, self._on_timeout)

    def _on_timeout(self) -> None:
        self._timer = None
        up = self._upload
        if up is None:
            return
        up.retries += 1
        if up.retries > MAX_RETRIES:
            self._fail(self._m.MAV_MISSION_OPERATION_CANCELLED)
            return
        self._request_next()

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def close(self) -> None:
        self._cancel_timer()

    def _on_request(self, partner: tuple[int, int], seq: int, mt: int, legacy: bool) -> None:
        items = self.missions.get(mt)
        if items is None or not 0 <= seq < len(items):
            self._ack(partner, self._m.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = items[seq]
        current = int(mt == 0 and seq == self.current_seq)
        # the legacy MISSION_ITEM carries the same fields with float x, y
        if legacy:
            build = self._m.MAVLink_mission_item_message
            x, y = _int_to_float_xy(it.frame, it.x, it.y)
        else:
            build = self._m.MAVLink_mission_item_int_message
            x, y = it.x, it.y
        self._send(build(*partner, seq, it.frame, it.command, current, it.autocontinue,
                         it.param1, it.param2, it.param3, it.param4, x, y, it.z, mt))

    def _to_int_item(self, msg: Any) -> Any:
        if msg.frame in LOCAL_FRAMES:
            x, y = round(msg.x * 1e4), round(msg.y * 1e4)
        elif msg.frame in GLOBAL_FRAMES:
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            x, y = (round(v) if math.isfinite(v) else 0 for v in (msg.x, msg.y))
        return self._m.MAVLink_mission_item_int_message(
            msg.target_system,
            msg.target_component,
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            x,
            y,
            msg.z,
            getattr(msg, "mission_type", 0),
        )


def _int_to_float_xy(frame: int, x: int, y: int) -> tuple[float, float]:
    if frame in LOCAL_FRAMES:
        return x / 1e4, y / 1e4
    if frame in GLOBAL_FRAMES:
        return x / 1e7, y / 1e7
    return float(x), float(y)
