"""A scripted MAVLink vehicle on a loopback UDP socket, for the droneswarm.mavlink tests.

It packs with pymavlink (the droneswarm dialect), binds 127.0.0.1:0 and replies to every
address that has sent it a datagram. It can host several sysids behind one socket (a
router), drop frames with a seeded probability both ways, stop answering (`dead`), sign
with a key, and runs a small command and mission server whose answers a test scripts.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from droneswarm.mavlink import modes
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.signing import setup_signing

D = load_dialect()


@dataclass
class VehicleSim:
    sysid: int
    autopilot: int = modes.MAV_AUTOPILOT_PX4
    boot_unix_us: int = field(default_factory=lambda: time.time_ns() // 1000)
    armed: bool = False
    custom_mode: int = modes.px4_custom_mode(modes.PX4_MAIN_AUTO, modes.PX4_SUB_AUTO_LOITER)
    mission: list[MissionItemInt] = field(default_factory=list)
    # command id -> list of results to answer, in order (last one repeats); None: ignore
    command_script: dict[int, list[int | None]] = field(default_factory=dict)
    commands_seen: list[Any] = field(default_factory=list)
    use_legacy_request: bool = False
    mission_reject: int | None = None  # MAV_MISSION_RESULT to answer MISSION_COUNT with
    # an item out of sequence is NACKed with INVALID_SEQUENCE; "idle" also drops the transfer
    strict_sequence: str | None = None  # None | "continue" | "idle"
    sequence_nacks: int = 0
    drop_request_once: int | None = None  # lose our first MISSION_REQUEST for this seq
    heartbeats: bool = True
    dead: bool = False
    x_m: float = 0.0
    streaming: bool = True  # False: only HEARTBEAT until asked (ArduPilot)
    data_stream_requests: list[Any] = field(default_factory=list)


class FakeVehicle(asyncio.DatagramProtocol):
    """`async with FakeVehicle([1, 2]) as fv:` then connect to f"udpout://127.0.0.1:{fv.port}"."""

    def __init__(
        self,
        sysids: list[int] | None = None,
        *,
        autopilot: int = modes.MAV_AUTOPILOT_PX4,
        hb_period_s: float = 0.1,
        telemetry_period_s: float = 0.02,
        loss: float = 0.0,
        seed: int = 1,
        signing_key: bytes | None = None,
    ) -> None:
        self.vehicles = {s: VehicleSim(s, autopilot=autopilot) for s in (sysids or [1])}
        self.hb_period_s = hb_period_s
        self.telemetry_period_s = telemetry_period_s
        self.loss = loss
        self.rng = random.Random(seed)
        self.signing_key = signing_key
        self.mavs: dict[int, Any] = {}
        for s in self.vehicles:
            mav = D.MAVLink(None, srcSystem=s, srcComponent=1)
            mav.robust_parsing = True
            if signing_key is not None:
                setup_signing(mav, signing_key)
            self.mavs[s] = mav
        self.rx = D.MAVLink(None)
        self.rx.robust_parsing = True
        if signing_key is not None:
            setup_signing(self.rx, signing_key)
        self.peers: list[Any] = []
        self.transport: asyncio.DatagramTransport | None = None
        self.received: list[Any] = []
        self.extra_frames: list[bytes] = []  # injected raw bytes, sent before the next telemetry
        self.on_message: Callable[[Any], None] | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._upload: dict[int, dict[str, Any]] = {}

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    @property
    def url(self) -> str:
        return f"udpout://127.0.0.1:{self.port}"

    async def __aenter__(self) -> FakeVehicle:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=("127.0.0.1", 0)
        )
        self._tasks.append(asyncio.create_task(self._heartbeat_loop()))
        self._tasks.append(asyncio.create_task(self._telemetry_loop()))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        assert self.transport is not None
        self.transport.close()

    # ---- sending ------------------------------------------------------------------------
    def send(self, sysid: int, msg: Any, *, lossy: bool = True) -> None:
        v = self.vehicles[sysid]
        if v.dead or self.transport is None:
            return
        mav = self.mavs[sysid]
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        if lossy and self.loss and self.rng.random() < self.loss:
            return
        self.send_raw(data)

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None
        for p in self.peers:
            self.transport.sendto(data, p)

    def boot_ms(self, v: VehicleSim) -> int:
        return (time.time_ns() // 1000 - v.boot_unix_us) // 1000

    async def _heartbeat_loop(self) -> None:
        while True:
            for v in self.vehicles.values():
                if v.heartbeats:
                    base = modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                        modes.MAV_MODE_FLAG_SAFETY_ARMED if v.armed else 0
                    )
                    hb = D.MAVLink_heartbeat_message(2, v.autopilot, base, v.custom_mode, 4, 3)
                    self.send(v.sysid, hb)
            await asyncio.sleep(self.hb_period_s)

    async def _telemetry_loop(self) -> None:
        while True:
            for data in self.extra_frames:
                self.send_raw(data)
            self.extra_frames.clear()
            for v in self.vehicles.values():
                if not v.streaming:
                    continue
                ms = self.boot_ms(v)
                v.x_m = ms / 1000.0  # flies north at 1 m/s
                self.send(v.sysid, D.MAVLink_local_position_ned_message(ms, v.x_m, 0, -10, 1, 0, 0))
                self.send(v.sysid, D.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0))
                self.send(v.sysid, D.MAVLink_system_time_message(v.boot_unix_us + ms * 1000, ms))
            await asyncio.sleep(self.telemetry_period_s)

    # ---- receiving ----------------------------------------------------------------------
    def datagram_received(self, data: bytes, addr: Any) -> None:
        if addr not in self.peers:
            self.peers.append(addr)
        msgs = self.rx.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            if self.loss and self.rng.random() < self.loss:
                continue
            self.received.append(m)
            if self.on_message is not None:
                self.on_message(m)
            target = getattr(m, "target_system", None)
            for v in self.vehicles.values():
                if v.dead or (target not in (None, 0, v.sysid)):
                    continue
                self._handle(v, m)

    def _handle(self, v: VehicleSim, m: Any) -> None:
        t = m.get_type()
        if t == "REQUEST_DATA_STREAM":
            v.data_stream_requests.append(m)
            v.streaming = True
        elif t == "COMMAND_LONG":
            v.commands_seen.append(m)
            script = v.command_script.get(m.command)
            if script is None:
                results: list[int | None] = [0]
            else:
                results = script
            idx = min(
                len([c for c in v.commands_seen if c.command == m.command]) - 1, len(results) - 1
            )
            res = results[idx]
            if m.command == 176 and res == 0:  # DO_SET_MODE
                if v.autopilot == modes.MAV_AUTOPILOT_ARDUPILOTMEGA:
                    v.custom_mode = int(m.param2)
                else:
                    v.custom_mode = modes.px4_custom_mode(int(m.param2), int(m.param3))
            if m.command == 400 and res == 0:
                v.armed = m.param1 == 1
            if m.command == 512 and res == 0 and int(m.param1) == 242:  # REQUEST_MESSAGE home
                home = (470000000, 80000000, 400000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                self.send(v.sysid, D.MAVLink_home_position_message(*home))
            if res is None:
                return
            if res == 5:  # IN_PROGRESS at 0 s and 0.15 s, then ACCEPTED at 0.3 s
                loop = asyncio.get_running_loop()
                for delay, result, pct in ((0.0, 5, 50), (0.15, 5, 75), (0.3, 0, 100)):
                    ack = D.MAVLink_command_ack_message(m.command, result, pct, 0, 255, 190)
                    loop.call_later(delay, self.send, v.sysid, ack)
                return
            self.send(v.sysid, D.MAVLink_command_ack_message(m.command, res, 0, 0, 255, 190))
        elif t == "MISSION_COUNT":
            if v.mission_reject is not None:
                self.send(v.sysid, D.MAVLink_mission_ack_message(255, 190, v.mission_reject, 0))
                return
            self._upload[v.sysid] = {"count": m.count, "items": {}}
            if m.count == 0:
                v.mission = []
                self.send(v.sysid, D.MAVLink_mission_ack_message(255, 190, 0, 0))
            else:
                self._request(v, 0)
        elif t == "MISSION_ITEM_INT":
            up = self._upload.get(v.sysid)
            if up is None:
                if v.mission and m.seq == len(v.mission) - 1:  # repeated last item: re-ack
                    self.send(v.sysid, D.MAVLink_mission_ack_message(255, 190, 0, 0))
                return
            nxt_expected = next((i for i in range(up["count"]) if i not in up["items"]), None)
            if v.strict_sequence and m.seq != nxt_expected:
                v.sequence_nacks += 1
                self.send(v.sysid, D.MAVLink_mission_ack_message(255, 190, 13, 0))
                if v.strict_sequence == "idle":
                    timer = up.get("timer")
                    if timer is not None:
                        timer.cancel()
                    del self._upload[v.sysid]
                return
            up["items"][m.seq] = MissionItemInt(
                m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                m.param3, m.param4, m.x, m.y, m.z, m.mission_type,
            )  # fmt: skip
            nxt = next((i for i in range(up["count"]) if i not in up["items"]), None)
            if nxt is None:
                v.mission = [up["items"][i] for i in range(up["count"])]
                del self._upload[v.sysid]
                self.send(v.sysid, D.MAVLink_mission_ack_message(255, 190, 0, 0))
            else:
                self._request(v, nxt)
        elif t == "MISSION_REQUEST_LIST":
            self.send(v.sysid, D.MAVLink_mission_count_message(255, 190, len(v.mission), 0))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if 0 <= m.seq < len(v.mission):
                it = v.mission[m.seq]
                self.send(
                    v.sysid,
                    D.MAVLink_mission_item_int_message(
                        255, 190, it.seq, it.frame, it.command, it.current, it.autocontinue,
                        it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                        it.mission_type,
                    ),
                )  # fmt: skip
        elif t == "MISSION_CLEAR_ALL":
            v.mission = []
            self.send(v.sysid, D.MAVLink_mission_ack_message(255, 190, 0, 0))

    def _request(self, v: VehicleSim, seq: int) -> None:
        if v.drop_request_once == seq:
            v.drop_request_once = None
            self._arm_rerequest(v, seq)
            return
        if v.use_legacy_request:
            self.send(v.sysid, D.MAVLink_mission_request_message(255, 190, seq, 0))
        else:
            self.send(v.sysid, D.MAVLink_mission_request_int_message(255, 190, seq, 0))
        self._arm_rerequest(v, seq)

    def _arm_rerequest(self, v: VehicleSim, seq: int) -> None:
        """A real vehicle re-requests on its own timeout too."""
        up = self._upload.get(v.sysid)
        if up is not None:
            handle = up.get("timer")
            if handle is not None:
                handle.cancel()
            up["timer"] = asyncio.get_running_loop().call_later(
                0.25, lambda: self._rerequest(v, seq)
            )

    def _rerequest(self, v: VehicleSim, seq: int) -> None:
        up = self._upload.get(v.sysid)
        if up is not None and seq not in up["items"]:
            self._request(v, seq)


def target_relative(
    sysid_boot_unix_us: int, boot_ms: int, x: float, y: float, z: float, *, tag_id: int = 7
) -> Any:
    """A TARGET_RELATIVE in BODY_FRD with identity q_sensor, time-stamped in UNIX time."""
    return D.MAVLink_target_relative_message(
        sysid_boot_unix_us + boot_ms * 1000, tag_id, D.TARGET_OBS_FRAME_BODY_FRD, x, y, z,
        [0.1, 0.1, 0.2], 0.0, [1, 0, 0, 0], [1, 0, 0, 0], D.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
    )  # fmt: skip


__all__ = ["D", "FakeVehicle", "VehicleSim", "math", "target_relative"]
