"""Generated .tlog files for the import tests: an ArduPilot-like vehicle, exact stamps."""

from __future__ import annotations

import os
import struct
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402

from droneswarm.geo import GeoOrigin  # noqa: E402

T0_US = 1_700_000_000_000_000
LAT0, LON0, ALT0_MM = 473977420, 85455940, 488000
BASE = GeoOrigin(LAT0 / 1e7, LON0 / 1e7, ALT0_MM / 1000)


def tlog_records(seconds: float = 20.0, rate_hz: float = 5.0, sysid: int = 1,
                 fix_after_s: float = 3.0) -> list[tuple[int, bytes]]:
    """(time_us, frame) per record: HEARTBEAT, GPS_RAW_INT, GLOBAL_POSITION_INT,
    LOCAL_POSITION_NED, ATTITUDE at rate_hz. No GPS fix (fix_type 1, lat = lon = 0)
    before fix_after_s; the local frame's origin is 10 m north, 5 m east of the first fix."""
    mav = apm.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = []
    for i in range(int(seconds * rate_hz)):
        t_s = i / rate_hz
        boot_ms = 100_000 + int(t_s * 1000)
        t_us = T0_US + int(t_s * 1e6)
        fixed = t_s >= fix_after_s
        north, east, down = 2.0 * t_s, 1.0 * t_s, -20.0
        g_lat, g_lon, _ = BASE.to_geodetic(np.array([north + 10.0, east + 5.0, 0.0]))
        lat = round(g_lat * 1e7) if fixed else 0
        lon = round(g_lon * 1e7) if fixed else 0
        msgs = [
            apm.MAVLink_heartbeat_message(2, 3, 89, 4, 4, 3),
            apm.MAVLink_gps_raw_int_message(boot_ms * 1000, 3 if fixed else 1, lat, lon,
                                            ALT0_MM + 20000, 100, 100, 0, 0, 10),
            apm.MAVLink_global_position_int_message(boot_ms, lat, lon, ALT0_MM + 20000,
                                                    20000, 0, 0, 0, 9000),
            apm.MAVLink_local_position_ned_message(boot_ms, north, east, down, 2.0, 1.0, 0.0),
            apm.MAVLink_attitude_message(boot_ms, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0),
        ]
        for k, m in enumerate(msgs):
            out.append((t_us + 100 * k, m.pack(mav)))
    return out


def tlog_bytes(records: list[tuple[int, bytes]]) -> bytes:
    return b"".join(struct.pack(">Q", t) + f for t, f in records)


def write_tlog(path: Path, records: list[tuple[int, bytes]] | None = None) -> Path:
    path.write_bytes(tlog_bytes(records if records is not None else tlog_records()))
    return path


def corrupt_crc(frame: bytes) -> bytes:
    """The frame with its checksum's low byte flipped."""
    b = bytearray(frame)
    b[-2] ^= 0xFF
    return bytes(b)
