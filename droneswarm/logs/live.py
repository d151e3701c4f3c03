"""LiveServer: the flight log's decoded channels, live, over the Foxglove WebSocket protocol.

Foxglove (app or web) connects to `ws://127.0.0.1:<port>` and shows the same topics,
schemas and messages as the MCAP file being written: the server is the recorder's
mirror (`FlightRecorder(..., mirror=live.publish)`), fed from the recorder's writer
thread as each batch is written, so the event loop pays nothing for it and the live
view and the file cannot disagree. The raw MAVLink channels are not served (bytes no
panel shows). The protocol and its server are the foxglove-sdk package's.

Only loopback addresses are accepted: the live view has no authentication, so it is
never exposed on a network interface (use an SSH tunnel to view it from elsewhere).

    async with LiveServer(port=8765) as live:
        async with FlightRecorder(run_dir, config=cfg, mirror=live.publish) as rec:
            ...
"""

from __future__ import annotations

import asyncio
import ipaddress
import threading
from types import TracebackType
from typing import Any

from droneswarm.logs.errors import LiveError
from droneswarm.logs.schemas import ENCODING_JSON, SCHEMA_ENCODING, schema_bytes

DEFAULT_PORT = 8765


def check_loopback(host: str) -> None:
    """LiveError unless host is a loopback address (127.0.0.0/8, ::1) or 'localhost'."""
    if host == "localhost":
        return
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise LiveError(f"live view host {host!r} is not a loopback address: the live view "
                        "has no authentication and serves 127.0.0.1 only")


class LiveServer:
    """A Foxglove WebSocket server on a loopback address; `publish` mirrors a channel.

    port=0 picks a free port (read `port` after entering). An async context manager:
    entering starts the server, leaving stops it and closes its channels. `publish` may
    be called from any thread."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 name: str = "droneswarm") -> None:
        check_loopback(host)
        if not 0 <= port <= 65535:
            raise LiveError(f"live view port {port} is not in 0..65535")
        self.host, self.name = host, name
        self._want_port = port
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.published = 0  # messages handed to the server

    @property
    def port(self) -> int:
        if self._server is None:
            raise LiveError("the live server is not running")
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    async def __aenter__(self) -> LiveServer:
        await asyncio.to_thread(self._start)
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await asyncio.to_thread(self._stop)

    def _start(self) -> None:
        try:
            import foxglove
        except ImportError as exc:  # pragma: no cover (a declared dependency)
            raise LiveError("the live view needs the foxglove-sdk package") from exc
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=self.name, host=self.host,
                                                 port=self._want_port, context=self._context)
        except Exception as exc:  # the SDK raises its own errors for a port in use
            raise LiveError(f"cannot serve the live view on {self.host}:{self._want_port}: "
                            f"{exc}") from exc

    def _stop(self) -> None:
        with self._lock:
            channels, self._channels = list(self._channels.values()), {}
            server, self._server = self._server, None
        for ch in channels:
            ch.close()
        if server is not None:
            server.stop()

    def publish(self, topic: str, schema_name: str, log_time_ns: int, data: bytes) -> None:
        """Serve one JSON message (the bytes the log holds) on `topic` with the log's
        schema. A no-op once the server has stopped."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channel(topic, schema_name)
            if ch is None:
                return
        ch.log(data, log_time=log_time_ns)
        self.published += 1

    def _channel(self, topic: str, schema_name: str) -> Any:
        import foxglove

        with self._lock:
            if self._server is None:
                return None
            ch = self._channels.get(topic)
            if ch is None:
                schema = foxglove.Schema(name=schema_name, encoding=SCHEMA_ENCODING,
                                         data=schema_bytes(schema_name))
                ch = foxglove.Channel(topic, schema=schema, message_encoding=ENCODING_JSON,
                                      context=self._context)
                self._channels[topic] = ch
            return ch
