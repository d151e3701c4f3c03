"""Signing state file: each stream's last timestamp and our own, kept across restarts.

Why: the MAVLink 2 signing spec asks a receiver to keep stream timestamps across
restarts; without them a frame captured before a restart is accepted again afterwards
(the first frame of a stream only has to be within a minute of our clock). The file sits
beside the key (`KEY.state.json`, mode 0600) and is small JSON:

    {"format": "droneswarm-signing-state", "version": 1, "tx_timestamp": T,
     "streams": [[link_id, sysid, compid, timestamp], ...]}

Several links and processes may share one key (the supervisor's links and the fleet's
vehicles): `save` merges with what is on disk (the newer timestamp of each stream wins)
under an exclusive lock and replaces the file atomically, so none undoes another.
Blocking file I/O: call from a thread (`asyncio.to_thread`) inside a coroutine.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from droneswarm.mavlink.signing import SigningKeyError, StreamKey

FORMAT = "droneswarm-signing-state"
VERSION = 1


class SigningStateError(SigningKeyError):
    """A signing state file that cannot be read or written; the message names the file."""


@dataclass(slots=True)
class SigningState:
    streams: dict[StreamKey, int] = field(default_factory=dict)
    tx_timestamp: int = 0

    def merge(self, other: SigningState) -> None:
        for key, ts in other.streams.items():
            if ts > self.streams.get(key, -1):
                self.streams[key] = ts
        self.tx_timestamp = max(self.tx_timestamp, other.tx_timestamp)


def state_path_for(key_path: Path) -> Path:
    """Where the state of the key at key_path lives."""
    return key_path.with_name(key_path.name + ".state.json")


def _parse(path: Path, text: str) -> SigningState:
    def bad(why: str) -> SigningStateError:
        return SigningStateError(
            f"{path}: not a signing state file ({why}); delete it to start afresh (frames "
            "recorded before then are accepted again for up to a minute)"
        )

    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise bad(f"invalid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise bad("no 'format': 'droneswarm-signing-state'")
    if doc.get("version") != VERSION:
        raise bad(f"version {doc.get('version')!r}, this droneswarm reads {VERSION}")
    tx = doc.get("tx_timestamp", 0)
    rows = doc.get("streams", [])
    if not isinstance(tx, int) or tx < 0 or not isinstance(rows, list):
        raise bad("tx_timestamp or streams malformed")
    st = SigningState(tx_timestamp=tx)
    for row in rows:
        ok = isinstance(row, list) and len(row) == 4 and all(isinstance(v, int) for v in row)
        if not ok or not (0 <= row[0] <= 255 and 0 <= row[1] <= 255 and 0 <= row[2] <= 255):
            raise bad(f"stream row {row!r}")
        key = (row[0], row[1], row[2])
        st.streams[key] = max(row[3], st.streams.get(key, -1))
    return st


def load_state(path: Path) -> SigningState:
    """The state at path (empty if the file does not exist)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return SigningState()
    except OSError as exc:
        raise SigningStateError(f"{path}: cannot read signing state: {exc}") from exc
    return _parse(path, text)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    lock = path.with_name(path.name + ".lock")
    fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def save_state(path: Path, state: SigningState) -> SigningState:
    """Merge `state` into the file at path (newest timestamps win); returns the merged."""
    try:
        with _locked(path):
            merged = load_state(path)
            merged.merge(state)
            rows = [[*k, ts] for k, ts in sorted(merged.streams.items())]
            doc = {"format": FORMAT, "version": VERSION,
                   "tx_timestamp": merged.tx_timestamp, "streams": rows}  # fmt: skip
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
            try:
                with os.fdopen(fd, "w") as f:
                    json.dump(doc, f)
                os.chmod(tmp, 0o600)
                os.replace(tmp, path)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
    except OSError as exc:
        raise SigningStateError(f"{path}: cannot write signing state: {exc}") from exc
    return merged
