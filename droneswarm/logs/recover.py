"""recover(): get back everything readable from a truncated or damaged log, and say what was lost.

A run killed with SIGKILL leaves a file with no summary; its complete chunks are all
there (each was flushed when sealed). recover() reads them (droneswarm.logs.reader) and
writes a new, complete, indexed file beside the old one (never over it), and reports how
many messages per topic came back, which byte offsets were damaged, and how many bytes at
the end could not be read (the chunk being filled when the process died). Damage in the
middle (a corrupt chunk, a broken record) loses only what it covers: reading resumes at
the next intact chunk, and a chunk whose CRC fails is skipped while its neighbours are
kept. Whether anything needs writing is decided after every chunk has been read (a
corrupt chunk in a file with an intact summary is only found then).
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from droneswarm.logs.errors import LogError
from droneswarm.logs.mcapwrite import McapFileWriter
from droneswarm.logs.reader import FlightLog


@dataclass
class RecoverReport:
    path: Path
    out: Path | None  # the recovered file written, or None if nothing needed writing
    was_complete: bool
    messages: int
    per_topic: dict[str, int]
    first_us: int | None
    last_us: int | None
    file_bytes: int
    readable_bytes: int  # the data before the first unreadable byte
    skipped_bytes: int = 0  # damaged bytes in the middle, stepped over to the next chunk
    problems: list[LogError] = field(default_factory=list)

    @property
    def bytes_lost(self) -> int:
        return self.file_bytes - self.readable_bytes

    @property
    def lost_from_offset(self) -> int | None:
        return self.readable_bytes if self.bytes_lost else None

    def __str__(self) -> str:
        state = "complete" if self.was_complete else "incomplete (no summary)"
        lines = [f"{self.path}: {state}, {self.file_bytes} bytes"]
        span = ""
        if self.first_us is not None and self.last_us is not None:
            span = f", {(self.last_us - self.first_us) / 1e6:.3f} s of log time"
        lines.append(f"recovered {self.messages} messages on {len(self.per_topic)} topics{span}")
        if self.bytes_lost:
            lines.append(f"lost: the last {self.bytes_lost} bytes, from byte "
                         f"{self.lost_from_offset} (the chunk being written when it stopped)")
        if self.skipped_bytes:
            lines.append(f"skipped: {self.skipped_bytes} damaged bytes in the middle of "
                         "the file (reading resumed at the next intact chunk)")
        for p in self.problems:
            lines.append(f"problem: {p}")
        lines.append(f"written: {self.out}" if self.out else "nothing written")
        return "\n".join(lines)


def recover(path: Path | str, out: Path | str | None = None) -> RecoverReport:
    """Read everything readable from `path`; write it to `out` (default
    `<stem>.recovered.mcap` beside it) unless the file was complete and out is None."""
    path = Path(path)
    target = Path(out) if out is not None else path.with_name(f"{path.stem}.recovered.mcap")
    if out is not None and target.exists():
        raise LogError(target, "refusing to overwrite an existing file")
    part = target.with_name(f".{target.name}.part")
    part.unlink(missing_ok=True)
    with FlightLog(path) as log:
        counts: Counter[str] = Counter()
        first = last = None
        w = McapFileWriter(part, library="droneswarm recover")
        ok = False
        try:
            schema_map: dict[int, int] = {}
            chan_map: dict[int, int] = {}
            for name, md in log.layout.metadata.items():
                w.add_metadata(name, md)
            for a in log.layout.attachments.values():
                w.add_attachment(a.name, a.media_type, bytes(a.data), a.log_time)
            for msg, ch, _ in log.records():
                counts[ch.topic] += 1
                t = msg.log_time // 1000
                first = t if first is None else min(first, t)
                last = t if last is None else max(last, t)
                if ch.id not in chan_map:
                    sc = log.schema_of(ch)
                    sid = 0
                    if sc is not None:
                        if sc.id not in schema_map:
                            schema_map[sc.id] = w.register_schema(sc.name, sc.encoding,
                                                                  bytes(sc.data))
                        sid = schema_map[sc.id]
                    chan_map[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid,
                                                         dict(ch.metadata))
                w.add_message(chan_map[ch.id], msg.log_time, bytes(msg.data), msg.publish_time)
            w.finish()
            ok = True
        finally:
            write = out is not None or not log.complete or bool(log.problems)
            if ok and write and target.exists():
                part.unlink(missing_ok=True)
                raise LogError(target, "refusing to overwrite an existing file")
            if ok and write:
                os.replace(part, target)
            else:
                if not ok:
                    w.abandon()
                part.unlink(missing_ok=True)
        return RecoverReport(
            path=path, out=target if write else None, was_complete=log.complete,
            messages=sum(counts.values()), per_topic=dict(counts), first_us=first,
            last_us=last, file_bytes=path.stat().st_size,
            readable_bytes=log.layout.end_offset, skipped_bytes=log.layout.skipped_bytes,
            problems=list(log.problems),
        )
