"""The .tlog reader (`read_tlog_records`, `iter_tlog`) and TlogLink, which replays one.

A .tlog is a sequence of records: an 8-byte big-endian UNIX time stamp in microseconds,
then one MAVLink frame (v1: 0xFE, v2: 0xFD, maybe signed), as pymavlink and
QGroundControl write it. This is the one reader of the format in droneswarm (the log
import in droneswarm.logs uses it too), so live replay and import see the same records.

Damage is counted, never fatal: a record that does not hold a frame is skipped and
reading resynchronises on the next run of well-formed records; a frame cut by the end of
the file is reported; a time stamp more than a day from the file's median is corrupt and
is repaired from its neighbours (interpolated between the good stamps around it, or
copied from the one good neighbour at either end). Frames themselves are not decoded
here (CRC, dialect: the parser's job).
"""

from __future__ import annotations

import asyncio
import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

from droneswarm.mavlink.errors import LinkError
from droneswarm.mavlink.framing import frame_length
from droneswarm.mavlink.link import TaskLink

log = logging.getLogger(__name__)

TLOG_STAMP = struct.Struct(">Q")
_MAGICS = (0xFD, 0xFE)
MAX_STAMP_SPREAD_US = 86_400 * 1_000_000
"""A stamp further than this from the file's median stamp is corrupt (a log spans less)."""


@dataclass(frozen=True, slots=True)
class TlogProblem:
    """Damage found in a .tlog. kind: bad_record | truncated | trailing | bad_stamp."""

    offset: int
    kind: str
    detail: str


@dataclass
class TlogRecords:
    """Every intact record of a .tlog, in file order, with repaired time stamps.

    times_us[i], frames[i], offsets[i]: record i's time stamp, frame bytes, and the byte
    offset of its stamp. skipped_bytes: bytes that belong to no record."""

    times_us: list[int] = field(default_factory=list)
    frames: list[bytes] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)
    problems: list[TlogProblem] = field(default_factory=list)
    skipped_bytes: int = 0
    repaired_stamps: int = 0

    def count(self, kind: str) -> int:
        return sum(1 for p in self.problems if p.kind == kind)


def _record_end(data: bytes, i: int) -> int:
    """End offset of a well-formed record at i (stamp + frame inside the file), else 0."""
    if i + 9 > len(data) or data[i + 8] not in _MAGICS:
        return 0
    flen = frame_length(data, i + 8)
    end = i + 8 + flen
    return end if flen and end <= len(data) else 0


def _starts_run(data: bytes, i: int) -> bool:
    """A well-formed record at i followed by the end of file or another one (and that
    one by the end or a record start): where reading can resume after damage."""
    end = _record_end(data, i)
    if not end:
        return False
    if end == len(data):
        return True
    end2 = _record_end(data, end)
    return bool(end2) and (end2 == len(data) or (end2 + 8 < len(data)
                                                  and data[end2 + 8] in _MAGICS))


def _resync(data: bytes, start: int) -> int | None:
    for i in range(start, len(data) - 8):
        if data[i + 8] in _MAGICS and _starts_run(data, i):
            return i
    return None


def read_tlog_records(data: bytes) -> TlogRecords:
    """Split .tlog bytes into records (see the module doc for what damage does)."""
    out = TlogRecords()
    pos, n = 0, len(data)
    while pos + 9 <= n:
        end = _record_end(data, pos)
        if end and (end == n or (end + 9 <= n and data[end + 8] in _MAGICS)
                    or end + 9 > n):
            _keep(out, data, pos, end)
            pos = end
            continue
        nxt = _resync(data, pos + 1)
        if end and (nxt is None or nxt >= end):  # this record is fine, damage after it
            _keep(out, data, pos, end)
            pos = end
            if nxt is None:
                break
            if nxt > pos:
                _skip(out, pos, nxt - pos, "bad_record", f"{nxt - pos} bytes with no record")
            pos = nxt
            continue
        if nxt is None:
            flen = frame_length(data, pos + 8) if pos + 8 < n else 0
            if flen and pos + 8 + flen > n:
                _skip(out, pos, n - pos, "truncated", f"frame cut by the end of the file "
                      f"({n - pos - 8} of {flen} bytes)")
            else:
                _skip(out, pos, n - pos, "bad_record", f"{n - pos} bytes with no record")
            pos = n
            break
        _skip(out, pos, nxt - pos, "bad_record",
              f"no MAVLink frame after the time stamp ({nxt - pos} bytes skipped)")
        pos = nxt
    if pos < n:
        _skip(out, pos, n - pos, "trailing", f"{n - pos} trailing bytes")
    _repair_stamps(out)
    return out


