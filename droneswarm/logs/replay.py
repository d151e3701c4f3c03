"""replay_frames(): feed a recorded run's raw MAVLink back into the transport.

The source is a droneswarm MCAP log (its `/mavlink/raw/rx/...` channels) or a .tlog.
Received frames go, with their recorded times, to `link.feed(data, time_us, boundary=...)`
of the link recorded under the same name (a mapping link name -> link; boundary=True for
UDP links, whose recorded chunks are datagrams), or to any callable taking the RawFrame. Sent
frames (tx) are not fed back: the replayed supervisor sends its own.

start_s / end_s select a part of the flight in seconds from the log's start (its first
message; for a .tlog its first record), validated against the log's duration; start_us /
end_us are the same in absolute log time.

rate=None replays as fast as the consumer goes, handing control to the event loop every
`yield_every` frames (consumers' queues must hold that many events: replay must not
drop what live did not); rate=R paces by recorded time at R times real time. The file
is read in a worker thread in batches, so the event loop never blocks on disk.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from droneswarm.logs.errors import LogError
from droneswarm.logs.reader import FlightLog, seconds_range
from droneswarm.logs.tlog import read_tlog, tlog_link_name
from droneswarm.mavlink.raw import RawFrame

_BATCH = 4096


class Feedable(Protocol):
    """A MavlinkLink's receive entry point (droneswarm.mavlink.transport)."""

    def feed(self, data: bytes, time_us: int, *, boundary: bool = False) -> object: ...


def is_datagram_link(link: str) -> bool:
    """Frames recorded on a UDP link were whole datagrams: fed back with boundary=True,
    as the live link parsed them."""
    return link.startswith(("udpin:", "udpout:", "udp:"))


FeedTarget = Callable[[RawFrame], object] | Mapping[str, Feedable]


@dataclass
class ReplayStats:
    frames: int = 0
    bytes: int = 0
    skipped_tx: int = 0
    unrouted: int = 0  # rx frames of links missing from the mapping
    beyond_cut: int = 0  # rx frames after max_frames_per_link (received after the final build)
    per_link: dict[str, int] = field(default_factory=dict)
    first_us: int | None = None  # earliest and latest recorded time fed
    last_us: int | None = None
    wall_s: float = 0.0
    problems: list[LogError] = field(default_factory=list)

    @property
    def recorded_s(self) -> float:
        if self.first_us is None or self.last_us is None:
            return 0.0
        return (self.last_us - self.first_us) / 1e6

    @property
    def speedup(self) -> float:
        """Recorded time over wall time (inf if instantaneous)."""
        return self.recorded_s / self.wall_s if self.wall_s > 0 else float("inf")

    def __str__(self) -> str:
        s = (f"replayed {self.frames} frames ({self.bytes} bytes) from {len(self.per_link)} "
             f"links: {self.recorded_s:.1f} s of flight in {self.wall_s:.2f} s "
             f"({self.speedup:.0f}x real time)")
        if self.skipped_tx or self.unrouted:
            s += f"; {self.skipped_tx} sent frames skipped, {self.unrouted} unrouted"
        for p in self.problems:
            s += f"\nproblem: {p}"
        return s


def _frames(source: FlightLog | Path, start_us: int | None, end_us: int | None,
            start_s: float | None, end_s: float | None,
            problems: list[LogError]) -> tuple[Iterator[RawFrame], FlightLog | None, bool]:
    """(frames, the FlightLog read if any, whether this call opened it)."""
    if isinstance(source, FlightLog):
        if start_s is not None or end_s is not None:
            start_us, end_us = source.time_range_us(start_s, end_s)
        return source.raw_frames(start_us, end_us), source, False
    path = Path(source)
    if path.suffix.lower() == ".tlog":
        frames = list(read_tlog(path, problems))
        if start_s is not None or end_s is not None:
            times = [f.time_us for f in frames]
            start_us, end_us = seconds_range(path, min(times), max(times), start_s, end_s)
        it = (f for f in frames if (start_us is None or f.time_us >= start_us)
              and (end_us is None or f.time_us < end_us))
        return it, None, False
    log = FlightLog(path)
    try:
        if start_s is not None or end_s is not None:
            start_us, end_us = log.time_range_us(start_s, end_s)
    except BaseException:
        log.close()
        raise
    return log.raw_frames(start_us, end_us), log, True


