"""When the supervisor may start the next background merge: an interval and a duty cycle.

A background merge re-solves the whole robust pose-graph merge of the flight so far
(droneswarm.world.stream). Started again as soon as the last one is adopted, the merge
process never idles, whatever a merge costs: at 64 drones it held about 70% of a core of
the two this machine has, beside the event loop's 55-65%. `duty` bounds the share of wall
time the merges run: after a merge that took `span` (its start cut to the cut of the
version that adopted it), the next starts no sooner than span / duty after the last start,
and never sooner than `interval_s`. duty 1 is back to back (the rule before); a small
fleet's merges are short, so for it the interval decides. A loaded machine stretches the
spans and so backs off by itself.

The decision is taken live from receipt times and recorded with each version
(`VersionRecord.start_merge`), so a replay repeats it without consulting this rule.
"""

from __future__ import annotations

from dataclasses import dataclass

from droneswarm.errors import ConfigError


@dataclass(frozen=True)
class MergeBudget:
    """interval_s: the least time between two merge starts; duty in (0, 1]: the share of
    wall time merges may run (see the module docstring)."""

    interval_s: float
    duty: float = 1.0

    def __post_init__(self) -> None:
        if not self.interval_s > 0:
            raise ConfigError(f"merge interval must be > 0 s, got {self.interval_s}")
        if not 0.0 < self.duty <= 1.0:
            raise ConfigError(f"merge duty must be in (0, 1], got {self.duty}")

    def gap_us(self, last_span_us: int | None) -> int:
        """The least time from the last start to the next one: the interval, or the last
        merge's span stretched by the duty cycle when that is longer (int us)."""
        gap_us = int(round(self.interval_s * 1e6))
        if last_span_us is not None:
            if last_span_us < 0:
                raise ConfigError(f"a merge span cannot be negative, got {last_span_us} us")
            gap_us = max(gap_us, int(-(-last_span_us // self.duty)))
        return gap_us

    def due(self, cut_us: int, last_start_us: int | None, last_span_us: int | None) -> bool:
        """May a merge start at `cut_us`? (True before the first merge.)"""
        if last_start_us is None:
            return True
        return cut_us - last_start_us >= self.gap_us(last_span_us)
