"""Framer: cuts a byte stream into MAVLink frames and decodes them, resynchronising on errors.

Why not pymavlink's parse_buffer alone: with robust parsing it skips a whole candidate
frame when the CRC fails, so a corrupted length byte (or noise that looks like a frame
start) swallows the valid frames that follow. The Framer finds frame starts itself and
hands each complete candidate to pymavlink's `MAVLink.decode` (CRC, signature, payload
unpacking stay pymavlink's). On a failure it steps one byte past the bad start and looks
again, so every valid frame after garbage is still found. A frame with an id the dialect
does not know cannot be CRC-checked; it is accepted (and counted, not delivered) only
when no CRC-valid known frame starts inside it.

Counting: an error inside the span of a frame already counted as bad is not counted
again, so one corrupted frame is one crc_error. Every discarded byte is in skipped_bytes.

Signing: the decoder has no key (pymavlink's own check records a stream's timestamp
before it verifies, see signing.py). With `verify` set, every CRC-valid frame of a known
message is handed to it whole and delivered only if it returns None; a refusal is passed
to `reject(reason, claimed_sysid, detail)`, as are CRC errors and truncated frames (the
link counts them per reason and sysid, security.py). Without `reject` they are counted in
LinkStats here.
"""

from __future__ import annotations

import logging
import re
import types
from collections.abc import Callable
from typing import Any

from droneswarm.mavlink.security import STAT_FIELD
from droneswarm.mavlink.stats import LinkStats

log = logging.getLogger(__name__)

_MAGIC = re.compile(b"[\xfd\xfe]")
_V2 = 0xFD
_SIGNED = 0x01
_LOG_FIRST = 5  # warnings per error kind per link, then debug
_SECURITY = {"crc_errors": "crc", "truncated": "truncated"}  # kinds reported per sysid

_WHY = {
    "unsigned": "unsigned frame on a signed link",
    "bad_signature": "signature does not match the key (forged, or another key)",
    "replayed": "timestamp not newer than its stream's last, or too old for a new stream",
    "clock_ahead": "correctly signed, but its clock is too far ahead of ours",
}
Verify = Callable[[bytes | bytearray], str | None]  # None: accept; else the refusal reason
Reject = Callable[[str, int, str], None]  # (reason, claimed sysid, detail)


def frame_length(buf: bytes | bytearray, i: int = 0) -> int:
    """Length in bytes of the MAVLink frame starting at buf[i], read from its header (v1,
    v2, signed or not); 0 if buf[i] is no frame start or the header is not all there."""
    n = len(buf)
    if i + 2 > n:
        return 0
    magic = buf[i]
    if magic == 0xFE:
        return buf[i + 1] + 8
    if magic == _V2 and i + 3 <= n:
        return buf[i + 1] + (25 if buf[i + 2] & _SIGNED else 12)
    return 0


