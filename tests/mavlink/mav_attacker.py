"""Attack tools for the security tests: raw UDP peers on loopback and frame forgers.

`Peer` is a bare datagram socket on 127.0.0.1 that sends whatever bytes a test gives it
and keeps what it receives (to check that a spoofer is never sent a command). `signed`
packs a message signed with a key at a chosen timestamp; `forged` packs one whose
signature is wrong (another key, or random bytes) at any timestamp.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Callable
from typing import Any, cast

from mav_fake_vehicle import D

EPOCH_2015_US = 1_420_070_400_000_000


def ticks_now(offset_s: float = 0.0) -> int:
    """The signing clock (10 us ticks since 2015) now, plus offset_s."""
    return (time.time_ns() // 1000 - EPOCH_2015_US) // 10 + round(offset_s * 100_000)


def signed(
    msg: Any, key: bytes, timestamp: int, *, sysid: int = 1, compid: int = 1, link_id: int = 0,
    seq: int = 0,
) -> bytes:  # fmt: skip
    """msg packed as (sysid, compid), signed with key at exactly this timestamp."""
    mav = D.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq % 256
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return bytes(msg.pack(mav))


def forged(
    msg: Any, timestamp: int, *, rng: random.Random, sysid: int = 1, compid: int = 1,
    link_id: int = 0,
) -> bytes:  # fmt: skip
    """A frame with a valid CRC and a signature block that no key produced."""
    data = bytearray(signed(msg, bytes(32), timestamp, sysid=sysid, compid=compid,
                            link_id=link_id))  # fmt: skip
    data[-6:] = rng.randbytes(6)
    return bytes(data)


def heartbeat() -> Any:
    return D.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3)


def position(i: int) -> Any:
    return D.MAVLink_local_position_ned_message(i, float(i), 0.0, -10.0, 1.0, 0.0, 0.0)


class Peer(asyncio.DatagramProtocol):
    """`async with Peer() as p:` a socket on 127.0.0.1; `p.sendto(data, port)`."""

    def __init__(self, on_message: Callable[[Peer, Any, Any], None] | None = None) -> None:
        self.transport: asyncio.DatagramTransport | None = None
        self.received: list[Any] = []  # decoded messages, in order
        self.parser = D.MAVLink(None)
        self.parser.robust_parsing = True
        self.on_message = on_message
        self.watchers: list[Callable[[], None]] = []  # called on every datagram

    async def __aenter__(self) -> Peer:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self.transport is not None:
            self.transport.close()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    @property
    def addr(self) -> tuple[str, int]:
        assert self.transport is not None
        host, port = self.transport.get_extra_info("sockname")[:2]
        return str(host), int(port)

    def sendto(self, data: bytes, port: int) -> None:
        assert self.transport is not None
        self.transport.sendto(data, ("127.0.0.1", port))

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self.received.append(m)
            if self.on_message is not None:
                self.on_message(self, m, addr)
        for w in self.watchers:
            w()

    def error_received(self, exc: Exception) -> None:
        pass


async def eventually(
    cond: Callable[[], bool], *sources: Any, timeout_s: float = 5.0
) -> None:
    """Wait until cond() holds, checked again whenever a source (a MavlinkLink or a Peer)
    has handled input; TimeoutError after timeout_s."""
    changed = asyncio.Event()
    removers = []
    for src in sources:
        if isinstance(src, Peer):
            src.watchers.append(changed.set)
            removers.append(lambda s=src: s.watchers.remove(changed.set))
        else:
            removers.append(src.on_received(changed.set))
    try:
        async with asyncio.timeout(timeout_s):
            while not cond():
                changed.clear()
                await changed.wait()
    finally:
        for r in removers:
            r()


async def send_all(peer: Peer, frames: list[bytes], port: int, link: Any, batch: int = 50) -> None:
    """Send frames to port in batches, each batch waited for until the link has read it,
    so no datagram is lost to a full socket buffer."""
    done = link.stats.bytes_rx
    for k in range(0, len(frames), batch):
        chunk = frames[k : k + batch]
        for f in chunk:
            peer.sendto(f, port)
        done += sum(map(len, chunk))
        target = done
        await eventually(lambda t=target: link.stats.bytes_rx >= t, link)
