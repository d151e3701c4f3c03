"""A minimal raw-dialect ground station for the sitl tests (UDP, asyncio, no adapters)."""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from typing import Any, cast

from droneswarm.mavlink.dialect import load_dialect


class RawGcs(asyncio.DatagramProtocol):
    """Sends to one vehicle port; keeps every message received in a bounded queue."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None) -> None:
        self.m = load_dialect()
        self.mav = self.m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = self.m.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:  # as mavutil's setup_signing: 10 us ticks since 2015-01-01
            stamp = int((time.time() - 1_420_070_400) * 1e5)
            for mav in (self.mav, self.parser):
                mav.signing.secret_key = key
                mav.signing.timestamp = stamp
            self.mav.signing.sign_outgoing = True
        self.pending: deque[Any] = deque(maxlen=100_000)  # not yet taken by recv()
        self._arrived = asyncio.Event()
        self.transport: asyncio.DatagramTransport | None = None
        self.received: list[Any] = []

    @classmethod
    async def connect(cls, port: int, **kw: Any) -> RawGcs:
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(
            lambda: cls(**kw), remote_addr=("127.0.0.1", port)
        )
        return proto

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            self.received.append(msg)
            self.pending.append(msg)
        self._arrived.set()

    def error_received(self, exc: Exception) -> None:
        pass

    def send(self, msg: Any) -> None:
        assert self.transport is not None
        self.transport.sendto(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None
        self.transport.sendto(data)

    def heartbeat(self) -> None:
        self.send(self.m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))

    async def recv(
        self,
        mtype: str | tuple[str, ...],
        timeout_s: float = 5.0,
        where: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The oldest pending message of type mtype (matching `where`), or TimeoutError.

        Messages that do not match stay pending for later calls.
        """
        types = (mtype,) if isinstance(mtype, str) else mtype

        async def _get() -> Any:
            while True:
                for msg in self.pending:
                    if msg.get_type() in types and (where is None or where(msg)):
                        self.pending.remove(msg)
                        return msg
                self._arrived.clear()
                await self._arrived.wait()

        return await asyncio.wait_for(_get(), timeout_s)

    async def upload_mission(
        self, items: list[Any], target: int = 1, lose_request_of: int | None = None
    ) -> Any:
        """Upload MISSION_ITEM_INT messages (answering MISSION_REQUEST_INT); the MISSION_ACK.

        lose_request_of: ignore the first request for that seq, as if it had been lost.
        """
        self.send(self.m.MAVLink_mission_count_message(target, 1, len(items), 0))
        skipped = False
        while True:
            msg = await self.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), timeout_s=3.0)
            if msg.get_type() == "MISSION_ACK":
                return msg
            if msg.seq == lose_request_of and not skipped:
                skipped = True
                continue
            self.send(items[msg.seq])

    def drain(self) -> None:
        self.pending.clear()

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
