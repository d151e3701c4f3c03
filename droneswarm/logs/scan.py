"""Record-level access to an MCAP file that may be truncated or damaged.

`read_summary` uses the mcap library's seeking reader (footer -> summary -> indexes).
`linear_scan` walks the data section record by record from the start, as a file killed
mid-write must be read: it keeps every complete record; at a damaged one (impossible
opcode, a length past the end of the file, a chunk header that does not parse) it
reports where, and resynchronises on the next intact chunk after it, so the chunks after
any damage are still read. `read_chunk`
decompresses one chunk and checks its CRC; a damaged chunk is reported, not fatal.
Records are parsed by the mcap library's record classes.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk, get_chunk_data_stream
from mcap.writer import MCAP0_MAGIC

from droneswarm.logs.errors import LogError

_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # a message's channel id, sequence, log and publish time
_MAX_OPCODE = max(int(o) for o in Opcode)
_CHUNK_OP = bytes([int(Opcode.CHUNK)])
_COMPRESSIONS = ("", "zstd", "lz4")


@dataclass(frozen=True)
class ChunkRef:
    """Where a chunk is and which log times (ns) it holds."""

    offset: int
    start_ns: int
    end_ns: int
    messages: int = -1  # unknown until read


@dataclass
class FileLayout:
    """Everything but the messages: schemas, channels, chunks, metadata, problems."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    loose: list[tuple[Message, int]] = field(default_factory=list)  # unchunked (msg, offset)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, Attachment] = field(default_factory=dict)
    message_counts: dict[int, int] | None = None  # from the summary's statistics
    complete: bool = False  # summary and footer present and read
    end_offset: int = 0  # the first byte not part of a complete record
    skipped_bytes: int = 0  # damaged bytes stepped over to reach the next intact chunk
    problems: list[LogError] = field(default_factory=list)


def check_magic(path: Path, f: IO[bytes]) -> None:
    f.seek(0)
    head = f.read(8)
    if len(head) < 8 or head[:5] != MCAP0_MAGIC[:5] or head[6:] != MCAP0_MAGIC[6:]:
        raise LogError(path, "not an MCAP file (bad magic bytes)", 0)
    if head != MCAP0_MAGIC:
        raise LogError(path, f"MCAP major version {chr(head[5])!r} is newer than this reader "
                             "supports (0)", 5)


def read_summary(path: Path, f: IO[bytes]) -> FileLayout | None:
    """The layout from the summary section, or None if it is missing or damaged."""
    try:
        f.seek(0)
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            return None
        lay = FileLayout(complete=True)
        lay.schemas = dict(summary.schemas)
        lay.channels = dict(summary.channels)
        lay.chunks = sorted(
            (ChunkRef(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time)
             for ci in summary.chunk_indexes), key=lambda c: (c.start_ns, c.offset))
        if summary.statistics is not None:
            lay.message_counts = dict(summary.statistics.channel_message_counts)
        for m in reader.iter_metadata():
            lay.metadata[m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            lay.attachments[a.name] = a
        f.seek(0, 2)
        lay.end_offset = f.tell()
        return lay
    except Exception:  # noqa: BLE001 (any damage in the summary: fall back to a scan)
        return None


def linear_scan(path: Path, f: IO[bytes]) -> FileLayout:
    """Walk records from the start; keep the complete ones; after damage, resume at the
    next intact chunk; report every damaged stretch (offset and bytes skipped)."""
    f.seek(0, 2)
    size = f.tell()
    lay = FileLayout()
    pos = 8
    f.seek(pos)
    while True:
        if pos == size:
            lay.problems.append(LogError(path, "file ends without a summary or footer "
                                         "(truncated: the recording did not finish)", pos))
            break
        head = f.read(9)
        bad: str | None = None
        if len(head) < 9:
            bad = f"truncated record header ({size - pos} of 9 bytes)"
        else:
            op, length = _HEAD.unpack(head)
            end = pos + 9 + length
            if op == 0 or op > _MAX_OPCODE:
                bad = f"corrupt record: invalid opcode 0x{op:02x}"
            elif end > size:
                bad = (f"truncated {_name(op)} record: needs {length} bytes, file has "
                       f"{size - pos - 9}")
            elif op == Opcode.CHUNK:
                try:
                    chunk = Chunk.read(ReadDataStream(BytesIO(f.read(length))))
                    lay.chunks.append(ChunkRef(pos, chunk.message_start_time,
                                               chunk.message_end_time))
                except Exception as e:  # noqa: BLE001
                    bad = f"corrupt chunk header: {e}"
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.METADATA,
                        Opcode.ATTACHMENT):
                _keep(lay, op, f.read(length), length, pos, path)
            elif op in (Opcode.DATA_END, Opcode.FOOTER):
                lay.end_offset = end
                lay.problems.append(LogError(path, "summary section unreadable; data "
                                             "section read in full by linear scan", end))
                break
            else:
                f.seek(length, 1)
        if bad is not None:
            nxt = next_intact_chunk(f, pos + 1, size)
            if nxt is None:
                lay.problems.append(LogError(path, bad, pos))
                break
            lay.problems.append(LogError(path, f"{bad}; {nxt - pos} bytes skipped, reading "
                                         f"resumed at the next intact chunk (byte {nxt})", pos))
            lay.skipped_bytes += nxt - pos
            pos = nxt
            f.seek(pos)
            continue
        pos = end
        lay.end_offset = pos
    lay.chunks.sort(key=lambda c: (c.start_ns, c.offset))
    return lay


