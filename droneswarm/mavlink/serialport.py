"""SerialLink: serial:///dev/X:BAUD on a POSIX tty, without pyserial.

The port is opened non-blocking in raw mode at BAUD (termios) and read with
`loop.add_reader`, so no thread and no blocking call sits in the event loop. A write the
port cannot take right now is dropped and counted (`tx_dropped`): MAVLink tolerates
loss, a stalled event loop it does not. A read error stops reading (logged).
"""

from __future__ import annotations

import asyncio
import logging
import os

from droneswarm.mavlink.errors import LinkError
from droneswarm.mavlink.link import TaskLink, wall_time_us

log = logging.getLogger(__name__)


class SerialLink(TaskLink):
    """serial: a POSIX tty in raw mode, non-blocking, read with loop.add_reader."""

    async def _start(self) -> None:
        import termios
        import tty

        u = self.url
        baud_const = getattr(termios, f"B{u.baud}", None)
        if baud_const is None:
            raise LinkError(f"{u.url}: baud rate {u.baud} is not supported by this system")
        try:
            fd = os.open(u.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"{u.url}: cannot open serial port: {exc}") from exc
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[4] = attrs[5] = baud_const
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise LinkError(f"{u.url}: not a serial port: {exc}") from exc
        self._fd = fd
        loop = asyncio.get_running_loop()
        loop.add_reader(fd, self._on_readable)
        self._writer = self._write
        self._start_heartbeat()

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            log.warning("%s: read failed: %s", self._name, exc)
            asyncio.get_running_loop().remove_reader(self._fd)
            return
        if data:
            self._receive(data, wall_time_us(), False)

    def _write(self, data: bytes, _target: int | None) -> None:
        try:
            os.write(self._fd, data)
        except BlockingIOError:
            self.tx_dropped += 1  # the port's buffer is full: MAVLink tolerates loss

    async def _stop(self) -> None:
        await super()._stop()
        if getattr(self, "_fd", None) is not None:
            asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
