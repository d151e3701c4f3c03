"""What a job tells whoever watches it: a Progress protocol and its do-nothing stand-in.

Jobs call `update` with each world model and `status` with each line worth reading; the
CLI gives a live table on a terminal and plain progress lines elsewhere; tests and
library callers pass nothing and get NullProgress.
"""

from __future__ import annotations

from typing import Protocol

from droneswarm.world import WorldModel


class Progress(Protocol):
    def __enter__(self) -> Progress: ...
    def __exit__(self, *exc: object) -> None: ...
    def update(self, world: WorldModel, progress: float, phase: str,
               detections: dict[int, int] | None = None) -> None: ...
    def status(self, message: str) -> None: ...


class NullProgress:
    """Shows nothing."""

    def __enter__(self) -> NullProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def update(self, world: WorldModel, progress: float, phase: str,
               detections: dict[int, int] | None = None) -> None:
        return None

    def status(self, message: str) -> None:
        return None
