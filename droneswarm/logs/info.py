"""log_info(): what a flight log holds, also when it is incomplete or damaged.

Duration, start and end (the log's one clock: receipt time, Unix microseconds), the
metadata records (droneswarm and package versions, the recorded config), every channel
with its message count, and the damage found. Every chunk is read and CRC-checked
(`FlightLog.verify`), so a file with an intact summary but a corrupt chunk is reported
as damaged, not complete, and counts are of what can actually be read.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from droneswarm.logs.errors import LogError
from droneswarm.logs.reader import ChannelInfo, FlightLog
from droneswarm.logs.schemas import META_CONFIG


@dataclass
class LogInfo:
    path: Path
    file_bytes: int
    complete: bool  # the summary was there (the recording finished)
    start_us: int | None
    end_us: int | None
    metadata: dict[str, dict[str, str]]
    channels: list[ChannelInfo]
    off_clock: int  # messages whose log time is not Unix time (older droneswarm versions)
    problems: list[LogError] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        return bool(self.problems)

    @property
    def duration_s(self) -> float:
        if self.start_us is None or self.end_us is None:
            return 0.0
        return (self.end_us - self.start_us) / 1e6

    @property
    def messages(self) -> int:
        return sum(c.message_count for c in self.channels)

    @property
    def state(self) -> str:
        if self.complete and not self.damaged:
            return "complete"
        if self.complete:
            return "damaged"
        return "incomplete (no summary)" + (", damaged" if any(
            "resumed" in p.detail or "corrupt" in p.detail for p in self.problems) else "")

    def __str__(self) -> str:
        lines = [f"{self.path}: {self.state}, {self.file_bytes} bytes, {self.messages} "
                 f"messages on {len(self.channels)} channels"]
        if self.start_us is not None and self.end_us is not None:
            lines.append(f"duration {self.duration_s:.3f} s: {utc(self.start_us)} to "
                         f"{utc(self.end_us)}")
        else:
            lines.append("no messages")
        if self.off_clock:
            lines.append(f"warning: {self.off_clock} messages are not on the Unix clock "
                         "(vehicle time as log time: written by an older droneswarm)")
        for name, md in sorted(self.metadata.items()):
            if name == META_CONFIG:
                try:
                    keys = sorted(json.loads(md.get("json", "{}")))
                except json.JSONDecodeError:
                    keys = ["(not JSON)"]
                lines.append(f"metadata {name}: {len(keys)} keys ({', '.join(keys)})")
            else:
                lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in
                                                             sorted(md.items())))
        width = max((len(c.topic) for c in self.channels), default=5)
        for c in self.channels:
            lines.append(f"  {c.topic:<{width}}  {c.message_count:>8}  "
                         f"{c.schema_name or c.message_encoding}")
        lines += [f"damage: {p}" for p in self.problems]
        return "\n".join(lines)


def utc(time_us: int) -> str:
    return datetime.fromtimestamp(time_us / 1e6, UTC).isoformat(timespec="milliseconds")


def log_info(path: Path | str) -> LogInfo:
    """Read `path` in full (every chunk checked) and say what it holds. LogError if it
    is not an MCAP file or cannot be opened."""
    path = Path(path)
    with FlightLog(path) as log:
        problems = log.verify()
        span = log.span_us
        return LogInfo(path=path, file_bytes=path.stat().st_size, complete=log.complete,
                       start_us=None if span is None else span[0],
                       end_us=None if span is None else span[1],
                       metadata=log.metadata(), channels=log.channels(),
                       off_clock=log.off_clock_messages or 0, problems=problems)
