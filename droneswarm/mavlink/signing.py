"""MAVLink 2 signing for one link: sign what we send, verify what comes in, verify first.

Why not pymavlink's own check: `MAVLink.check_signature` records a frame's timestamp for
its (link_id, sysid, compid) stream *before* it checks the signature, so one forged frame
with a far-future timestamp makes every later genuine frame of that stream "old" (no key
needed). `LinkSigning.check` verifies the signature first and only then compares and
records the timestamp; a frame that fails any check changes nothing. pymavlink still does
the cryptographic format (`sign_packet` on the way out); the decoder that parses incoming
frames has no key, so its check never runs.

The checks, in order, for a frame (the whole frame's bytes, signature block included):
  unsigned       no signature block (or a MAVLink 1 frame)
  bad_signature  SHA-256(key + frame[:-6])[:6] differs from the frame's last 6 bytes
  clock_ahead    timestamp more than `max_ahead_s` ahead of our clock
  replayed       timestamp not newer than the last accepted from its stream, or (a stream
                 we have not seen) more than `new_stream_max_behind_s` behind our clock

Clocks: 10 us ticks since 2015-01-01 (the signing protocol's unit). Our clock follows the
link's clock (`clock_us`: wall time live, the recorded time on replay); outgoing frames
are stamped max(now, last sent + 1), so they track wall time instead of falling behind it.
Stream timestamps persist across restarts through signing_state.py (a file beside the key).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from droneswarm.errors import ConfigError
from droneswarm.mavlink.errors import MavlinkError

KEY_LEN = 32
EPOCH_2015_UNIX_US = 1_420_070_400_000_000  # signing timestamps count 10 us since then
TICKS_PER_S = 100_000
_V2 = 0xFD
_SIGNED = 0x01
_SIG_LEN = 13  # link_id (1) + timestamp (6) + signature (6)

SignatureReason = Literal["unsigned", "bad_signature", "clock_ahead", "replayed"]
StreamKey = tuple[int, int, int]  # (link_id, sysid, compid)


class SigningKeyError(MavlinkError, ConfigError):
    """A signing key that is not 32 bytes, or a key file that cannot be used."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy and QGroundControl derive from a passphrase (SHA-256)."""
    return hashlib.sha256(passphrase.encode()).digest()


def check_key(key: bytes) -> bytes:
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_LEN:
        got = len(key) if isinstance(key, bytes | bytearray) else type(key).__name__
        raise SigningKeyError(f"signing_key must be {KEY_LEN} bytes, got {got}")
    return bytes(key)


def ticks_from_unix_us(unix_us: int) -> int:
    """A UNIX time in microseconds as a signing timestamp (10 us ticks since 2015)."""
    return max(unix_us - EPOCH_2015_UNIX_US, 0) // 10


