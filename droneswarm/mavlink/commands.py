"""COMMAND_LONG with COMMAND_ACK: retries, timeouts, and errors that carry MAV_RESULT.

`CommandClient.command(cmd_id, *params, timeout_s=1.0, retries=3)` sends COMMAND_LONG,
waits timeout_s for the COMMAND_ACK of that command, resends up to `retries` times with
the confirmation field counting up (so the vehicle can tell a resend from a new
command), and treats MAV_RESULT_IN_PROGRESS as "still working": the wait restarts
without a resend. Anything but ACCEPTED raises CommandError(result, command); no answer
at all raises CommandError(CommandResult.TIMEOUT, command). Commands with the same id
are serialised (an ACK names only the command id); different ids run concurrently.

The helpers encode per autopilot family: PX4's DO_SET_MODE takes main and sub mode in
param2/param3, ArduPilot's the mode number in param2; PX4's NAV_TAKEOFF altitude is
AMSL (home + alt_m), ArduPilot's is relative to home.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

from droneswarm.mavlink import modes
from droneswarm.mavlink.endpoint import Endpoint
from droneswarm.mavlink.errors import CommandError, MavlinkError
from droneswarm.mavlink.results import CommandResult

MSG_ID_COMMAND_ACK = 77

from droneswarm.mavlink.enums import (  # noqa: E402
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
)


@dataclass(frozen=True, slots=True)
class CommandAck:
    """A command the vehicle accepted."""

    command: int
    result: CommandResult | int
    attempts: int  # COMMAND_LONGs sent
    progress: int | None  # last IN_PROGRESS percentage seen, if any
    result_param2: int


class CommandClient:
    def __init__(self, endpoint: Endpoint) -> None:
        self._ep = endpoint
        self._locks: dict[int, asyncio.Lock] = {}
        self.sent = 0
        self.timeouts = 0

    async def command(
        self, cmd_id: int, *params: float, timeout_s: float = 1.0, retries: int = 3
    ) -> CommandAck:
        """Send COMMAND_LONG cmd_id with up to 7 params; see the module docstring."""
        if len(params) > 7:
            raise MavlinkError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        if timeout_s <= 0 or retries < 0:
            raise MavlinkError(f"timeout_s must be > 0 and retries >= 0 ({timeout_s}, {retries})")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        ep = self._ep
        d = ep.dialect
        loop = asyncio.get_running_loop()
        lock = self._locks.setdefault(cmd_id, asyncio.Lock())
        progress: int | None = None
        async with lock, ep.expect(MSG_ID_COMMAND_ACK) as inbox:
            for attempt in range(retries + 1):
                msg = d.MAVLink_command_long_message(
                    ep.sysid, ep.target_component, cmd_id, min(attempt, 255), *p
                )
                await ep.send(msg)
                self.sent += 1
                deadline = loop.time() + timeout_s
                while (remaining := deadline - loop.time()) > 0:
                    try:
                        ack, _t = await inbox.get(remaining)
                    except TimeoutError:
                        break
                    if (
                        ack.command != cmd_id
                        or ack.target_system not in (0, ep.gcs_system)
                        or ack.get_srcComponent() != ep.target_component
                    ):
                        continue  # another command's, another GCS's or another component's
                    if ack.result == CommandResult.IN_PROGRESS:
                        progress = ack.progress
                        deadline = loop.time() + timeout_s
                        continue
                    if ack.result != CommandResult.ACCEPTED:
                        raise CommandError(ack.result, cmd_id)
                    return CommandAck(
                        cmd_id, CommandResult.ACCEPTED, attempt + 1, progress, ack.result_param2
                    )
        self.timeouts += 1
        raise CommandError(
            CommandResult.TIMEOUT, cmd_id, f"no COMMAND_ACK after {retries + 1} attempts"
        )

    # ---- helpers ------------------------------------------------------------------------
    async def arm(self) -> CommandAck:
        return await self.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)

    async def disarm(self) -> CommandAck:
        return await self.command(MAV_CMD_COMPONENT_ARM_DISARM, 0)

    async def takeoff(self, alt_m: float) -> CommandAck:
        """Take off to alt_m above home."""
        if not math.isfinite(alt_m) or alt_m <= 0:
            raise MavlinkError(f"takeoff alt_m must be a positive number, got {alt_m}")
        ep = self._ep
        if ep.autopilot == modes.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return await self.command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)
        home = ep.home_global
        if home is None:
            raise MavlinkError(
                f"sysid {ep.sysid}: takeoff needs the home altitude (no HOME_POSITION or "
                "GLOBAL_POSITION_INT received yet)"
            )
        nan = math.nan
        return await self.command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, home[2] + alt_m)

    async def land(self) -> CommandAck:
        nan = math.nan
        return await self.command(MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)

    async def return_to_launch(self) -> CommandAck:
        return await self.command(MAV_CMD_NAV_RETURN_TO_LAUNCH)

    async def set_mode(self, name: str) -> CommandAck:
        """Canonical mode name (modes.py) for this vehicle's autopilot family."""
        ap = self._ep.autopilot
        try:
            base, custom = modes.encode_mode(ap, name)
        except modes.UnknownModeError as exc:
            raise MavlinkError(str(exc)) from exc
        if ap == modes.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return await self.command(MAV_CMD_DO_SET_MODE, base, custom)
        main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        return await self.command(MAV_CMD_DO_SET_MODE, base, main, sub)

    async def start_mission(self) -> CommandAck:
        """MAV_CMD_MISSION_START from the first item (the vehicle should be armed)."""
        return await self.command(MAV_CMD_MISSION_START, 0, 0)

    async def hold(self) -> CommandAck:
        """Stop and hold position: GUIDED (PX4 AUTO_LOITER, ArduCopter GUIDED)."""
        return await self.set_mode("GUIDED")