def check_range(source: FlightLog | Path | str, start_s: float | None,
                end_s: float | None) -> tuple[int | None, int | None]:
    """Validate start_s / end_s (seconds from the log's start) against `source` before a
    replay writes anything: (start_us, end_us), or LogError naming what is wrong."""
    if start_s is None and end_s is None:
        return None, None
    frames, flog, owned = _frames(source if isinstance(source, FlightLog) else Path(source),
                                  None, None, start_s, end_s, [])
    try:
        if flog is not None:
            return flog.time_range_us(start_s, end_s)
        return None, None  # a .tlog: _frames validated it
    finally:
        if owned and flog is not None:
            flog.close()


def recorded_links(source: FlightLog | Path | str) -> list[str]:
    """The link names a replay feeds (keys of the mapping replay_frames takes): the
    recorded links of an MCAP log, or `tlog://<file name>` for a .tlog."""
    if isinstance(source, FlightLog):
        return source.links()
    path = Path(source)
    if path.suffix.lower() == ".tlog":
        return [tlog_link_name(path)]
    with FlightLog(path) as log:
        return log.links()


async def replay_frames(
    log: FlightLog | Path | str,
    feed: FeedTarget,
    *,
    rate: float | None = None,
    start_us: int | None = None,
    end_us: int | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    yield_every: int = 32,
    max_frames_per_link: Mapping[str, int] | None = None,
) -> ReplayStats:
    """Feed recorded rx frames to `feed`; return what was replayed. See the module doc.

    max_frames_per_link: feed at most this many rx frames of each named link (the cut a
    live run recorded when it built its final world model); other links are not limited.
    """
    if rate is not None and not rate > 0:
        raise LogError(Path(str(log)) if not isinstance(log, FlightLog) else log.path,
                       f"replay rate must be > 0, got {rate}")
    stats = ReplayStats()
    source = log if isinstance(log, FlightLog) else Path(log)
    frames, flog, owned = await asyncio.to_thread(_frames, source, start_us, end_us,
                                                  start_s, end_s, stats.problems)
    per_link: Counter[str] = Counter()
    call: Callable[[RawFrame], object] | None = None if isinstance(feed, Mapping) else feed
    links = feed if isinstance(feed, Mapping) else {}
    t0_wall = time.perf_counter()
    t_start = 0
    since_yield = 0
    try:
        while True:
            batch = await asyncio.to_thread(lambda: list(itertools.islice(frames, _BATCH)))
            if not batch:
                break
            for fr in batch:
                if fr.direction != "rx":
                    stats.skipped_tx += 1
                    continue
                if (max_frames_per_link is not None and fr.link in max_frames_per_link
                        and per_link[fr.link] >= max_frames_per_link[fr.link]):
                    stats.beyond_cut += 1
                    continue
                if stats.first_us is None:
                    stats.first_us = t_start = fr.time_us
                stats.first_us = min(stats.first_us, fr.time_us)
                stats.last_us = max(stats.last_us or fr.time_us, fr.time_us)
                if rate is not None:
                    due_s = (fr.time_us - t_start) / 1e6 / rate
                    delay_s = due_s - (time.perf_counter() - t0_wall)
                    if delay_s > 0:
                        await asyncio.sleep(delay_s)
                        since_yield = 0
                if call is not None:
                    call(fr)
                else:
                    link = links.get(fr.link)
                    if link is None:
                        stats.unrouted += 1
                        continue
                    link.feed(fr.data, fr.time_us, boundary=is_datagram_link(fr.link))
                stats.frames += 1
                stats.bytes += len(fr.data)
                per_link[fr.link] += 1
                since_yield += 1
                if since_yield >= yield_every:
                    since_yield = 0
                    await asyncio.sleep(0)
    finally:
        if flog is not None:
            stats.problems.extend(flog.problems)  # includes damage found while reading
            if owned:
                flog.close()
        stats.wall_s = time.perf_counter() - t0_wall
        stats.per_link = dict(per_link)
    return stats