def next_intact_chunk(f: IO[bytes], start: int, size: int) -> int | None:
    """Offset of the first chunk record at or after `start` whose header parses, whose
    length fits in the file, and whose compressed data has the size it declares (its CRC
    is checked when it is read). None if there is none."""
    if start >= size:
        return None
    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        i = mm.find(_CHUNK_OP, start)
        while i != -1 and i + 9 <= size:
            _, length = _HEAD.unpack_from(mm, i)
            if 40 <= length <= size - i - 9 and _chunk_parses(mm, i, length):
                return i
            i = mm.find(_CHUNK_OP, i + 1)
    return None


def _chunk_parses(mm: mmap.mmap, i: int, length: int) -> bool:
    try:
        chunk = Chunk.read(ReadDataStream(BytesIO(mm[i + 9 : i + 9 + length])))
    except Exception:  # noqa: BLE001 (not a chunk)
        return False
    return (chunk.compression in _COMPRESSIONS
            and chunk.message_start_time <= chunk.message_end_time)


def _keep(lay: FileLayout, op: int, body: bytes, length: int, pos: int, path: Path) -> None:
    s = ReadDataStream(BytesIO(body))
    try:
        if op == Opcode.SCHEMA:
            sc = Schema.read(s)
            lay.schemas[sc.id] = sc
        elif op == Opcode.CHANNEL:
            ch = Channel.read(s)
            lay.channels[ch.id] = ch
        elif op == Opcode.MESSAGE:
            lay.loose.append((Message.read(s, length), pos))
        elif op == Opcode.METADATA:
            md = Metadata.read(s)
            lay.metadata[md.name] = dict(md.metadata)
        elif op == Opcode.ATTACHMENT:
            at = Attachment.read(s)
            lay.attachments[at.name] = at
    except Exception as e:  # noqa: BLE001
        lay.problems.append(LogError(path, f"corrupt {_name(op)} record: {e}", pos))


def _chunk_body(path: Path, f: IO[bytes], ref: ChunkRef) -> bytes:
    """The bytes of the chunk record at ref.offset (LogError if it is not one, or cut)."""
    f.seek(ref.offset)
    head = f.read(9)
    if len(head) < 9:
        raise LogError(path, "chunk lies past the end of the file", ref.offset)
    op, length = _HEAD.unpack(head)
    if op != Opcode.CHUNK:
        raise LogError(path, f"expected a chunk, found opcode 0x{op:02x}", ref.offset)
    body = f.read(length)
    if len(body) < length:
        raise LogError(path, "chunk truncated", ref.offset)
    return body


def read_chunk(path: Path, f: IO[bytes], ref: ChunkRef) -> list[Schema | Channel | Message]:
    """Decompress one chunk (CRC checked). Raises LogError naming the chunk's offset."""
    body = _chunk_body(path, f, ref)
    try:
        chunk = Chunk.read(ReadDataStream(BytesIO(body)))
        records = breakup_chunk(chunk, validate_crc=True)
        return [r for r in records if isinstance(r, Schema | Channel | Message)]
    except Exception as e:  # noqa: BLE001 (zstd, CRC or record errors: one message)
        raise LogError(path, f"corrupt chunk: {e}", ref.offset) from e


def read_chunk_for(path: Path, f: IO[bytes], ref: ChunkRef, topics: frozenset[str],
                   channels: dict[int, Channel], schemas: dict[int, Schema]) -> list[Message]:
    """The messages of one chunk on `topics` only (CRC checked, as read_chunk): the other
    messages are stepped over by their length, not parsed. The chunk's channel and schema
    records go into `channels` / `schemas` (setdefault), so a file without a summary
    still names its channels. Raises LogError naming the chunk's offset."""
    body = _chunk_body(path, f, ref)
    try:
        chunk = Chunk.read(ReadDataStream(BytesIO(body)))
        stream, n = get_chunk_data_stream(chunk, validate_crc=True)
        buf = stream.read(n)
    except Exception as e:  # noqa: BLE001 (zstd or CRC errors: one message)
        raise LogError(path, f"corrupt chunk: {e}", ref.offset) from e
    want = {i for i, ch in channels.items() if ch.topic in topics}
    out: list[Message] = []
    pos, msg_op, ch_op, sc_op = 0, int(Opcode.MESSAGE), int(Opcode.CHANNEL), int(Opcode.SCHEMA)
    while pos < n:
        if pos + 9 > n:
            raise LogError(path, "corrupt chunk: a record header past its end", ref.offset)
        op, length = _HEAD.unpack_from(buf, pos)
        start, end = pos + 9, pos + 9 + length
        if end > n:
            raise LogError(path, "corrupt chunk: a record past its end", ref.offset)
        if op == msg_op:
            if length < 22:
                raise LogError(path, "corrupt chunk: a message shorter than its header",
                               ref.offset)
            ch_id, seq, log_time, pub = _MSG_HEAD.unpack_from(buf, start)
            if ch_id in want:
                out.append(Message(channel_id=ch_id, log_time=log_time, data=buf[start + 22:end],
                                   publish_time=pub, sequence=seq))
        elif op in (ch_op, sc_op):
            try:
                rec = (Channel if op == ch_op else Schema).read(
                    ReadDataStream(BytesIO(buf[start:end])))
            except Exception as e:  # noqa: BLE001
                raise LogError(path, f"corrupt chunk: {e}", ref.offset) from e
            if isinstance(rec, Channel):
                channels.setdefault(rec.id, rec)
                if rec.topic in topics:
                    want.add(rec.id)
            else:
                schemas.setdefault(rec.id, rec)
        pos = end
    return out


def _name(op: int) -> str:
    try:
        return Opcode(op).name.lower()
    except ValueError:
        return f"opcode 0x{op:02x}"
