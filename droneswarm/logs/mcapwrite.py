"""McapFileWriter: a chunked, zstd-compressed, indexed MCAP writer cheap enough for the event loop.

Why not `mcap.writer.Writer` as is: it costs 3.4 us per message in the calling thread
(a Message dataclass, five struct.pack calls and a BytesIO seek per record), and the raw
MAVLink tap sits on the ingest path, where pymavlink's whole parse of a frame is ~7 us.
Here a message is one `struct.pack` appended to a bytearray (0.5 us) under a lock, and a
writer thread compresses (zstandard releases the GIL), writes and flushes each sealed
chunk. Every other record (Header, Schema, Channel, Chunk, ChunkIndex, Metadata,
Attachment, Statistics, SummaryOffset, Footer) is serialised by the mcap library's own
record classes; only Message and MessageIndex are packed here, per the MCAP spec.

Crash safety: a chunk is sealed when it reaches `chunk_size` bytes or is `max_chunk_age_s`
old, and each sealed chunk is written and flushed to the OS before the next, so a process
killed with SIGKILL loses at most the chunk being filled (plus any chunks queued behind a
stalled disk). The summary section is written by `finish()`; a file without one is still
readable by a linear scan (droneswarm.logs.scan).

Times are MCAP log times in nanoseconds; schema and channel records go in the data section
(before the first message that uses them) and are repeated in the summary.
"""

from __future__ import annotations

import os
import queue
import struct
import threading
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from droneswarm.logs.errors import LogError

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel_id, sequence, log, publish time
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel_id, array bytes


@dataclass
class WriterStats:
    """What a writer has written so far (counts are messages; bytes are file bytes)."""

    messages: int = 0
    chunks: int = 0
    bytes_written: int = 0
    producer_stalls: int = 0  # times a producer waited for the writer thread (disk slow)


