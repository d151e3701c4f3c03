"""Which telemetry streams a DroneAdapter asks for, and how (per autopilot family).

PX4 and the sitl fleet honour SET_MESSAGE_INTERVAL per message. ArduPilot sends only
HEARTBEAT until asked; it honours SET_MESSAGE_INTERVAL too, and REQUEST_DATA_STREAM
(MAV_DATA_STREAM_ALL) is sent as well for older firmware. HOME_POSITION is asked for
once with REQUEST_MESSAGE (the ArduPilot mission home item and PX4 takeoff use it).
"""

from __future__ import annotations

from types import MappingProxyType

# message name -> rate in Hz
DEFAULT_RATES_HZ = MappingProxyType(
    {
        "LOCAL_POSITION_NED": 10.0,
        "ATTITUDE": 10.0,
        "GLOBAL_POSITION_INT": 5.0,
        "SYS_STATUS": 1.0,
        "BATTERY_STATUS": 1.0,
        "GPS_RAW_INT": 1.0,
        "SYSTEM_TIME": 1.0,
        "EXTENDED_SYS_STATE": 1.0,
        "MISSION_CURRENT": 1.0,
    }
)

from droneswarm.mavlink.enums import (  # noqa: E402
    MAV_CMD_REQUEST_MESSAGE as MAV_CMD_REQUEST_MESSAGE,
)
from droneswarm.mavlink.enums import (  # noqa: E402
    MAV_CMD_SET_MESSAGE_INTERVAL as MAV_CMD_SET_MESSAGE_INTERVAL,
)
from droneswarm.mavlink.enums import MAV_DATA_STREAM_ALL as MAV_DATA_STREAM_ALL  # noqa: E402


def interval_us(rate_hz: float) -> int:
    """SET_MESSAGE_INTERVAL's param2: interval in us (-1 disables the stream)."""
    return -1 if rate_hz <= 0 else round(1e6 / rate_hz)
