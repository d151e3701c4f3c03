"""UdpLink: udpin (bind, reply to each vehicle's address) and udpout (talk to one address).

udpin learns the address of every sysid that sends to it and sends a message to the
address of its target_system (to all known addresses when the target is 0 or unknown),
as a MAVLink router does. Unsigned, a sysid is pinned to the first address it was heard
from (pinning.py): frames for it from another address are refused and reported, so a
spoofer never receives the vehicle's commands and its ACKs never complete one; the
re-pin rule (pinned address silent for `repin_after_s`) is reported too. Signed, the
signature is the authority: the sysid follows the address of its latest verified frame.
Each datagram is parsed as a boundary: MAVLink over UDP never splits a frame across
datagrams, so a truncated frame cannot swallow the next datagram.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from droneswarm.mavlink.errors import LinkError
from droneswarm.mavlink.link import TaskLink, wall_time_us
from droneswarm.mavlink.pinning import REPIN_AFTER_US, PeerPins

log = logging.getLogger(__name__)


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link._receive(data, wall_time_us(), True, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable, ...
        log.debug("%s: %s", self.link._name, exc)


class UdpLink(TaskLink):
    """udpin: bind and reply to each vehicle's address; udpout: talk to one address."""

    _transport: asyncio.DatagramTransport | None = None
    repin_after_s = REPIN_AFTER_US / 1e6

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self._peers: dict[int, Any] = {}
        self._addrs: list[Any] = []
        self._pins = PeerPins(round(self.repin_after_s * 1e6))

    async def _start(self) -> None:
        loop = asyncio.get_running_loop()
        u = self.url
        try:
            if u.scheme == "udpin":
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), local_addr=(u.host, u.port)
                )
            else:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), remote_addr=(u.host, u.port)
                )
        except OSError as exc:
            raise LinkError(f"{u.url}: cannot open UDP socket: {exc}") from exc
        self._transport = transport
        if u.scheme == "udpout":
            self._writer = lambda data, _target: transport.sendto(data)
        else:
            self._writer = self._send_udpin
        self._start_heartbeat()

    @property
    def local_port(self) -> int:
        assert self._transport is not None
        return int(self._transport.get_extra_info("sockname")[1])

    def _admit(self, sysid: int, addr: Any, time_us: int) -> bool:
        if not self.signing:
            verdict = self._pins.check(sysid, addr, time_us)
            if verdict == "spoofed":
                pinned = self._pins.peer(sysid)
                self._reject("spoofed_peer", sysid, f"from {addr}, pinned to {pinned}")
                return False
            if verdict == "repinned":
                old = self._peers.get(sysid)
                self._reject(
                    "repinned", sysid,
                    f"now at {addr}; {old} silent >= {self.repin_after_s:.1f} s",
                )  # fmt: skip
        self._learn_peer(sysid, addr)
        return True

    def _learn_peer(self, sysid: int, addr: Any) -> None:
        if self._peers.get(sysid) != addr:
            self._peers[sysid] = addr
            if addr not in self._addrs:
                self._addrs.append(addr)

    def _send_udpin(self, data: bytes, target: int | None) -> None:
        assert self._transport is not None
        addr = self._peers.get(target) if target else None
        if addr is not None:
            self._transport.sendto(data, addr)
        elif self._addrs:
            for a in self._addrs:
                self._transport.sendto(data, a)
        else:
            self.tx_dropped += 1

    async def _stop(self) -> None:
        await super()._stop()
        if self._transport is not None:
            self._transport.close()