class McapFileWriter:
    """Thread-backed MCAP writer. `add_message` is safe from any thread and never does I/O.

    The file is created exclusively (an existing file is never overwritten).
    """

    def __init__(
        self,
        path: Path,
        *,
        chunk_size: int = 32 * 1024,
        max_chunk_age_s: float = 0.5,
        compression_level: int = 3,
        profile: str = "",
        library: str = "droneswarm",
        fsync: bool = False,
        max_pending_chunks: int = 512,
        stall_timeout_s: float = 10.0,
    ) -> None:
        self.path = Path(path)
        try:
            self._f = open(self.path, "xb")  # noqa: SIM115 (closed by finish)
        except FileExistsError as e:
            raise LogError(self.path, "refusing to overwrite an existing log") from e
        except OSError as e:
            raise LogError(self.path, f"cannot create the log: {e.strerror}") from e
        self._chunk_size = chunk_size
        self._max_age_s = max_chunk_age_s
        self._fsync = fsync
        self._stall_timeout_s = stall_timeout_s
        self._lock = threading.Lock()
        # The open chunk (guarded by _lock)
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}  # channel id -> flat [log_time, offset, ...]
        self._n_chunk = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_opened_s = 0.0
        self._counts: dict[int, int] = {}
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._closed = False
        self.stats = WriterStats()
        # Owned by the writer thread until finish() joins it
        self._jobs: queue.Queue[tuple[str, Any] | None] = queue.Queue(max_pending_chunks)
        self._cctx = zstandard.ZstdCompressor(level=compression_level)
        self._offset = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._msg_start = -1
        self._msg_end = 0
        self._error: BaseException | None = None
        rb = RecordBuilder()
        Header(profile=profile, library=library).write(rb)
        self._write(MCAP0_MAGIC + rb.end())
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    # ----- producer side (any thread) -----

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        with self._lock:
            self._check_open()
            sid = len(self._schemas) + 1
            schema = Schema(id=sid, name=name, encoding=encoding, data=data)
            self._schemas[sid] = schema
            rb = RecordBuilder()
            schema.write(rb)
            self._put(("raw", rb.end()))
            return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        with self._lock:
            self._check_open()
            cid = len(self._channels) + 1
            channel = Channel(
                id=cid,
                topic=topic,
                message_encoding=message_encoding,
                schema_id=schema_id,
                metadata=dict(metadata),
            )
            self._channels[cid] = channel
            self._counts[cid] = 0
            rb = RecordBuilder()
            channel.write(rb)
            self._put(("raw", rb.end()))
            return cid

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Append one message to the open chunk (no I/O; seals the chunk when it is full)."""
        with self._lock:
            if self._closed:
                self._check_open()
            buf = self._buf
            if self._n_chunk == 0:
                self._chunk_opened_s = time.monotonic()
                self._chunk_start = self._chunk_end = log_time_ns
            elif log_time_ns < self._chunk_start:
                self._chunk_start = log_time_ns
            elif log_time_ns > self._chunk_end:
                self._chunk_end = log_time_ns
            seq = self._counts[channel_id]
            self._counts[channel_id] = seq + 1
            idx = self._index.get(channel_id)
            if idx is None:
                idx = self._index[channel_id] = []
            idx.append(log_time_ns)
            idx.append(len(buf))
            buf += _MESSAGE.pack(
                Opcode.MESSAGE, 22 + len(data), channel_id, seq & 0xFFFFFFFF, log_time_ns,
                log_time_ns,
            )
            buf += data
            self._n_chunk += 1
            if len(buf) >= self._chunk_size:
                self._seal_locked()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        with self._lock:
            self._check_open()
            self._put(("metadata", Metadata(name=name, metadata=dict(data))))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        with self._lock:
            self._check_open()
            att = Attachment(
                create_time=log_time_ns, log_time=log_time_ns, name=name,
                media_type=media_type, data=data,
            )
            self._put(("attachment", att))

    def flush(self) -> None:
        """Seal the open chunk now (it is written by the writer thread shortly after)."""
        with self._lock:
            self._check_open()
            if self._n_chunk:
                self._seal_locked()

    def finish(self) -> None:
        """Seal, wait for the writer thread, write the summary and footer, close the file."""
        with self._lock:
            if self._closed:
                return
            if self._n_chunk:
                self._seal_locked()
            self._closed = True
            self._jobs.put(None)
        self._thread.join()
        try:
            if self._error is None:
                self._write_summary()
        finally:
            self._f.close()
        if self._error is not None:
            raise LogError(self.path, f"writing failed: {self._error}") from self._error

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise LogError(self.path, "the log is already finished")
        if self._error is not None:
            raise LogError(self.path, f"writing failed: {self._error}") from self._error

    def _seal_locked(self) -> None:
        job = ("chunk", (self._buf, self._index, self._chunk_start, self._chunk_end,
                         self._n_chunk))
        self._buf = bytearray()
        self._index = {}
        self._n_chunk = 0
        self._put(job)

    def _put(self, job: tuple[str, Any]) -> None:
        try:
            self._jobs.put_nowait(job)
        except queue.Full:
            self.stats.producer_stalls += 1
            try:
                self._jobs.put(job, timeout=self._stall_timeout_s)
            except queue.Full as e:
                raise LogError(self.path, "the log writer is stuck (disk too slow?)") from e

    # ----- writer thread -----

    def _run(self) -> None:
        while True:
            try:
                job = self._jobs.get(timeout=self._max_age_s)
            except queue.Empty:
                job = self._take_stale_chunk()
                if job is None:
                    continue
            if job is None:
                return
            try:
                self._do(job)
            except BaseException as e:  # disk full, closed fd: surfaced to producers
                self._error = e
                return

    def _take_stale_chunk(self) -> tuple[str, Any] | None:
        with self._lock:
            age_s = time.monotonic() - self._chunk_opened_s
            if self._n_chunk == 0 or not self._jobs.empty() or age_s < self._max_age_s:
                return None
            job = ("chunk", (self._buf, self._index, self._chunk_start, self._chunk_end,
                             self._n_chunk))
            self._buf = bytearray()
            self._index = {}
            self._n_chunk = 0
            return job

    def _do(self, job: tuple[str, Any]) -> None:
        kind, payload = job
        if kind == "chunk":
            self._write_chunk(*payload)
        elif kind == "raw":
            self._write(payload)
        elif kind == "metadata":
            rb = RecordBuilder()
            payload.write(rb)
            data = rb.end()
            self._metadata_indexes.append(
                MetadataIndex(offset=self._offset, length=len(data), name=payload.name)
            )
            self._write(data)
        elif kind == "attachment":
            rb = RecordBuilder()
            payload.write(rb)
            data = rb.end()
            self._attachment_indexes.append(
                AttachmentIndex(
                    offset=self._offset, length=len(data), log_time=payload.log_time,
                    create_time=payload.create_time, data_size=len(payload.data),
                    name=payload.name, media_type=payload.media_type,
                )
            )
            self._write(data)

    def _write_chunk(
        self, data: bytearray, index: dict[int, list[int]], start: int, end: int, n: int
    ) -> None:
        compressed = self._cctx.compress(data)
        rb = RecordBuilder()
        Chunk(
            compression="zstd", data=compressed, message_start_time=start,
            message_end_time=end, uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        ).write(rb)
        chunk_rec = rb.end()
        chunk_offset = self._offset
        mi = bytearray()
        mi_offsets: dict[int, int] = {}
        for cid, flat in index.items():
            mi_offsets[cid] = chunk_offset + len(chunk_rec) + len(mi)
            nbytes = 8 * len(flat)
            mi += _MESSAGE_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + nbytes, cid, nbytes)
            mi += struct.pack(f"<{len(flat)}Q", *flat)
        self._write(chunk_rec + mi)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start, message_end_time=end,
                chunk_start_offset=chunk_offset, chunk_length=len(chunk_rec),
                message_index_offsets=mi_offsets, message_index_length=len(mi),
                compression="zstd", compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._msg_start = start if self._msg_start < 0 else min(self._msg_start, start)
        self._msg_end = max(self._msg_end, end)
        self.stats.messages += n
        self.stats.chunks += 1

    def _write(self, data: bytes | bytearray) -> None:
        self._f.write(data)
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())
        self._offset += len(data)
        self.stats.bytes_written = self._offset

    def _write_summary(self) -> None:
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)
        self._write(rb.end())
        summary_start = self._offset
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[Any]) -> None:
            if not records:
                return
            start = sb.count
            for r in records:
                r.write(sb)
            offsets.append(
                SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                              group_length=sb.count - start)
            )

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        stats = Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=max(self._msg_start, 0),
            message_end_time=self._msg_end,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc
        )
        fb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(fb)
        self._write(summary + fb.end() + MCAP0_MAGIC)
