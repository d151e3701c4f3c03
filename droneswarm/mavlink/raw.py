"""RawFrame: one MAVLink frame as it crossed a link, byte for byte.

The transport hands every frame it receives or sends to an optional tap
(`Callable[[RawFrame], None]`); the recorder writes them to the raw MCAP channel and
replay feeds them back into a link with `MavlinkLink.feed(data, time_us)`. Frames are
recorded before parsing, so bytes that fail to parse are kept too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

Direction = Literal["rx", "tx"]


@dataclass(slots=True)
class RawFrame:
    """time_us: link receive/send time (wall clock live, recorded time on replay).

    Not frozen: one is built per frame on the ingest hot path, and a frozen dataclass's
    __init__ costs three times as much. Treat it as read-only all the same.
    """

    time_us: int
    link: str  # the link's URL, e.g. "udpin://127.0.0.1:14541"
    direction: Direction
    data: bytes


RawTap = Callable[[RawFrame], None]

RawSink = Callable[[bytes, int], None]
"""sink(data, time_us): record one frame of a known link and direction; must not raise."""

RawSinks = Callable[[str, Direction], RawSink]
"""sinks(link, direction) -> the RawSink for that link and direction (a recorder's
`raw_sink`): the hot path's tap, with no RawFrame built per frame."""
