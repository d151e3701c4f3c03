"""Fusion's exceptions: one root (FusionError) and the error that names a bad field.

A rejected contribution is described by an InvalidContributionError that carries the
field, the source and the reason, so a caller can log or count it without parsing text.
"""

from __future__ import annotations

from collections.abc import Hashable

from droneswarm.errors import DroneswarmError


class FusionError(DroneswarmError):
    """Base class of every error droneswarm.fusion raises on purpose."""


class InvalidContributionError(FusionError, ValueError):
    """A contribution failed validation. `field` names the bad field, `source` its sender."""

    def __init__(
        self, field: str, reason: str, source: object = None, seq: object = None,
        key: Hashable = None,
    ) -> None:
        self.field = field
        self.reason = reason
        self.source = source
        self.seq = seq
        self.key = key
        super().__init__(
            f"contribution (source={source!r}, seq={seq!r}, key={key!r}): "
            f"field {field!r} {reason}"
        )
