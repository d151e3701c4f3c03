"""PeerPins: on an unsigned link, each sysid belongs to the peer address it was first heard from.

Why: without signing, anyone who can send a datagram to a udpin port can claim any sysid.
A router that learnt "sysid -> last address heard from" would then send the vehicle's
commands to the spoofer, and the spoofer's COMMAND_ACK would complete them. With pins, a
frame for a pinned sysid from another address is refused (counted, reported, never
routed, never delivered, so it cannot complete a pending command).

Re-pin rule (a vehicle that really moved, e.g. a router restart): a frame from a new
address takes the sysid over only when the pinned address has sent nothing for that sysid
for `repin_after_us` of link time; the take-over is reported. An attacker can use the same
rule against a vehicle that has gone silent: that is the limit of unsigned links.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from typing import Literal

PinVerdict = Literal["ok", "new", "repinned", "spoofed"]
REPIN_AFTER_US = 5_000_000  # pinned peer silent this long: a new address may take over


@dataclass(slots=True)
class Pin:
    peer: Hashable
    last_us: int


class PeerPins:
    """sysid -> pinned peer; see the module docstring. `check` also refreshes the pin."""

    def __init__(self, repin_after_us: int = REPIN_AFTER_US) -> None:
        self.repin_after_us = repin_after_us
        self._pins: dict[int, Pin] = {}

    def check(self, sysid: int, peer: Hashable, now_us: int) -> PinVerdict:
        pin = self._pins.get(sysid)
        if pin is None:
            self._pins[sysid] = Pin(peer, now_us)
            return "new"
        if pin.peer == peer:
            if now_us > pin.last_us:
                pin.last_us = now_us
            return "ok"
        if now_us - pin.last_us >= self.repin_after_us:
            self._pins[sysid] = Pin(peer, now_us)
            return "repinned"
        return "spoofed"

    def peer(self, sysid: int) -> Hashable | None:
        pin = self._pins.get(sysid)
        return None if pin is None else pin.peer

    def silent_us(self, sysid: int, now_us: int) -> int | None:
        pin = self._pins.get(sysid)
        return None if pin is None else now_us - pin.last_us
