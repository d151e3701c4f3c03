"""Endpoint: what the command and mission clients need from a DroneAdapter.

A Protocol, so commands.py and mission_protocol.py do not import adapter.py and can be
tested against any object that routes one vehicle's messages.
"""

from __future__ import annotations

import types
from contextlib import AbstractAsyncContextManager
from typing import Any, Protocol

from droneswarm.mavlink.profiles import AutopilotProfile
from droneswarm.mavlink.subscription import Subscription

Received = tuple[Any, int]  # (pymavlink message, rx_time_us)


class Endpoint(Protocol):
    sysid: int  # the vehicle
    target_component: int  # its autopilot component (1)
    gcs_system: int  # our own sysid on the link (255)
    dialect: types.ModuleType

    @property
    def autopilot(self) -> int: ...

    @property
    def profile(self) -> AutopilotProfile:
        """How this vehicle's firmware is flown (profiles.py), from its HEARTBEAT."""
        ...

    @property
    def mode(self) -> str:
        """The current flight mode name (HEARTBEAT)."""
        ...

    @property
    def home_global(self) -> tuple[float, float, float] | None:
        """(lat_deg, lon_deg, alt_amsl_m) of the vehicle's home, when known."""
        ...

    def expect(
        self, *msg_ids: int, maxsize: int = 64
    ) -> AbstractAsyncContextManager[Subscription[Received]]:
        """While open, a copy of every message with one of msg_ids from the vehicle."""
        ...

    async def send(self, msg: Any) -> None: ...
