"""FlightLog: read a droneswarm MCAP log by channel and time, even a truncated or damaged one.

A complete file is read through its summary (chunk indexes, statistics); a file without
one (a run killed mid-write) by a linear scan of its complete records. Damage is reported
in `problems` (LogError, each naming the file and byte offset) and everything else is
still read: a corrupt chunk is skipped, a channel with an encoding this reader cannot
decode is skipped (asking for it by topic raises). `strict=True` raises the first problem.
Not MCAP at all, or written by a newer format version: LogError at open.

Messages come in log-time order (ties in file order), merging chunks that overlap in time.

One clock: every log time is receipt time in Unix microseconds, so the log's start is
its earliest message. Times given to `world_at`, `time_range_us` (and replay's
--start/--end) are seconds from that start, checked against the log's duration.
"""

from __future__ import annotations

import bisect
import heapq
import json
import math
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.records import Channel, Message, Schema

from droneswarm.logs.errors import LogError
from droneswarm.logs.scan import (
    ChunkRef,
    FileLayout,
    check_magic,
    linear_scan,
    read_chunk,
    read_chunk_for,
    read_summary,
)
from droneswarm.logs.schemas import (
    ENCODING_JSON,
    ENCODING_RAW,
    FORMAT_VERSION,
    META_CONFIG,
    META_DRONESWARM,
    TOPIC_WORLD,
)
from droneswarm.logs.worldcodec import world_from_json
from droneswarm.mavlink.raw import RawFrame
from droneswarm.world import WorldModel

DECODABLE = (ENCODING_JSON, ENCODING_RAW)
UNIX_2001_NS = 978_307_200_000_000_000  # log times before this are not on the Unix clock


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    metadata: dict[str, str]
    message_count: int  # from the summary, or counted by reading (incomplete files)

    @property
    def decodable(self) -> bool:
        return self.message_encoding in DECODABLE


@dataclass(frozen=True)
class LogMessage:
    """One message. decoded: dict for JSON channels, RawFrame for mavlink-raw."""

    topic: str
    channel_id: int
    log_time_ns: int
    data: bytes
    decoded: Any

    @property
    def time_us(self) -> int:
        return self.log_time_ns // 1000


def to_time_us(path: Path, first_us: int, last_us: int, t_s: float, what: str) -> int:
    """first_us + t_s seconds; LogError unless t_s is finite and in 0..duration."""
    if isinstance(t_s, bool) or not isinstance(t_s, int | float) or not math.isfinite(t_s):
        raise LogError(path, f"{what} must be a finite number of seconds, got {t_s!r}")
    duration_s = (last_us - first_us) / 1e6
    if t_s < 0 or t_s > duration_s:
        raise LogError(path, f"{what} {t_s} s is outside the log (0 to {duration_s:.3f} s "
                       "from its start)")
    return first_us + round(t_s * 1e6)


def seconds_range(path: Path, first_us: int, last_us: int, start_s: float | None,
                  end_s: float | None) -> tuple[int | None, int | None]:
    """(start_us, end_us) of [start_s, end_s) seconds after first_us, validated; an end at
    the log's last message includes it (end_us None)."""
    start = None if start_s is None else to_time_us(path, first_us, last_us, start_s, "start")
    end = None if end_s is None else to_time_us(path, first_us, last_us, end_s, "end")
    if start is not None and end is not None and end <= start:
        raise LogError(path, f"end {end_s} s is not after start {start_s} s")
    if end is not None and end >= last_us:
        end = None  # up to the end: the last message is included
    return start, end


