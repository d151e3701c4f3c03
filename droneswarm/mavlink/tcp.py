"""TcpLink: tcpout, a MAVLink stream over TCP (ArduPilot SITL serves 5760 + 10*i).

The first connection must succeed (a wrong URL fails loudly with LinkError); after that
a lost connection is retried with back-off up to `reconnect_max_s`, and frames sent
meanwhile are counted in `tx_dropped`. TCP is a stream: frames may span reads.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

from droneswarm.mavlink.errors import LinkError
from droneswarm.mavlink.link import TaskLink, wall_time_us

log = logging.getLogger(__name__)


class TcpLink(TaskLink):
    """tcpout: connect, read chunks, reconnect with back-off if the server goes away."""

    connect_timeout_s = 5.0
    reconnect_max_s = 5.0

    async def _start(self) -> None:
        self._stream: asyncio.StreamWriter | None = None
        self._connected = asyncio.Event()
        await self._connect()  # the first connection must work: a wrong URL fails loudly
        self._spawn(self._reader_loop(), "tcp reader")
        self._start_heartbeat()

    async def _connect(self) -> asyncio.StreamReader:
        u = self.url
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                reader, writer = await asyncio.open_connection(u.host, u.port)
        except (OSError, TimeoutError) as exc:
            raise LinkError(f"{u.url}: cannot connect: {exc or 'timeout'}") from exc
        self._reader = reader
        self._stream = writer
        self._writer = lambda data, _t: writer.write(data)
        self._connected.set()
        return reader

    async def _reader_loop(self) -> None:
        backoff = 0.2
        while True:
            try:
                data = await self._reader.read(65536)
            except OSError:
                data = b""
            if data:
                backoff = 0.2
                self._receive(data, wall_time_us(), False)
                continue
            log.warning("%s: connection lost, reconnecting", self._name)
            self._writer = None
            self._connected.clear()
            if self._stream is not None:
                self._stream.close()
                with contextlib.suppress(OSError):
                    await self._stream.wait_closed()
                self._stream = None
            while True:
                await asyncio.sleep(backoff)
                try:
                    await self._connect()
                    break
                except LinkError:
                    backoff = min(backoff * 2, self.reconnect_max_s)

    async def _drain(self) -> None:
        if self._stream is not None:
            with contextlib.suppress(OSError):
                await self._stream.drain()

    async def _stop(self) -> None:
        await super()._stop()
        if self._stream is not None:
            self._stream.close()
            with contextlib.suppress(OSError):
                await self._stream.wait_closed()
