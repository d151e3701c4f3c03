"""COMMAND_LONG with COMMAND_ACK: retries, timeouts, and errors that carry MAV_RESULT.

`CommandClient.command(cmd_id, *params, timeout_s=..., retries=...)` sends COMMAND_LONG
(`command_int` COMMAND_INT, for commands that carry a position in a stated frame),
waits timeout_s for the COMMAND_ACK of that command, resends up to `retries` times with
the confirmation field counting up (so the vehicle can tell a resend from a new
command), and treats MAV_RESULT_IN_PROGRESS as "still working": the wait restarts
without a resend. Anything but ACCEPTED raises CommandError(result, command); no answer
at all raises CommandError(CommandResult.TIMEOUT, command). Commands with the same id
are serialised (an ACK names only the command id); different ids run concurrently.

The defaults (the client's, from `AdapterConfig.command_timeout_s` and `command_retries`:
1 s, 7 resends) are sized for lossy radios: an attempt needs the command and its ACK
through, so on a link that loses 10% of frames each way 19% of attempts fail, and 4
attempts (3 resends) lose 1 command in 770 when losses are independent; bursts make it
worse (in the default scenario a lost ARM or MISSION_START ended the intercept of one
seed in 4 of 19 runs). 8 attempts lose 1 in 590,000 independent ones. A vehicle that
never answers costs the caller 8 timeouts.

The helpers follow the vehicle's profile (profiles.py): PX4's DO_SET_MODE takes main and
sub mode in param2/param3, ArduPilot's the mode number in param2; ArduCopter takes off
only in GUIDED (the helper switches first), PX4 in any mode with an AMSL altitude; RTL
and LAND are modes on ArduPilot and commands on PX4.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from droneswarm.mavlink import modes
from droneswarm.mavlink.endpoint import Endpoint
from droneswarm.mavlink.errors import CommandError, MavlinkError
from droneswarm.mavlink.results import CommandResult

MSG_ID_COMMAND_ACK = 77

from droneswarm.mavlink.enums import (  # noqa: E402
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_REPOSITION,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)


@dataclass(frozen=True, slots=True)
class CommandAck:
    """A command the vehicle accepted."""

    command: int
    result: CommandResult | int
    attempts: int  # COMMAND_LONGs sent
    progress: int | None  # last IN_PROGRESS percentage seen, if any
    result_param2: int


DEFAULT_TIMEOUT_S = 1.0  # per attempt
DEFAULT_RETRIES = 7  # resends after the first attempt (see the module docstring)


def _check_timing(timeout_s: float, retries: int) -> None:
    if not timeout_s > 0 or retries < 0:
        raise MavlinkError(f"timeout_s must be > 0 and retries >= 0 ({timeout_s}, {retries})")


class CommandClient:
    def __init__(self, endpoint: Endpoint, timeout_s: float = DEFAULT_TIMEOUT_S,
                 retries: int = DEFAULT_RETRIES) -> None:
        _check_timing(timeout_s, retries)
        self._ep = endpoint
        self.timeout_s, self.retries = timeout_s, retries
        self._locks: dict[int, asyncio.Lock] = {}
        self.sent = 0
        self.timeouts = 0

    async def command(
        self, cmd_id: int, *params: float, timeout_s: float | None = None,
        retries: int | None = None,
    ) -> CommandAck:
        """Send COMMAND_LONG cmd_id with up to 7 params; see the module docstring (None:
        the client's timeout and retries)."""
        if len(params) > 7:
            raise MavlinkError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        ep = self._ep

        def message(attempt: int) -> Any:
            return ep.dialect.MAVLink_command_long_message(
                ep.sysid, ep.target_component, cmd_id, min(attempt, 255), *p
            )

        return await self._send_until_ack(cmd_id, message, timeout_s, retries)

    async def command_int(
        self, cmd_id: int, frame: int, x: int, y: int, z: float, *params: float,
        timeout_s: float | None = None, retries: int | None = None,
    ) -> CommandAck:
        """Send COMMAND_INT cmd_id: a position (x, y: degE7 in global frames; z: metres in
        `frame`) and up to 4 params; ACK, retries and errors as for `command` (COMMAND_INT
        has no confirmation field: a resend is the same message)."""
        if len(params) > 4:
            raise MavlinkError(f"COMMAND_INT takes at most 4 params, got {len(params)}")
        if not all(-(2**31) <= v < 2**31 for v in (x, y)) or not math.isfinite(z):
            raise MavlinkError(f"COMMAND_INT position out of range: x={x}, y={y}, z={z}")
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        ep = self._ep

        def message(_attempt: int) -> Any:
            return ep.dialect.MAVLink_command_int_message(
                ep.sysid, ep.target_component, frame, cmd_id, 0, 0, *p, int(x), int(y), float(z)
            )

        return await self._send_until_ack(cmd_id, message, timeout_s, retries)

    async def _send_until_ack(
        self, cmd_id: int, message: Callable[[int], Any], timeout_s: float | None,
        retries: int | None,
    ) -> CommandAck:
        """Send message(attempt) until cmd_id's COMMAND_ACK, as the module docstring says."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        retries = self.retries if retries is None else retries
        _check_timing(timeout_s, retries)
        ep = self._ep
        loop = asyncio.get_running_loop()
        lock = self._locks.setdefault(cmd_id, asyncio.Lock())
        progress: int | None = None
        async with lock, ep.expect(MSG_ID_COMMAND_ACK) as inbox:
            for attempt in range(retries + 1):
                await ep.send(message(attempt))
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
        """Arm; from a mode the firmware cannot arm in (ArduCopter AUTO, RTL, LAND, ...),
        switch to the profile's arm mode (GUIDED) first."""
        prof = self._ep.profile
        if prof.arm_mode is not None and self._ep.mode in prof.unarmable_modes:
            await self.set_mode(prof.arm_mode)
        return await self.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)

    async def disarm(self) -> CommandAck:
        return await self.command(MAV_CMD_COMPONENT_ARM_DISARM, 0)

    async def takeoff(self, alt_m: float) -> CommandAck:
        """Take off to alt_m above home (switching to the profile's takeoff mode first)."""
        if not math.isfinite(alt_m) or alt_m <= 0:
            raise MavlinkError(f"takeoff alt_m must be a positive number, got {alt_m}")
        ep = self._ep
        prof = ep.profile
        if not prof.can_take_off:
            raise MavlinkError(f"sysid {ep.sysid}: a {prof.name} vehicle does not take off")
        if prof.takeoff_mode is not None and ep.mode != prof.takeoff_mode:
            ack = await self.set_mode(prof.takeoff_mode)
            if not prof.takeoff_by_command:
                return ack
        home = ep.home_global
        try:
            params = prof.takeoff_params(alt_m, None if home is None else home[2])
        except ValueError as exc:
            raise MavlinkError(
                f"sysid {ep.sysid}: takeoff needs the home altitude (no HOME_POSITION or "
                "GLOBAL_POSITION_INT received yet)"
            ) from exc
        return await self.command(MAV_CMD_NAV_TAKEOFF, *params)

    async def land(self) -> CommandAck:
        prof = self._ep.profile
        if prof.land_mode is not None:
            return await self.set_mode(prof.land_mode)
        nan = math.nan
        return await self.command(MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)

    async def return_to_launch(self) -> CommandAck:
        prof = self._ep.profile
        if prof.rtl_mode is not None:
            return await self.set_mode(prof.rtl_mode)
        return await self.command(MAV_CMD_NAV_RETURN_TO_LAUNCH)

    async def set_mode(self, name: str) -> CommandAck:
        """A mode name (modes.py: canonical or the firmware's own) for this vehicle."""
        try:
            params = self._ep.profile.set_mode_params(name)
        except modes.UnknownModeError as exc:
            raise MavlinkError(str(exc)) from exc
        return await self.command(MAV_CMD_DO_SET_MODE, *params)

    async def start_mission(self) -> CommandAck:
        """MAV_CMD_MISSION_START from the first item (the vehicle should be armed)."""
        return await self.command(MAV_CMD_MISSION_START, 0, 0)

    async def reposition(
        self, lat_deg: float, lon_deg: float, rel_alt_m: float, speed_mps: float = -1.0
    ) -> CommandAck:
        """Fly to a point and hold there (guided): MAV_CMD_DO_REPOSITION as COMMAND_INT in
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (altitude above home), with the change-mode flag
        (ArduCopter refuses it outside GUIDED without the flag; PX4 and sitl switch
        anyway). speed_mps: ground speed, -1 for the vehicle's default."""
        if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0
                and math.isfinite(lon_deg) and -180.0 <= lon_deg <= 180.0):
            raise MavlinkError(f"reposition needs a valid lat/lon, got ({lat_deg}, {lon_deg})")
        if not math.isfinite(rel_alt_m) or not (speed_mps == -1.0 or speed_mps > 0.0):
            raise MavlinkError(
                f"reposition needs a finite altitude and speed > 0 or -1, got alt "
                f"{rel_alt_m} m, speed {speed_mps} m/s"
            )
        return await self.command_int(
            MAV_CMD_DO_REPOSITION, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            round(lat_deg * 1e7), round(lon_deg * 1e7), rel_alt_m,
            speed_mps, MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan,
        )

    async def hold(self) -> CommandAck:
        """Stop and hold position: the profile's hold mode (PX4 AUTO_LOITER, ArduCopter
        GUIDED, Rover HOLD)."""
        return await self.set_mode(self._ep.profile.hold_mode)
