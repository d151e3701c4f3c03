"""Errors of droneswarm.missions: one root, one subclass per concern.

Messages name the drone, the item index and the rule or field, so a caller can show
them as they are ("drone 3 item 7: outside geofence by 12.4 m").
"""

from __future__ import annotations

from droneswarm.errors import DroneswarmError


class MissionError(DroneswarmError):
    """Root of every error droneswarm.missions raises."""


class PlanningError(MissionError, ValueError):
    """A planner cannot make a plan from its input (no landmarks yet, bad polygon, ...)."""


class MissionValidationError(MissionError):
    """A plan breaks a safety rule; `violations` lists every broken rule."""

    def __init__(self, message: str, violations: tuple[object, ...] = ()) -> None:
        super().__init__(message)
        self.violations = violations


class MissionFormatError(MissionError, ValueError):
    """A mission file (.plan, WPL) is malformed; the message names the file and line/field."""
