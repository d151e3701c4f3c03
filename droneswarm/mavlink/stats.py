"""LinkStats: what a link has seen, counted, so that nothing is dropped silently.

Counters only grow. `frames` counts frames decoded into messages; everything else that
arrived is in one of the error counters. `per_sysid` counts decoded frames by source
system; `queue_drops` counts messages a full subscription could not take. The security
counters (signing and pinning) are also kept per claimed sysid by security.py.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(slots=True)
class LinkStats:
    bytes_rx: int = 0
    bytes_tx: int = 0
    frames: int = 0  # decoded, delivered to the router
    frames_tx: int = 0
    crc_errors: int = 0  # a frame start whose CRC failed (corruption, truncation, noise)
    bad_frames: int = 0  # header/flags/payload that cannot be a MAVLink frame
    unknown_ids: int = 0  # CRC unknowable: message id not in the dialect
    skipped_bytes: int = 0  # bytes discarded while looking for a frame start
    truncated: int = 0  # a datagram ended inside a frame
    unsigned_dropped: int = 0  # signing on: frame without signature
    bad_signature_dropped: int = 0  # signing on: signature does not match (another key, forged)
    replayed_dropped: int = 0  # signing on: timestamp not newer than its stream's, or too old
    clock_ahead_dropped: int = 0  # signing on: correctly signed, clock too far ahead of ours
    spoofed_dropped: int = 0  # unsigned udpin: a pinned sysid from another peer address
    repinned: int = 0  # unsigned udpin: a sysid moved to a new peer by the re-pin rule
    queue_drops: int = 0  # a bounded subscription was full
    unrouted: int = 0  # decoded frames from a sysid no listener follows
    per_sysid: dict[int, int] = field(default_factory=dict)

    def snapshot(self) -> LinkStats:
        """A copy that later traffic does not change."""
        copy = LinkStats(**{k: getattr(self, k) for k in self.__slots__ if k != "per_sysid"})
        copy.per_sysid = dict(self.per_sysid)
        return copy

    @property
    def errors(self) -> int:
        return self.crc_errors + self.bad_frames + self.truncated

    @property
    def security_dropped(self) -> int:
        """Frames refused by signing or pinning."""
        return (
            self.unsigned_dropped + self.bad_signature_dropped + self.replayed_dropped
            + self.clock_ahead_dropped + self.spoofed_dropped
        )  # fmt: skip
