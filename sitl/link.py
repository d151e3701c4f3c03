"""A vehicle's UDP endpoint and the link faults between it and its ground stations.

Port layout (like PX4 SITL's API link): the vehicle with sysid i binds
127.0.0.1:(base_port + i) and sends every frame to each peer address it has heard a
datagram from in the last PEER_TIMEOUT_S seconds of wall time. A ground station connects
with `udpout://127.0.0.1:PORT`; its own heartbeats make it known.

Faults (per vehicle, from the scenario's `link`): each frame sent is lost with
loss_pct, duplicated with duplicate_pct, delayed by delay_ms +- jitter_ms of *sim* time,
and with reorder_pct held back a little longer so later frames overtake it. Received
frames are lost with uplink_loss_pct and delayed by uplink_delay_ms (both default to the
downlink values). Delays are in sim time, so a paused or stepped fleet delays
consistently: the physics loop releases (or handles) a frame when its due time comes.
`dead` (a test hook) makes the endpoint drop everything both ways, as a vehicle that
stopped answering would. SharedSocket puts several vehicles behind one port (one link,
many sysids), as a MAVLink router in front of a real fleet does.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from sitl.scenario import Link

PEER_TIMEOUT_S = 30.0
_REORDER_EXTRA_US = 60_000


@dataclass
class LinkStats:
    tx_frames: int = 0  # frames the vehicle handed to the link
    tx_lost: int = 0
    tx_duplicated: int = 0
    tx_sent: int = 0  # datagrams actually written (per peer)
    rx_datagrams: int = 0
    rx_lost: int = 0
    rx_dead: int = 0  # dropped because the link is dead
    peers_seen: set[tuple[str, int]] = field(default_factory=set)


class FaultyPipe:
    """Applies loss, duplication, delay and reordering to a stream of frames (sim time)."""

    def __init__(
        self,
        loss_pct: float,
        rng: np.random.Generator,
        duplicate_pct: float = 0.0,
        reorder_pct: float = 0.0,
        delay_ms: float = 0.0,
        jitter_ms: float = 0.0,
    ) -> None:
        self._loss = loss_pct / 100.0
        self._dup = duplicate_pct / 100.0
        self._reorder = reorder_pct / 100.0
        self._delay_us = delay_ms * 1000.0
        self._jitter_us = jitter_ms * 1000.0
        self._rng = rng
        self._heap: list[tuple[int, int, bytes]] = []
        self._counter = itertools.count()
        self.lost = 0
        self.duplicated = 0

    @property
    def immediate(self) -> bool:
        return self._delay_us == 0.0 and self._jitter_us == 0.0 and self._reorder == 0.0

    def push(self, data: bytes, now_us: int) -> list[bytes]:
        """Offer one frame; returns the frames to deliver right now (0, 1 or 2)."""
        if self._loss and self._rng.random() < self._loss:
            self.lost += 1
            return []
        copies = 1
        if self._dup and self._rng.random() < self._dup:
            copies = 2
            self.duplicated += 1
        if self.immediate:
            return [data] * copies
        for _ in range(copies):
            delay = self._delay_us
            if self._jitter_us:
                delay += self._rng.uniform(-self._jitter_us, self._jitter_us)
            if self._reorder and self._rng.random() < self._reorder:
                delay += _REORDER_EXTRA_US
            due = now_us + max(0, int(delay))
            heapq.heappush(self._heap, (due, next(self._counter), data))
        return []

    def due(self, now_us: int) -> list[bytes]:
        """Frames whose delay has elapsed by sim time now_us, in release order."""
        out: list[bytes] = []
        while self._heap and self._heap[0][0] <= now_us:
            out.append(heapq.heappop(self._heap)[2])
        return out


def make_pipes(spec: Link, rng_tx: np.random.Generator, rng_rx: np.random.Generator):
    """(tx pipe, rx pipe) for a vehicle's link spec."""
    up = spec.loss_pct if spec.uplink_loss_pct is None else spec.uplink_loss_pct
    up_delay = spec.delay_ms if spec.uplink_delay_ms is None else spec.uplink_delay_ms
    tx = FaultyPipe(
        spec.loss_pct, rng_tx, spec.duplicate_pct, spec.reorder_pct, spec.delay_ms, spec.jitter_ms
    )
    rx = FaultyPipe(up, rng_rx, delay_ms=up_delay, jitter_ms=spec.jitter_ms if up_delay else 0.0)
    return tx, rx


