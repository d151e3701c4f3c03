""".tlog (MAVLink telemetry log) reading and import into the droneswarm MCAP layout.

A .tlog, as pymavlink and QGroundControl write it, is a sequence of records: an 8-byte
big-endian microsecond UNIX time stamp, then one MAVLink frame (v1: 0xFE, v2: 0xFD; a v2
frame may carry a 13-byte signature). `read_tlog` splits it into RawFrames with exact
integer times (no float round trip); a record that does not start a frame is counted and
reported with its offset, and reading resynchronises on the next plausible record.

`import_tlog` writes the frames to the raw channel (so replay works on the import) and
decodes, with a dialect that knows the autopilot's messages (pymavlink's ardupilotmega,
a superset of common), GLOBAL_POSITION_INT into foxglove.LocationFix, LOCAL_POSITION_NED
(+ ATTITUDE yaw) into foxglove.PoseInFrame and STATUSTEXT into foxglove.Log.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.logs.errors import LogError
from droneswarm.mavlink.raw import RawFrame

_STAMP = struct.Struct(">Q")
_V1, _V2 = 0xFE, 0xFD
_MAX_JUMP_US = 86_400 * 1_000_000  # a resync candidate's stamp must be within a day
_STATUS_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}  # MAV_SEVERITY -> Log level


def tlog_link_name(path: Path) -> str:
    return f"tlog://{Path(path).name}"


def _frame_len(buf: bytes, i: int) -> int:
    """Length of the frame starting at buf[i] (0 if buf[i] is not a frame start)."""
    magic = buf[i]
    if i + 2 > len(buf):
        return 0
    if magic == _V1:
        return 8 + buf[i + 1]
    if magic == _V2:
        if i + 3 > len(buf):
            return 0
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    return 0


def read_tlog(path: Path | str, problems: list[LogError] | None = None) -> Iterator[RawFrame]:
    """Frames of a .tlog in file order. Bad records go to `problems` (if given), not raised.

    Raises LogError if the file cannot be read at all.
    """
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as e:
        raise LogError(path, f"cannot read: {e.strerror}") from e
    link = tlog_link_name(path)
    pos, n = 0, len(buf)
    last_us: int | None = None
    while pos + 8 < n:
        (t_us,) = _STAMP.unpack_from(buf, pos)
        flen = _frame_len(buf, pos + 8)
        plausible = last_us is None or abs(t_us - last_us) <= _MAX_JUMP_US
        if flen and plausible and pos + 8 + flen <= n:
            yield RawFrame(t_us, link, "rx", buf[pos + 8 : pos + 8 + flen])
            last_us = t_us
            pos += 8 + flen
            continue
        if flen and plausible:
            _report(problems, LogError(path, f"truncated frame at the end ({n - pos - 8} of "
                                       f"{flen} bytes)", pos))
            return
        nxt = _resync(buf, pos + 1, last_us)
        _report(problems, LogError(path, f"bad record ({(nxt or n) - pos} bytes skipped): no "
                                   "MAVLink frame after the time stamp", pos))
        if nxt is None:
            return
        pos = nxt
    if pos < n:
        _report(problems, LogError(path, f"{n - pos} trailing bytes", pos))


def _resync(buf: bytes, start: int, last_us: int | None) -> int | None:
    for i in range(start, len(buf) - 9):
        if buf[i + 8] not in (_V1, _V2):
            continue
        (t_us,) = _STAMP.unpack_from(buf, i)
        if last_us is not None and abs(t_us - last_us) > _MAX_JUMP_US:
            continue
        flen = _frame_len(buf, i + 8)
        end = i + 8 + flen
        if flen and (end == len(buf) or (end + 8 < len(buf) and buf[end + 8] in (_V1, _V2))):
            return i
    return None


def _report(problems: list[LogError] | None, e: LogError) -> None:
    if problems is not None:
        problems.append(e)


@dataclass
class ImportReport:
    tlog: Path
    out: Path
    frames: int
    messages_by_type: dict[str, int]
    location_fixes: int
    bad_frames: int
    problems: list[LogError] = field(default_factory=list)

    def __str__(self) -> str:
        top = ", ".join(f"{k} {v}" for k, v in sorted(self.messages_by_type.items(),
                                                      key=lambda kv: -kv[1])[:8])
        lines = [f"imported {self.tlog} -> {self.out}",
                 f"{self.frames} frames, {sum(self.messages_by_type.values())} decoded "
                 f"messages of {len(self.messages_by_type)} types ({top}, ...)",
                 f"{self.location_fixes} LocationFix, {self.bad_frames} bad frames"]
        lines += [f"problem: {p}" for p in self.problems]
        return "\n".join(lines)


def tlog_parser() -> Any:
    """A pymavlink parser for autopilot logs: droneswarm's dialect (ardupilotmega + common +
    TARGET_RELATIVE; the v2 parser, which reads v1 frames too)."""
    from droneswarm.mavlink.dialect import load_dialect

    mav = load_dialect().MAVLink(None)
    mav.robust_parsing = True
    return mav


def import_tlog(tlog_path: Path | str, out_mcap: Path | str) -> ImportReport:
    """Convert a .tlog to a droneswarm MCAP log at out_mcap (which must not exist)."""
    from droneswarm.logs.recorder import FlightRecorder

    tlog_path, out = Path(tlog_path), Path(out_mcap)
    problems: list[LogError] = []
    counts: Counter[str] = Counter()
    mav = tlog_parser()
    frames = fixes = 0
    yaw: dict[int, float] = {}
    cfg = {"imported_from": str(tlog_path), "dialect": "ardupilotmega"}
    with FlightRecorder(out, config=cfg, name="tlog-import") as rec:
        for fr in read_tlog(tlog_path, problems):
            frames += 1
            rec.tap(fr)
            for m in mav.parse_buffer(fr.data) or []:
                mtype = m.get_type()
                if mtype == "BAD_DATA":
                    continue
                counts[mtype] += 1
                sysid = m.get_srcSystem()
                if mtype == "GLOBAL_POSITION_INT":
                    rec.write_location_fix(sysid, fr.time_us, m.lat / 1e7, m.lon / 1e7,
                                           m.alt / 1000.0, None)
                    fixes += 1
                elif mtype == "ATTITUDE":
                    yaw[sysid] = float(m.yaw)
                elif mtype == "LOCAL_POSITION_NED":
                    rec.write_pose(sysid, fr.time_us, np.array([m.x, m.y, m.z], dtype=float),
                                   yaw.get(sysid, 0.0))
                elif mtype == "STATUSTEXT":
                    rec.write_log(fr.time_us, _STATUS_LEVEL.get(m.severity, 0),
                                  f"sysid {sysid}", str(m.text))
        bad = len(problems)
        rec.write_log(0 if frames == 0 else fr.time_us, "info", "import",
                      f"imported {frames} frames from {tlog_path.name}, {bad} bad records")
    return ImportReport(tlog_path, out, frames, dict(counts), fixes, bad, problems)
