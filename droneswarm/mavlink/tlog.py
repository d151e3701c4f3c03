"""TlogLink: replay a MAVLink .tlog file; `iter_tlog` reads its records.

A .tlog is a sequence of records: an 8-byte big-endian time stamp in microseconds, then
one MAVLink frame. The link's clock (`now_us()`) follows those stamps.
"""

from __future__ import annotations

import asyncio
import logging
import struct
from collections.abc import Iterator

from droneswarm.mavlink.errors import LinkError
from droneswarm.mavlink.link import TaskLink

log = logging.getLogger(__name__)

TLOG_STAMP = struct.Struct(">Q")


class TlogLink(TaskLink):
    """tlog: replay a .tlog file (8-byte big-endian time_us, then one frame).

    Opening reads the file and lists the vehicles in it (`sysids_in_file`, from HEARTBEAT
    headers) without replaying anything, so adapters can be attached first; `play()`
    starts the replay, as fast as consumers take it (one frame per event-loop turn), and
    `wait_eof()` plays if needed and returns at the end. now_us() follows the file.
    """

    async def _start(self) -> None:
        try:
            self._data = await asyncio.to_thread(_read_file, self.url.path)
        except OSError as exc:
            raise LinkError(f"{self.url.url}: cannot read tlog: {exc}") from exc
        self.eof = asyncio.Event()
        self.sysids_in_file = _heartbeat_sysids(self._data)
        self._playing = False

    def play(self) -> None:
        if not self._playing:
            self._playing = True
            self._spawn(self._replay(), "tlog replay")

    async def _replay(self) -> None:
        for time_us, frame in iter_tlog(self._data):
            self.feed(frame, time_us)
            await asyncio.sleep(0)  # let consumers run: bounded queues, no drops on replay
        self.eof.set()

    async def wait_eof(self) -> None:
        self.play()
        await self.eof.wait()


def _heartbeat_sysids(data: bytes) -> set[int]:
    """Sysids of autopilot HEARTBEATs in a .tlog, read from frame headers (no decoding)."""
    out: set[int] = set()
    for _t, f in iter_tlog(data):
        if f[0] == 0xFD and len(f) >= 10 and f[7] == f[8] == f[9] == 0 and f[6] == 1:
            out.add(f[5])
        elif f[0] == 0xFE and len(f) >= 6 and f[5] == 0 and f[4] == 1:
            out.add(f[3])
    return out


def _read_file(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def iter_tlog(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(time_us, frame bytes) records of a .tlog: each frame is preceded by its time stamp.

    A frame's length is read from its header (v1 or v2, signed or not); a record that
    does not start with a MAVLink magic after its stamp ends the iteration.
    """
    pos, n = 0, len(data)
    while pos + 9 <= n:
        (time_us,) = TLOG_STAMP.unpack_from(data, pos)
        p = pos + 8
        magic = data[p]
        if magic == 0xFD and p + 3 <= n:
            size = data[p + 1] + (25 if data[p + 2] & 1 else 12)
        elif magic == 0xFE and p + 2 <= n:
            size = data[p + 1] + 8
        else:
            log.warning("tlog: no MAVLink frame at byte %d; stopping", p)
            return
        yield time_us, data[p : p + size]
        pos = p + size
