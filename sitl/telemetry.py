"""Which telemetry messages a vehicle streams, how often, and how clients change that.

Each stream is a MAVLink message id with an interval in sim microseconds (0 = off).
Defaults mimic PX4 on a fast link: position and attitude at the scenario's
telemetry_rate_hz, status messages at 1 Hz. SET_MESSAGE_INTERVAL changes one stream
(interval -1 = off, 0 = back to default); the legacy REQUEST_DATA_STREAM changes groups.
Due times are sim time, so a stepped fleet sends the same frames at the same sim instants.
"""

from __future__ import annotations

HEARTBEAT = 0
SYS_STATUS = 1
SYSTEM_TIME = 2
GPS_RAW_INT = 24
ATTITUDE = 30
ATTITUDE_QUATERNION = 31
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
MISSION_CURRENT = 42
GPS_GLOBAL_ORIGIN = 49
VFR_HUD = 74
ALTITUDE = 141
BATTERY_STATUS = 147
AUTOPILOT_VERSION = 148
HOME_POSITION = 242
EXTENDED_SYS_STATE = 245

# MAV_DATA_STREAM id -> the messages it groups (as ArduPilot maps them)
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    1: (GPS_RAW_INT,),  # RAW_SENSORS
    2: (SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT),  # EXTENDED_STATUS
    6: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),  # POSITION
    10: (ATTITUDE,),  # EXTRA1
    11: (VFR_HUD,),  # EXTRA2
    12: (BATTERY_STATUS, SYSTEM_TIME, EXTENDED_SYS_STATE),  # EXTRA3
}
DATA_STREAMS[0] = tuple(sorted({m for ms in DATA_STREAMS.values() for m in ms}))  # ALL


def default_intervals_us(rate_hz: float) -> dict[int, int]:
    fast = int(round(1e6 / rate_hz))
    return {
        HEARTBEAT: 1_000_000,
        SYS_STATUS: 1_000_000,
        SYSTEM_TIME: 1_000_000,
        GPS_RAW_INT: max(fast, 200_000),
        ATTITUDE: fast,
        ATTITUDE_QUATERNION: 0,
        LOCAL_POSITION_NED: fast,
        GLOBAL_POSITION_INT: fast,
        MISSION_CURRENT: 1_000_000,
        VFR_HUD: 500_000,
        ALTITUDE: 0,
        BATTERY_STATUS: 1_000_000,
        HOME_POSITION: 2_000_000,
        EXTENDED_SYS_STATE: 1_000_000,
        GPS_GLOBAL_ORIGIN: 0,
    }


class StreamSchedule:
    """Per-message intervals and next due times (sim microseconds)."""

    def __init__(self, rate_hz: float, sysid: int) -> None:
        self._defaults = default_intervals_us(rate_hz)
        self.interval_us = dict(self._defaults)
        # stagger vehicles so a fleet does not send everything in the same step
        phase = (sysid * 7919) % 1000 * 1000
        self._due = {mid: (phase % iv if iv else 0) for mid, iv in self.interval_us.items()}
        self._active = [m for m, iv in self.interval_us.items() if iv > 0]

    def known(self, msg_id: int) -> bool:
        return msg_id in self._defaults

    def set_interval(self, msg_id: int, interval_us: int, now_us: int) -> bool:
        """SET_MESSAGE_INTERVAL semantics; False for a message this vehicle cannot stream."""
        if msg_id not in self._defaults:
            return False
        if interval_us == 0:
            iv = self._defaults[msg_id]
        elif interval_us < 0:
            iv = 0
        else:
            iv = max(int(interval_us), 1000)
        self.interval_us[msg_id] = iv
        self._due[msg_id] = now_us
        self._active = [m for m, v in self.interval_us.items() if v > 0]
        return True

    def set_stream(self, stream_id: int, rate_hz: int, start: bool, now_us: int) -> bool:
        group = DATA_STREAMS.get(stream_id)
        if group is None:
            return False
        if start and rate_hz > 0:
            iv = int(1e6 / rate_hz)
        else:
            iv = 0 if start else -1  # start at rate 0: the default; stop: off
        for mid in group:
            self.set_interval(mid, iv, now_us)
        return True

    def due(self, now_us: int) -> list[int]:
        """Message ids due at now_us (advances their due time)."""
        out = []
        for mid in self._active:
            d = self._due[mid]
            if d <= now_us:
                out.append(mid)
                iv = self.interval_us[mid]
                d += iv
                self._due[mid] = d if d > now_us else now_us + iv
        return out