def signing_timestamp_now() -> int:
    """Current wall time in the signing protocol's unit (10 us since 2015-01-01)."""
    return ticks_from_unix_us(time.time_ns() // 1000)


def _wall_us() -> int:
    return time.time_ns() // 1000


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """How a link signs and verifies. `state_path`: where stream timestamps persist (None:
    kept in memory only); keys.py puts it beside the key file."""

    key: bytes
    link_id: int = 0
    state_path: Path | None = None
    max_ahead_s: float = 60.0  # a signed frame this far ahead of our clock is refused
    new_stream_max_behind_s: float = 60.0  # as the MAVLink 2 signing spec's one minute
    persist_period_s: float = 1.0  # live links save stream timestamps this often

    def __post_init__(self) -> None:
        object.__setattr__(self, "key", check_key(self.key))
        if not (isinstance(self.link_id, int) and 0 <= self.link_id <= 255):
            raise SigningKeyError(f"SigningConfig.link_id must be in 0..255, got {self.link_id!r}")
        for name in ("max_ahead_s", "new_stream_max_behind_s", "persist_period_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value > 0):
                raise SigningKeyError(f"SigningConfig.{name} must be > 0, got {value!r}")

    @classmethod
    def coerce(cls, signing: bytes | SigningConfig | None) -> SigningConfig | None:
        """A SigningConfig from a raw key (or None / a config, passed through)."""
        if signing is None or isinstance(signing, SigningConfig):
            return signing
        return cls(check_key(signing))


def stream_of(frame: bytes | bytearray) -> StreamKey:
    """(link_id, sysid, compid) of a signed MAVLink 2 frame."""
    return frame[-_SIG_LEN], frame[5], frame[6]


def frame_timestamp(frame: bytes | bytearray) -> int:
    """The signing timestamp of a signed MAVLink 2 frame."""
    return int.from_bytes(frame[-12:-6], "little")


class LinkSigning:
    """One link's signing state: the key, our outgoing clock, each stream's last timestamp.

    `check(frame)` -> None (accept; the stream's timestamp is recorded) or the reason it
    is refused (nothing recorded). `stamp(mav)` before packing keeps the outgoing clock on
    wall time. Not thread-safe; one per link (or per simulated vehicle).
    """

    def __init__(
        self, config: SigningConfig, clock_us: Callable[[], int] = _wall_us
    ) -> None:
        self.config = config
        self._clock_us = clock_us
        self._h0 = hashlib.sha256(config.key)
        self._ahead = round(config.max_ahead_s * TICKS_PER_S)
        self._behind = round(config.new_stream_max_behind_s * TICKS_PER_S)
        self.streams: dict[StreamKey, int] = {}
        self.tx_timestamp = 0  # the last timestamp we signed with
        self.changed = False  # streams or tx_timestamp changed since the last save

    def now_ticks(self) -> int:
        return ticks_from_unix_us(self._clock_us())

    def restore(self, streams: dict[StreamKey, int], tx_timestamp: int) -> None:
        """Start from persisted state (newer values already held win)."""
        for key, ts in streams.items():
            if ts > self.streams.get(key, -1):
                self.streams[key] = ts
        self.tx_timestamp = max(self.tx_timestamp, tx_timestamp)

    # ---- outgoing -----------------------------------------------------------------------
    def attach(self, mav: Any) -> None:
        """Make `mav` (a pymavlink MAVLink used only to pack) sign with this key."""
        s = mav.signing
        s.secret_key = self.config.key
        s.sign_outgoing = True
        s.allow_unsigned_callback = None
        s.link_id = self.config.link_id
        s.timestamp = max(self.now_ticks(), self.tx_timestamp + 1)

    def stamp(self, mav: Any) -> None:
        """Before packing one frame: its timestamp is max(now, last sent + 1)."""
        s = mav.signing
        ts = max(s.timestamp, self.now_ticks(), self.tx_timestamp + 1)
        s.timestamp = ts
        self.tx_timestamp = ts
        self.changed = True

    # ---- incoming -----------------------------------------------------------------------
    def check(self, frame: bytes | bytearray) -> SignatureReason | None:
        """Verify one complete, CRC-valid frame; see the module docstring for the order."""
        if len(frame) < 12 + _SIG_LEN or frame[0] != _V2 or not frame[2] & _SIGNED:
            return "unsigned"
        h = self._h0.copy()
        h.update(frame[:-6])
        if h.digest()[:6] != frame[-6:]:
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        now = self.now_ticks()
        if ts > now + self._ahead:
            return "clock_ahead"
        key = (frame[-_SIG_LEN], frame[5], frame[6])
        last = self.streams.get(key)
        if last is None:
            if ts + self._behind < now:
                return "replayed"
        elif ts <= last:
            return "replayed"
        self.streams[key] = ts
        self.changed = True
        return None


def setup_signing(mav: Any, key: bytes, *, link_id: int = 0) -> LinkSigning:
    """Sign `mav`'s outgoing frames with `key` (wall-clock timestamps); returns the
    LinkSigning whose `check` verifies incoming frames and whose `stamp` must be called
    before each pack to keep the clock on wall time."""
    signing = LinkSigning(SigningConfig(key, link_id=link_id))
    signing.attach(mav)
    return signing
