"""Signing key files: make one, load one, with errors that say what is wrong.

A key file holds one line: a passphrase of 64 hex digits (32 random bytes from
`secrets`). The signing key is SHA-256 of that passphrase, exactly what MAVProxy's
`signing setup PASSPHRASE`, Mission Planner and QGroundControl derive, so the same file
can be set on an ArduPilot vehicle by hand. `KeyFile.key_hex` is the derived 32-byte key
itself (what `droneswarm-sitl --signing-key-hex` and PX4's SETUP_SIGNING take).

The file must be readable by its owner only (mode 0600, as ssh keys): `load_key_file`
refuses one that group or others may read. The stream-timestamp state lives beside it
(signing_state.py).
"""

from __future__ import annotations

import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from droneswarm.mavlink.signing import KEY_LEN, SigningConfig, SigningKeyError, key_from_passphrase
from droneswarm.mavlink.signing_state import state_path_for

PASSPHRASE_HEX_LEN = 2 * KEY_LEN


class KeyFileError(SigningKeyError):
    """A key file that is missing, malformed, or readable by others; names the file."""


@dataclass(frozen=True, slots=True)
class KeyFile:
    """A signing key loaded from (or written to) a file."""

    path: Path
    passphrase: str  # 64 hex digits, as stored in the file
    key: bytes  # 32 bytes: SHA-256 of the passphrase

    @property
    def key_hex(self) -> str:
        """The key as 64 hex digits (`droneswarm-sitl --signing-key-hex`)."""
        return self.key.hex()

    @property
    def mavproxy_setup(self) -> str:
        """The MAVProxy command that sets this key on a connected ArduPilot vehicle."""
        return f"signing setup {self.passphrase}"

    @property
    def state_path(self) -> Path:
        return state_path_for(self.path)

    def signing_config(self, **kw: object) -> SigningConfig:
        """A SigningConfig for this key, persisting stream timestamps beside the file."""
        return SigningConfig(self.key, state_path=self.state_path, **kw)  # type: ignore[arg-type]


def new_key_file(path: str | Path, *, overwrite: bool = False) -> KeyFile:
    """Write a new random key file at path (mode 0600); refuses to replace one unless told."""
    p = Path(path)
    passphrase = secrets.token_bytes(KEY_LEN).hex()
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(p, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{p}: a key file is already there (not replaced)") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot create key file: {exc}") from exc
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)  # O_CREAT's mode is masked by umask; an old file kept its own
        f.write(passphrase + "\n")
    if overwrite:
        state_path_for(p).unlink(missing_ok=True)  # a new key starts new streams
    return KeyFile(p, passphrase, key_from_passphrase(passphrase))


def load_key_file(path: str | Path) -> KeyFile:
    """Read a key file; KeyFileError if missing, too open, or not 64 hex digits."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{p}: no such key file (make one with `droneswarm keys new`)") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read key file: {exc}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{p}: not a regular file")
    if st.st_mode & 0o077:
        raise KeyFileError(
            f"{p}: mode {stat.S_IMODE(st.st_mode):04o} lets others read the key; "
            f"run `chmod 600 {p}`"
        )
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read key file: {exc}") from exc
    text = raw.strip()
    if len(text) != PASSPHRASE_HEX_LEN:
        raise KeyFileError(
            f"{p}: expected one line of {PASSPHRASE_HEX_LEN} hex digits (a {KEY_LEN}-byte "
            f"key), got {len(text)} bytes"
        )
    try:
        passphrase = text.decode("ascii")
        bytes.fromhex(passphrase)
    except (UnicodeDecodeError, ValueError):
        raise KeyFileError(f"{p}: the key is not {PASSPHRASE_HEX_LEN} hex digits") from None
    return KeyFile(p, passphrase, key_from_passphrase(passphrase))
