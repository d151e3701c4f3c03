"""MAVLink 2 signing for a link: sign what we send, drop what is unsigned or wrongly signed.

pymavlink does the cryptography (`MAVLink.signing`, the same fields mavutil's
`setup_signing` sets). With a key set and no allow_unsigned callback, pymavlink refuses
an unsigned frame, a frame signed with another key, and a replayed frame (timestamp not
newer than the last from that stream) with the same MAVError; the Framer tells them apart
by the frame's signed flag and counts `unsigned_dropped` and `bad_signature_dropped`.
"""

from __future__ import annotations

import hashlib
import time
from typing import Any

from droneswarm.errors import ConfigError
from droneswarm.mavlink.errors import MavlinkError

KEY_LEN = 32
_EPOCH_2015_S = 1420070400  # the signing timestamp counts 10 us units since 2015-01-01


class SigningKeyError(MavlinkError, ConfigError):
    """A signing key that is not 32 bytes."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy and QGroundControl derive from a passphrase (SHA-256)."""
    return hashlib.sha256(passphrase.encode()).digest()


def check_key(key: bytes) -> bytes:
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_LEN:
        got = len(key) if isinstance(key, bytes | bytearray) else type(key).__name__
        raise SigningKeyError(f"signing_key must be {KEY_LEN} bytes, got {got}")
    return bytes(key)


def signing_timestamp_now() -> int:
    """Current time in the signing protocol's unit (10 us since 2015-01-01)."""
    return int(max(time.time() - _EPOCH_2015_S, 0) * 100_000)


def setup_signing(mav: Any, key: bytes, *, link_id: int = 0) -> None:
    """Sign outgoing frames with `key` and reject incoming frames not signed with it."""
    mav.signing.secret_key = check_key(key)
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = None
    mav.signing.link_id = link_id & 0xFF
    mav.signing.timestamp = signing_timestamp_now()
