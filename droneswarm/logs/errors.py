"""LogError: a flight log that cannot be read, written or trusted, naming the file and offset."""

from __future__ import annotations

from pathlib import Path

from droneswarm.errors import DroneswarmError


class LogError(DroneswarmError):
    """A log problem. path: the file; offset: byte offset of the bad record (None if n/a)."""

    def __init__(self, path: Path | str, message: str, offset: int | None = None) -> None:
        self.path = Path(path)
        self.offset = offset
        self.detail = message
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{self.path}{where}: {message}")


class LiveError(DroneswarmError):
    """The live view cannot be served (a non-loopback host, a port in use)."""