class FlightLog:
    """A flight log opened for reading. Use as a context manager, or call close()."""

    def __init__(self, path: Path | str, *, strict: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
        try:
            self._f: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 (closed by close())
        except OSError as e:
            raise LogError(self.path, f"cannot open: {e.strerror}") from e
        try:
            check_magic(self.path, self._f)
            lay = read_summary(self.path, self._f)
            self.layout: FileLayout = lay if lay is not None else linear_scan(self.path, self._f)
            self.problems: list[LogError] = list(self.layout.problems)
            self._check_version()
            for ch in self.layout.channels.values():
                if ch.message_encoding not in DECODABLE:
                    self._problem(LogError(
                        self.path, f"channel {ch.topic!r} has encoding "
                        f"{ch.message_encoding!r} (schema {self._schema_name(ch)!r}) that this "
                        "reader cannot decode; its messages are skipped"))
            if self.strict and self.problems:
                raise self.problems[0]
        except BaseException:
            self._f.close()
            raise
        self._world_index: tuple[list[int], list[WorldModel]] | None = None
        self._counted: dict[int, int] | None = None
        self._span: tuple[int, int] | None = None
        self._span_known = False
        self.off_clock_messages: int | None = None  # known after verify()

    # ----- lifetime -----

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # ----- what is in it -----

    @property
    def complete(self) -> bool:
        """True when the file has its summary (the recording finished cleanly)."""
        return self.layout.complete

    def metadata(self) -> dict[str, dict[str, str]]:
        return {k: dict(v) for k, v in self.layout.metadata.items()}

    def config(self) -> dict[str, Any]:
        """The effective configuration the run was recorded with ({} if absent)."""
        text = self.layout.metadata.get(META_CONFIG, {}).get("json")
        return json.loads(text) if text else {}

    def attachments(self) -> dict[str, bytes]:
        return {k: bytes(a.data) for k, a in self.layout.attachments.items()}

    def channels(self) -> list[ChannelInfo]:
        """Every channel with its message count: the summary's for a complete, undamaged
        file; otherwise counted from the messages that can be read."""
        counts = self.message_counts()
        return [ChannelInfo(ch.id, ch.topic, ch.message_encoding, self._schema_name(ch),
                            dict(ch.metadata), counts.get(ch.id, 0))
                for ch in sorted(self.layout.channels.values(), key=lambda c: c.id)]

    def message_counts(self) -> dict[int, int]:
        """Channel id -> messages readable (one pass over the file unless it is complete)."""
        if self.layout.message_counts is not None and not self.problems:
            return dict(self.layout.message_counts)
        if self._counted is None:
            self._counted = self._count()
        return dict(self._counted)

    def _count(self) -> dict[int, int]:
        counts: Counter[int] = Counter()
        on: list[int] = []  # log times on the Unix clock
        off: list[int] = []  # vehicle time given as log time (older droneswarm versions)
        msgs = [m for ref in self.layout.chunks for m in self._chunk_messages(ref)]
        for m in [*msgs, *(m for m, _ in self.layout.loose)]:
            counts[m.channel_id] += 1
            (on if m.log_time >= UNIX_2001_NS else off).append(m.log_time)
        times = on or off  # the span of the flight: what is on the clock, if anything is
        self._span = (min(times) // 1000, max(times) // 1000) if times else None
        self._span_known = True
        self.off_clock_messages = len(off)
        return dict(counts)

    def verify(self) -> list[LogError]:
        """Read every chunk (CRCs checked) and count the messages; return all problems.
        A complete file is otherwise trusted from its summary without reading chunks."""
        if self._counted is None:
            self._counted = self._count()
        return list(self.problems)

    @property
    def damaged(self) -> bool:
        """True if any damage has been found (truncation, corrupt records or chunks)."""
        return bool(self.problems)

    # ----- time -----

    @property
    def span_us(self) -> tuple[int, int] | None:
        """(first, last) log time in us of the readable messages; None if there are none.
        Messages logged at vehicle time (before 2001: older droneswarm versions) are left
        out when others are on the Unix clock, so an old log's span is its flight's."""
        if not self._span_known:
            starts = [c.start_ns for c in self.layout.chunks]
            if (self.layout.complete and not self.problems and starts
                    and min(starts) >= UNIX_2001_NS):
                ends = [c.end_ns for c in self.layout.chunks]
                loose = [m.log_time for m, _ in self.layout.loose]
                self._span = (min(starts + loose) // 1000, max(ends + loose) // 1000)
                self._span_known = True
            else:  # damaged, or messages off the clock (an older log): read them
                self._counted = self._count()
        return self._span

    @property
    def start_us(self) -> int | None:
        return None if self.span_us is None else self.span_us[0]

    @property
    def end_us(self) -> int | None:
        return None if self.span_us is None else self.span_us[1]

    @property
    def duration_s(self) -> float:
        span = self.span_us
        return 0.0 if span is None else (span[1] - span[0]) / 1e6

    def to_time_us(self, t_s: float, what: str = "time") -> int:
        """Seconds from the log's start -> log time in us. LogError unless
        0 <= t_s <= duration (and finite), naming `what`."""
        span = self.span_us
        if span is None:
            raise LogError(self.path, f"{what} {t_s} s: the log has no messages")
        return to_time_us(self.path, span[0], span[1], t_s, what)

    def time_range_us(self, start_s: float | None = None,
                      end_s: float | None = None) -> tuple[int | None, int | None]:
        """(start_us, end_us) for messages/raw_frames from seconds after the log's start,
        validated (each in the log, start before end)."""
        span = self.span_us
        if span is None:
            raise LogError(self.path, "the log has no messages to select from")
        return seconds_range(self.path, span[0], span[1], start_s, end_s)

    def links(self) -> list[str]:
        """Names (URLs) of the links whose received frames were recorded, for replay."""
        return sorted({c.metadata.get("link", c.topic) for c in self.layout.channels.values()
                       if c.message_encoding == ENCODING_RAW
                       and c.metadata.get("direction") == "rx"})

    # ----- messages -----

    def messages(self, topics: Iterable[str] | None = None, start_us: int | None = None,
                 end_us: int | None = None) -> Iterator[LogMessage]:
        """Decoded messages in log-time order; start_us <= time_us < end_us when given."""
        want = None if topics is None else set(topics)
        if want is not None:
            for ch in self.layout.channels.values():
                if ch.topic in want and ch.message_encoding not in DECODABLE:
                    raise LogError(self.path, f"channel {ch.topic!r} has encoding "
                                   f"{ch.message_encoding!r} that this reader cannot decode")
        start_ns = None if start_us is None else start_us * 1000
        end_ns = None if end_us is None else end_us * 1000
        only = None if want is None else frozenset(want)
        for msg, ch, offset in self._raw_messages(start_ns, end_ns, only):
            if ch.message_encoding not in DECODABLE or (want is not None and ch.topic not in want):
                continue
            decoded = self._decode(msg, ch, offset)
            if decoded is not None:
                yield LogMessage(ch.topic, ch.id, msg.log_time, msg.data, decoded)

    def raw_frames(self, start_us: int | None = None,
                   end_us: int | None = None) -> Iterator[RawFrame]:
        """Every recorded MAVLink frame (rx and tx, all links), for replay, in the order the
        transport handed them to the recorder (file order), which is the order live
        processing saw them, even if the wall clock stepped back during the run.
        start_us <= time_us < end_us when given."""
        start_ns = None if start_us is None else start_us * 1000
        end_ns = None if end_us is None else end_us * 1000
        chunks = sorted((c for c in self.layout.chunks
                         if (start_ns is None or c.end_ns >= start_ns)
                         and (end_ns is None or c.start_ns < end_ns)), key=lambda c: c.offset)
        loose = iter(sorted(self.layout.loose, key=lambda mo: mo[1]))
        pending = next(loose, None)
        for ref in chunks:
            while pending is not None and pending[1] < ref.offset:
                yield from self._raw_in([pending[0]], start_ns, end_ns, pending[1])
                pending = next(loose, None)
            yield from self._raw_in(self._chunk_messages(ref), start_ns, end_ns, ref.offset)
        while pending is not None:
            yield from self._raw_in([pending[0]], start_ns, end_ns, pending[1])
            pending = next(loose, None)

    def _raw_in(self, msgs: list[Message], start_ns: int | None, end_ns: int | None,
                offset: int) -> Iterator[RawFrame]:
        channels = self.layout.channels
        for m in msgs:
            ch = channels.get(m.channel_id)
            if ch is None or ch.message_encoding != ENCODING_RAW:
                continue
            if (start_ns is not None and m.log_time < start_ns) or (
                    end_ns is not None and m.log_time >= end_ns):
                continue
            frame = self._decode(m, ch, offset)
            if frame is not None:
                yield frame

    def world_models(self) -> Iterator[WorldModel]:
        """The recorded world-model snapshots, in time order."""
        for m in self.messages([TOPIC_WORLD]):
            try:
                yield world_from_json(m.decoded)
            except (KeyError, ValueError, TypeError) as e:
                self._problem(LogError(self.path, f"bad {TOPIC_WORLD} message at "
                                       f"{m.time_us} us: {e!r}"))

    def world_at(self, t_s: float) -> WorldModel | None:
        """The last world model recorded at or before t_s seconds from the log's start
        (None before the first). LogError if t_s is not in the log."""
        return self.world_at_us(self.to_time_us(t_s, "world_at time"))

    def world_at_us(self, time_us: int) -> WorldModel | None:
        """The last world model logged at or before log time time_us (None before the first)."""
        if self._world_index is None:
            times, worlds = [], []
            for m in self.messages([TOPIC_WORLD]):
                try:
                    worlds.append(world_from_json(m.decoded))
                    times.append(m.time_us)
                except (KeyError, ValueError, TypeError) as e:
                    self._problem(LogError(self.path, f"bad {TOPIC_WORLD} message at "
                                           f"{m.time_us} us: {e!r}"))
            self._world_index = (times, worlds)
        times, worlds = self._world_index
        i = bisect.bisect_right(times, time_us)
        return worlds[i - 1] if i else None

    def records(self, start_us: int | None = None,
                end_us: int | None = None) -> Iterator[tuple[Message, Channel, int]]:
        """Undecoded (mcap Message, Channel, file offset of its chunk), every channel, in
        log-time order: what recover() copies."""
        return self._raw_messages(None if start_us is None else start_us * 1000,
                                  None if end_us is None else end_us * 1000)

    def schema_of(self, ch: Channel) -> Schema | None:
        return self.layout.schemas.get(ch.schema_id)

    # ----- internals -----

    def _raw_messages(self, start_ns: int | None, end_ns: int | None,
                      topics: frozenset[str] | None = None
                      ) -> Iterator[tuple[Message, Channel, int]]:
        """topics: only chunk messages on these are parsed (None: every one); loose
        messages all come through, for the caller to filter."""
        chunks = [c for c in self.layout.chunks
                  if (start_ns is None or c.end_ns >= start_ns)
                  and (end_ns is None or c.start_ns < end_ns)]
        heap: list[tuple[int, int, int, Message, int]] = []
        order = 0
        for m, off in self.layout.loose:
            heapq.heappush(heap, (m.log_time, off, order, m, off))
            order += 1
        i = 0
        while i < len(chunks) or heap:
            # load every chunk that may hold a message before the heap's head
            while i < len(chunks) and (not heap or chunks[i].start_ns <= heap[0][0]):
                for rec_order, m in enumerate(self._chunk_messages(chunks[i], topics)):
                    heapq.heappush(heap, (m.log_time, chunks[i].offset, rec_order, m,
                                          chunks[i].offset))
                i += 1
            if not heap:
                continue
            t, _, _, m, off = heapq.heappop(heap)
            if start_ns is not None and t < start_ns:
                continue
            if end_ns is not None and t >= end_ns:
                continue
            ch = self.layout.channels.get(m.channel_id)
            if ch is None:
                self._problem(LogError(self.path, f"message on unknown channel id "
                                       f"{m.channel_id}", off))
                continue
            yield m, ch, off

    def _chunk_messages(self, ref: ChunkRef, topics: frozenset[str] | None = None
                        ) -> list[Message]:
        if topics is not None:
            try:
                return read_chunk_for(self.path, self._f, ref, topics, self.layout.channels,
                                      self.layout.schemas)
            except LogError as e:
                self._problem(e)
                return []
        try:
            records = read_chunk(self.path, self._f, ref)
        except LogError as e:
            self._problem(e)
            return []
        out = []
        for r in records:
            if isinstance(r, Message):
                out.append(r)
            elif isinstance(r, Channel):
                self.layout.channels.setdefault(r.id, r)
            elif isinstance(r, Schema):
                self.layout.schemas.setdefault(r.id, r)
        return out

    def _decode(self, msg: Message, ch: Channel, offset: int) -> Any:
        if ch.message_encoding == ENCODING_RAW:
            return RawFrame(msg.log_time // 1000, ch.metadata.get("link", ch.topic),
                            "tx" if ch.metadata.get("direction") == "tx" else "rx",
                            bytes(msg.data))
        try:
            return json.loads(msg.data)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            self._problem(LogError(self.path, f"message on {ch.topic!r} at {msg.log_time} ns "
                                   f"is not valid JSON: {e}", offset))
            return None

    def _schema_name(self, ch: Channel) -> str:
        sc = self.layout.schemas.get(ch.schema_id)
        return sc.name if sc is not None else ""

    def _check_version(self) -> None:
        info = self.layout.metadata.get(META_DRONESWARM)
        if info is None:
            return  # a foreign MCAP file (or its metadata was lost): read what we can
        try:
            version = int(info.get("format_version", "1"))
        except ValueError:
            version = FORMAT_VERSION + 1
        if version > FORMAT_VERSION:
            raise LogError(self.path, f"log format version {info.get('format_version')} is "
                           f"newer than this droneswarm reads ({FORMAT_VERSION}); upgrade "
                           "droneswarm")

    def _problem(self, e: LogError) -> None:
        if self.strict:
            raise e
        self.problems.append(e)
