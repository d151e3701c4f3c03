"""A minimal raw-dialect ground station for the sitl tests (UDP, asyncio, no adapters)."""

from __future__ import annotations

import asyncio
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
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = 1
        self.queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=100_000)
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
            if not self.queue.full():
                self.queue.put_nowait(msg)

    def error_received(self, exc: Exception) -> None:
        pass

    def send(self, msg: Any) -> None:
        assert self.transport is not None
        self.transport.sendto(msg.pack(self.mav))

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None
        self.transport.sendto(data)

    def heartbeat(self) -> None:
        self.send(self.m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))

    async def recv(
        self, mtype: str, timeout_s: float = 5.0, where: Callable[[Any], bool] | None = None
    ) -> Any:
        """The next message of type mtype (matching `where`), or TimeoutError."""

        async def _get() -> Any:
            while True:
                msg = await self.queue.get()
                if msg.get_type() == mtype and (where is None or where(msg)):
                    return msg

        return await asyncio.wait_for(_get(), timeout_s)

    def drain(self) -> None:
        while not self.queue.empty():
            self.queue.get_nowait()

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
