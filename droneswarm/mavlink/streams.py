"""Which telemetry streams a DroneAdapter asks for, and how (per autopilot family).

PX4 and the sitl fleet honour SET_MESSAGE_INTERVAL per message. ArduPilot sends only
HEARTBEAT until asked; it honours SET_MESSAGE_INTERVAL too (4.0 and later). Where a
message's SET_MESSAGE_INTERVAL is refused and the profile says so (ArduPilot), its
REQUEST_DATA_STREAM group is asked for instead (`data_stream_groups`), never
MAV_DATA_STREAM_ALL, which floods (228 msg/s from ArduCopter SITL). HOME_POSITION is
asked for once with REQUEST_MESSAGE (the ArduPilot mission home item and PX4 takeoff
use it); profiles add their own streams (ArduPilot: EKF_STATUS_REPORT, HOME_POSITION).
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


# ArduPilot's REQUEST_DATA_STREAM groups (GCS_Common.cpp stream lists), by message
_ARDUPILOT_GROUP = MappingProxyType(
    {
        "SYS_STATUS": 2,
        "GPS_RAW_INT": 2,
        "MISSION_CURRENT": 2,
        "EXTENDED_SYS_STATE": 2,
        "GLOBAL_POSITION_INT": 6,
        "LOCAL_POSITION_NED": 6,
        "ATTITUDE": 10,
        "SYSTEM_TIME": 12,
        "BATTERY_STATUS": 12,
        "EKF_STATUS_REPORT": 12,
    }
)  # fmt: skip  (2 EXTENDED_STATUS, 6 POSITION, 10 EXTRA1, 12 EXTRA3)


def data_stream_groups(names: list[str], rates_hz: dict[str, float]) -> dict[int, float]:
    """MAV_DATA_STREAM group -> rate (the fastest of its messages) for the given messages."""
    out: dict[int, float] = {}
    for name in names:
        group = _ARDUPILOT_GROUP.get(name)
        if group is not None:
            out[group] = max(out.get(group, 0.0), rates_hz.get(name, 1.0))
    return out