class Framer:
    """Push bytes in, get decoded pymavlink messages out. Not thread-safe; one per link."""

    def __init__(
        self,
        dialect: types.ModuleType,
        mav: Any,
        stats: LinkStats,
        name: str,
        *,
        verify: Verify | None = None,
        reject: Reject | None = None,
    ) -> None:
        self._mav = mav
        self._verify = verify
        self._reject = reject
        self._decode = mav.decode
        self._mav_error = dialect.MAVError
        self._unknown = dialect.MAVLink_unknown
        self._known = dialect.mavlink_map
        self._x25 = dialect.x25crc
        self._stats = stats
        self._name = name
        self._buf = bytearray()
        self._bad_until = 0  # buffer index: positions below it lie inside a counted bad frame
        self._logged: dict[str, int] = {}

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def push(self, data: bytes | bytearray, *, boundary: bool = False) -> list[Any]:
        """Add bytes; return the messages completed by them (in stream order).

        boundary=True says no frame continues past this chunk (a UDP datagram): a frame
        left incomplete is counted as truncated and the bytes after its start are
        searched again, instead of being held for the next chunk.
        """
        st = self._stats
        st.bytes_rx += len(data)
        buf = self._buf
        if boundary and not buf and data:  # fast path: a datagram holding exactly one frame
            msg = self._one_frame(data)
            if msg is not None:
                if self._verify is not None and not self._verified(data, 0):
                    return []
                st.frames += 1
                return [msg]
        buf += data
        out: list[Any] = []
        n = len(buf)
        pos = 0
        search = _MAGIC.search
        decode = self._decode
        unknown = self._unknown
        while pos < n:
            m = search(buf, pos)
            if m is None:
                st.skipped_bytes += n - pos
                pos = n
                break
            p = m.start()
            if p > pos:
                st.skipped_bytes += p - pos
            avail = n - p
            if buf[p] == _V2:
                if avail < 3:
                    total = 0
                else:
                    flags = buf[p + 2]
                    if flags & ~_SIGNED:
                        self._fail(p, p + 1, "bad_frames", "bad incompat flags")
                        pos = p + 1
                        continue
                    total = buf[p + 1] + (25 if flags & _SIGNED else 12)
            else:
                total = buf[p + 1] + 8 if avail >= 2 else 0
            if total == 0 or avail < total:
                if not boundary:
                    pos = p
                    break
                self._fail(p, n, "truncated", "datagram ended inside a frame")
                pos = p + 1
                continue
            end = p + total
            try:
                msg = decode(buf[p:end])
            except self._mav_error as exc:
                reason = str(exc)
                kind = "crc_errors" if "CRC" in reason else "bad_frames"
                self._fail(p, end, kind, reason)
                pos = p + 1
                continue
            except Exception as exc:  # a decoder bug must not wedge the link on these bytes
                self._fail(p, end, "bad_frames", f"decoder error: {exc!r}")
                pos = p + 1
                continue
            if type(msg) is unknown:
                inside = self._valid_frame_inside(buf, p + 1, end)
                if inside is None and not boundary:
                    pos = p  # a frame starting inside is not complete yet: decide later
                    break
                if inside:
                    self._fail(p, end, "bad_frames", "false frame start")
                    pos = p + 1
                    continue
                st.unknown_ids += 1
                self._note("unknown_ids", msg.get_type())
                pos = end
                continue
            if self._verify is not None and not self._verified(buf[p:end], p):
                pos = end  # a refused frame is skipped whole: it was a valid frame
                continue
            out.append(msg)
            pos = end
        del buf[:pos]
        self._bad_until = max(0, self._bad_until - pos)
        st.frames += len(out)
        return out

    def _one_frame(self, data: bytes | bytearray) -> Any | None:
        """The message if data is exactly one valid frame of a known id, else None."""
        magic = data[0]
        n = len(data)
        if magic == _V2:
            if n < 12 or data[2] & ~_SIGNED:
                return None
            total = data[1] + (25 if data[2] & _SIGNED else 12)
        elif magic == 0xFE and n >= 8:
            total = data[1] + 8
        else:
            return None
        if total != n:
            return None
        try:
            msg = self._decode(bytearray(data))
        except Exception:
            return None  # the general path counts and logs it
        return None if type(msg) is self._unknown else msg

    def _verified(self, frame: bytes | bytearray, start: int) -> bool:
        """True if `verify` accepts the frame; else the refusal is reported."""
        assert self._verify is not None
        why = self._verify(frame)
        if why is None:
            return True
        sysid = frame[5] if frame[0] == _V2 else frame[3]
        if self._reject is not None:
            self._reject(why, sysid, _WHY.get(why, why))
        else:
            field = STAT_FIELD[why]
            setattr(self._stats, field, getattr(self._stats, field) + 1)
        return False

    def _fail(self, start: int, end: int, kind: str, reason: str) -> None:
        """A bad frame candidate at buf[start:end]: count it unless inside one already counted."""
        st = self._stats
        st.skipped_bytes += 1
        if start >= self._bad_until:
            sec = _SECURITY.get(kind)
            if sec is not None and self._reject is not None:
                self._reject(sec, self._claimed_sysid(start), reason)
            else:
                setattr(st, kind, getattr(st, kind) + 1)
                self._note(kind, reason)
        self._bad_until = max(self._bad_until, end)

    def _claimed_sysid(self, p: int) -> int:
        """The sysid in the header of the candidate at buf[p] (0 if the header is cut)."""
        buf = self._buf
        i = p + (5 if buf[p] == _V2 else 3)
        return buf[i] if i < len(buf) else 0

    def _valid_frame_inside(self, buf: bytearray, lo: int, hi: int) -> bool | None:
        """True if a complete, CRC-valid frame of a known message starts in buf[lo:hi];
        None if one might, but the buffer ends before it does."""
        n = len(buf)
        undecided = False
        for m in _MAGIC.finditer(buf, lo, hi):
            q = m.start()
            if buf[q] == _V2:
                if q + 10 > n:
                    undecided = True
                    continue
                if buf[q + 2] & ~_SIGNED:
                    continue
                plen, hdr = buf[q + 1], 10
                msgid = buf[q + 7] | buf[q + 8] << 8 | buf[q + 9] << 16
                sig = 13 if buf[q + 2] & _SIGNED else 0
            else:
                if q + 6 > n:
                    undecided = True
                    continue
                plen, hdr, msgid, sig = buf[q + 1], 6, buf[q + 5], 0
            total = plen + hdr + 2 + sig
            cls = self._known.get(msgid)
            if cls is None:
                continue
            if q + total > n:
                undecided = True
                continue
            crc_end = q + hdr + plen
            crcbuf = bytearray(buf[q + 1 : crc_end])
            crcbuf.append(cls.crc_extra)
            if self._x25(crcbuf).crc == buf[crc_end] | buf[crc_end + 1] << 8:
                return True
        return None if undecided else False

    def _note(self, kind: str, reason: str) -> None:
        seen = self._logged.get(kind, 0) + 1
        self._logged[kind] = seen
        level = logging.WARNING if seen <= _LOG_FIRST else logging.DEBUG
        if seen == _LOG_FIRST:
            reason += " (further ones at debug level)"
        log.log(level, "%s: %s: %s", self._name, kind, reason)