class VehicleEndpoint(asyncio.DatagramProtocol):
    """The UDP socket of one vehicle: learns peers, applies faults, hands bytes on."""

    def __init__(
        self,
        on_bytes: Callable[[bytes], None],
        tx: FaultyPipe,
        rx: FaultyPipe,
        clock_us: Callable[[], int],
    ) -> None:
        self._on_bytes = on_bytes
        self._tx = tx
        self._rx = rx
        self._clock_us = clock_us
        self._transport: asyncio.DatagramTransport | None = None
        self._peers: dict[tuple[str, int], float] = {}
        self.stats = LinkStats()
        self.dead = False
        self.port = 0
        self._next_prune = 0.0

    # asyncio.DatagramProtocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.DatagramTransport, transport)
        self.port = transport.get_extra_info("sockname")[1]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.stats.rx_datagrams += 1
        if self.dead:
            self.stats.rx_dead += 1
            return
        self._peers[addr] = time.monotonic()
        self.stats.peers_seen.add(addr)
        for frame in self._rx.push(data, self._clock_us()):
            self._on_bytes(frame)
        self.stats.rx_lost = self._rx.lost

    def error_received(self, exc: Exception) -> None:
        pass  # ICMP port unreachable from a peer that went away: expected with UDP

    def connection_lost(self, exc: Exception | None) -> None:
        self._transport = None

    # sending
    @property
    def peers(self) -> list[tuple[str, int]]:
        return list(self._peers)

    def add_fixed_peer(self, addr: tuple[str, int]) -> None:
        """Send to addr from now on whether or not it is ever heard (PX4's GCS link)."""
        self._peers[addr] = math.inf

    def send(self, frame: bytes) -> None:
        """Send one packed MAVLink frame to every live peer, through the faults."""
        if self.dead:
            return
        self.stats.tx_frames += 1
        for out in self._tx.push(frame, self._clock_us()):
            self._write(out)
        self.stats.tx_lost = self._tx.lost
        self.stats.tx_duplicated = self._tx.duplicated

    def flush(self, now_us: int) -> None:
        """Release delayed frames that are due, both ways (the physics loop, every step)."""
        for out in self._tx.due(now_us):
            if not self.dead:
                self._write(out)
        for frame in self._rx.due(now_us):
            if not self.dead:
                self._on_bytes(frame)

    def _write(self, data: bytes) -> None:
        if self._transport is None:
            return
        now = time.monotonic()
        if now >= self._next_prune:
            self._next_prune = now + 1.0
            for a in [a for a, t in self._peers.items() if now - t > PEER_TIMEOUT_S]:
                del self._peers[a]
        for addr in self._peers:
            self._transport.sendto(data, addr)
            self.stats.tx_sent += 1

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


class SharedSocket(asyncio.DatagramProtocol):
    """One UDP socket in front of several vehicles, as a MAVLink router would be.

    Every datagram in goes to every vehicle (each drops what is addressed to another
    sysid); every vehicle sends through this one socket to the peers it has heard.
    """

    def __init__(self, endpoints: list[VehicleEndpoint]) -> None:
        self._endpoints = endpoints

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        for ep in self._endpoints:
            ep.connection_made(transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        for ep in self._endpoints:
            ep.datagram_received(data, addr)

    def error_received(self, exc: Exception) -> None:
        pass

    def connection_lost(self, exc: Exception | None) -> None:
        for ep in self._endpoints:
            ep.connection_lost(exc)