def _keep(out: TlogRecords, data: bytes, pos: int, end: int) -> None:
    out.times_us.append(TLOG_STAMP.unpack_from(data, pos)[0])
    out.frames.append(data[pos + 8 : end])
    out.offsets.append(pos)


def _skip(out: TlogRecords, pos: int, nbytes: int, kind: str, detail: str) -> None:
    out.skipped_bytes += nbytes
    out.problems.append(TlogProblem(pos, kind, detail))


def _repair_stamps(out: TlogRecords) -> None:
    """Replace stamps far from the median by values from their good neighbours."""
    t = out.times_us
    if not t:
        return
    median = sorted(t)[len(t) // 2]
    bad = [abs(x - median) > MAX_STAMP_SPREAD_US for x in t]
    if not any(bad):
        return
    good_idx = [i for i, b in enumerate(bad) if not b]
    for i in (i for i, b in enumerate(bad) if b):
        out.problems.append(TlogProblem(out.offsets[i], "bad_stamp",
                                        f"time stamp {t[i]} us is corrupt (median "
                                        f"{median} us); repaired from its neighbours"))
    gi = 0
    for i, b in enumerate(bad):
        if not b:
            continue
        while gi < len(good_idx) and good_idx[gi] < i:
            gi += 1
        lo = good_idx[gi - 1] if gi > 0 else None
        hi = good_idx[gi] if gi < len(good_idx) else None
        if lo is not None and hi is not None:
            t[i] = t[lo] + (t[hi] - t[lo]) * (i - lo) // (hi - lo)
        else:
            t[i] = t[lo if lo is not None else hi]  # type: ignore[index]
        out.repaired_stamps += 1


def iter_tlog(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(time_us, frame bytes) of every intact record of a .tlog, in file order (damage
    skipped and logged; `read_tlog_records` returns it)."""
    recs = read_tlog_records(data)
    for p in recs.problems:
        log.warning("tlog: byte %d: %s", p.offset, p.detail)
    yield from zip(recs.times_us, recs.frames, strict=True)


class TlogLink(TaskLink):
    """tlog: replay a .tlog file (8-byte big-endian time_us, then one frame).

    Opening reads the file and lists the vehicles in it (`sysids_in_file`, from HEARTBEAT
    headers) without replaying anything, so adapters can be attached first; `play()`
    starts the replay, as fast as consumers take it (one frame per event-loop turn), and
    `wait_eof()` plays if needed and returns at the end. now_us() follows the file.
    `records.problems` lists the damage found in the file.
    """

    async def _start(self) -> None:
        try:
            self.records = await asyncio.to_thread(_read_records, self.url.path)
        except OSError as exc:
            raise LinkError(f"{self.url.url}: cannot read tlog: {exc}") from exc
        for p in self.records.problems:
            log.warning("%s: byte %d: %s", self.url.url, p.offset, p.detail)
        self.eof = asyncio.Event()
        self.sysids_in_file = _heartbeat_sysids(self.records.frames)
        self._playing = False

    def play(self) -> None:
        if not self._playing:
            self._playing = True
            self._spawn(self._replay(), "tlog replay")

    async def _replay(self) -> None:
        for time_us, frame in zip(self.records.times_us, self.records.frames, strict=True):
            self.feed(frame, time_us)
            await asyncio.sleep(0)  # let consumers run: bounded queues, no drops on replay
        self.eof.set()

    async def wait_eof(self) -> None:
        self.play()
        await self.eof.wait()


def _heartbeat_sysids(frames: list[bytes]) -> set[int]:
    """Sysids of autopilot HEARTBEATs, read from frame headers (no decoding)."""
    out: set[int] = set()
    for f in frames:
        if f[0] == 0xFD and len(f) >= 10 and f[7] == f[8] == f[9] == 0 and f[6] == 1:
            out.add(f[5])
        elif f[0] == 0xFE and len(f) >= 6 and f[5] == 0 and f[4] == 1:
            out.add(f[3])
    return out


def _read_records(path: str) -> TlogRecords:
    with open(path, "rb") as f:
        return read_tlog_records(f.read())
