"""SecurityLedger: every frame refused for a security reason, counted per reason and sysid.

Reasons (LinkStats field in brackets): unsigned [unsigned_dropped], bad_signature
[bad_signature_dropped], replayed [replayed_dropped], clock_ahead [clock_ahead_dropped],
spoofed_peer [spoofed_dropped], crc [crc_errors], truncated [truncated]; and repinned
[repinned], a sysid that moved to a new peer address by the pinning rule (pinning.py).
The sysid is the one the frame claims in its header: unauthenticated for refused frames,
but it is the vehicle the frame tried to speak for.

Counts are exact. SecurityEvents are coalesced so that a flood cannot push a drone's
telemetry out of its subscribers' queues: per (sysid, reason) the first refusal is
reported at once, then at most one event per `event_period_us` of link time, each with
the running count; a count not yet reported goes out with the first input after its
period (`flush`, called by the link as its clock moves), so the last event of a burst
carries its final count.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import get_args

from droneswarm.mavlink.events import SecurityEvent, SecurityReason
from droneswarm.mavlink.stats import LinkStats

log = logging.getLogger(__name__)

REASONS: tuple[str, ...] = get_args(SecurityReason)
STAT_FIELD: dict[str, str] = {
    "unsigned": "unsigned_dropped",
    "bad_signature": "bad_signature_dropped",
    "replayed": "replayed_dropped",
    "clock_ahead": "clock_ahead_dropped",
    "spoofed_peer": "spoofed_dropped",
    "crc": "crc_errors",
    "truncated": "truncated",
    "repinned": "repinned",
}
EVENT_PERIOD_US = 1_000_000
_LOG_FIRST = 5  # warnings per reason per link, then debug

SecurityListener = Callable[[SecurityEvent], None]


class SecurityLedger:
    """Counts refusals, emits coalesced SecurityEvents to per-sysid and catch-all listeners."""

    def __init__(self, stats: LinkStats, link_name: str, event_period_us: int = EVENT_PERIOD_US):
        self._stats = stats
        self._name = link_name
        self._period = event_period_us
        self.counts: dict[int, dict[str, int]] = {}  # sysid -> reason -> count
        self._last_emit: dict[tuple[int, str], int] = {}
        self._pending: dict[tuple[int, str], str] = {}  # unreported counts -> last detail
        self._logged: dict[str, int] = {}
        self.listeners: dict[int | None, list[SecurityListener]] = {}

    def record(
        self, reason: str, sysid: int, time_us: int, detail: str, *, count_stat: bool = True
    ) -> None:
        """One refusal (or re-pin). count_stat=False: the LinkStats field is already counted."""
        if count_stat:
            f = STAT_FIELD[reason]
            setattr(self._stats, f, getattr(self._stats, f) + 1)
        per = self.counts.get(sysid)
        if per is None:
            per = self.counts[sysid] = {}
        n = per[reason] = per.get(reason, 0) + 1
        self._log(reason, sysid, detail)
        key = (sysid, reason)
        last = self._last_emit.get(key)
        if last is not None and 0 <= time_us - last < self._period:
            self._pending[key] = detail
            return
        self._emit(key, time_us, n, detail)

    def flush(self, time_us: int) -> None:
        """Report the counts held back whose period has passed (see the module docstring)."""
        if not self._pending:
            return
        for key, detail in list(self._pending.items()):
            last = self._last_emit.get(key, time_us)
            if not 0 <= time_us - last < self._period:
                self._emit(key, time_us, self.counts[key[0]][key[1]], detail)

    def _emit(self, key: tuple[int, str], time_us: int, n: int, detail: str) -> None:
        self._pending.pop(key, None)
        self._last_emit[key] = time_us
        if not self.listeners:
            return
        sysid, reason = key
        ev = SecurityEvent(sysid, time_us, reason, n, detail, self._name)  # type: ignore[arg-type]
        for lst in (self.listeners.get(sysid), self.listeners.get(None)):
            for cb in lst or ():
                try:
                    cb(ev)
                except Exception:
                    log.exception("%s: security listener failed", self._name)

    def of(self, sysid: int) -> dict[str, int]:
        """A copy of the counts for one claimed sysid (reasons never seen are absent)."""
        return dict(self.counts.get(sysid, {}))

    def _log(self, reason: str, sysid: int, detail: str) -> None:
        seen = self._logged.get(reason, 0) + 1
        self._logged[reason] = seen
        kind = STAT_FIELD[reason]
        if seen > _LOG_FIRST:
            return log.debug("%s: %s (sysid %d): %s", self._name, kind, sysid, detail)
        more = " (further ones at debug level)" if seen == _LOG_FIRST else ""
        log.warning("%s: %s (sysid %d): %s%s", self._name, kind, sysid, detail, more)
