"""LinkHealth: is a vehicle's link up? Decided from HEARTBEAT times on the link's clock.

The link is down once `timeout_us` of link time has passed since the last HEARTBEAT, and
up again at the next one; each change is reported once through `on_change(up, reason,
now_us)`. The clock is `link.now_us()`: wall time on live links, recorded time on replay,
so a replayed log loses and regains a vehicle exactly where the recording did.
"""

from __future__ import annotations

from collections.abc import Callable

ChangeCallback = Callable[[bool, str, int], None]


class LinkHealth:
    def __init__(self, timeout_us: int, on_change: ChangeCallback) -> None:
        if timeout_us <= 0:
            raise ValueError(f"timeout_us must be positive, got {timeout_us}")
        self.timeout_us = timeout_us
        self._on_change = on_change
        self.up = False
        self.last_heartbeat_us: int | None = None
        self.losses = 0
        self.recoveries = 0

    def heartbeat(self, now_us: int) -> None:
        was_down = not self.up
        self.last_heartbeat_us = now_us
        if was_down:
            self.up = True
            if self.losses:
                self.recoveries += 1
                self._on_change(True, "heartbeat resumed", now_us)
            else:
                self._on_change(True, "first heartbeat", now_us)

    def tick(self, now_us: int) -> None:
        last = self.last_heartbeat_us
        if self.up and last is not None and now_us - last > self.timeout_us:
            self.up = False
            self.losses += 1
            gap_s = (now_us - last) / 1e6
            self._on_change(False, f"no heartbeat for {gap_s:.1f} s", now_us)
