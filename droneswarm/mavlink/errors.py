"""Exceptions of droneswarm.mavlink, one per failure a caller may want to branch on.

All derive from MavlinkError (itself a DroneswarmError), so `except MavlinkError` catches
every failure of this package. Protocol failures carry the protocol's own result code
(MAV_RESULT, MAV_MISSION_RESULT) so callers can tell DENIED from TIMEOUT.
"""

from __future__ import annotations

from droneswarm.errors import ConfigError, DroneswarmError


class MavlinkError(DroneswarmError):
    """Base of every droneswarm.mavlink error."""


class LinkUrlError(MavlinkError, ConfigError):
    """A connection URL is malformed; the message names the bad part."""


class LinkError(MavlinkError):
    """A link could not be opened, or failed while open (socket, file, serial port)."""


class LinkClosedError(LinkError):
    """send() or subscribe() on a link that is closed."""


class HeartbeatTimeoutError(MavlinkError, TimeoutError):
    """No HEARTBEAT from the vehicle within the configured time."""

    def __init__(self, sysid: int, timeout_s: float) -> None:
        super().__init__(f"no HEARTBEAT from sysid {sysid} within {timeout_s:.1f} s")
        self.sysid = sysid
        self.timeout_s = timeout_s


class CommandError(MavlinkError):
    """A COMMAND_LONG was not accepted.

    `result` is the MAV_RESULT the vehicle answered (a CommandResult member when the value
    is known, else the raw int), or CommandResult.TIMEOUT when no COMMAND_ACK came after
    every retry. `command` is the MAV_CMD id.
    """

    def __init__(self, result: int, command: int, detail: str = "") -> None:
        from droneswarm.mavlink.results import CommandResult, command_name

        self.result = CommandResult.coerce(result)
        self.command = command
        name = self.result.name if isinstance(self.result, CommandResult) else str(result)
        text = f"{command_name(command)} ({command}) failed: {name}"
        super().__init__(text + (f" ({detail})" if detail else ""))


class MissionProtocolError(MavlinkError):
    """The mission protocol failed.

    `result` is the MAV_MISSION_RESULT the vehicle sent in MISSION_ACK (a MissionResult
    member when known), or MissionResult.TIMEOUT when the vehicle stopped answering.
    `reason` says where it failed, e.g. "no MISSION_REQUEST for item 3 after 5 tries".
    """

    def __init__(self, result: int, reason: str) -> None:
        from droneswarm.mavlink.results import MissionResult

        self.result = MissionResult.coerce(result)
        self.reason = reason
        name = self.result.name if isinstance(self.result, MissionResult) else str(result)
        super().__init__(f"mission protocol failed: {name}: {reason}")
