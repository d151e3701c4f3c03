""".tlog import into the droneswarm MCAP layout (records read by droneswarm.mavlink.tlog).

`read_tlog` gives a .tlog's frames as RawFrames with exact integer times (the reader in
droneswarm.mavlink.tlog: damage skipped and reported, corrupt time stamps repaired from
their neighbours). `import_tlog` writes them to the raw channel (so replay works on the
import) and decodes each frame with droneswarm's dialect (droneswarm.mavlink.dialect: ardupilotmega,
which includes common, plus TARGET_RELATIVE; the dialect live links and replay decode
with, so a replay of the import sees the same messages) into Foxglove channels:

- GLOBAL_POSITION_INT -> foxglove.LocationFix, only with a position fix: not at
  lat = lon = 0 (an EKF without an origin) and not while the vehicle's last GPS_RAW_INT
  says fix_type < 2 (no fix);
- LOCAL_POSITION_NED (+ ATTITUDE yaw) -> foxglove.PoseInFrame in `drone<N>_local`;
- LOCAL_POSITION_NED / GLOBAL_POSITION_INT pairs (same time_boot_ms within 50 ms) ->
  foxglove.FrameTransform `world` -> `drone<N>_local`, world being NED at the first fix
  (the median offset of the last 25 pairs, at most once a second);
- STATUSTEXT -> foxglove.Log.

Every bad frame is counted by kind (records with no frame, frames cut by the end of the
file, CRC failures, unknown message ids, other decode errors, repaired time stamps).
The output is written to a temporary file and renamed at the end: a failed import
leaves nothing behind. An MCAP file or a file that holds no .tlog records is refused
with a LogError naming it.
"""

from __future__ import annotations

import os
import statistics
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.logs.errors import LogError
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.raw import RawFrame
from droneswarm.mavlink.tlog import TlogRecords, read_tlog_records

IMPORT_DIALECT = "droneswarm"  # ardupilotmega + TARGET_RELATIVE, droneswarm.mavlink.dialect
_STATUS_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}  # MAV_SEVERITY -> Log level
_MCAP_MAGIC = b"\x89MCAP"
_PAIR_MAX_DT_MS = 50
_TF_WINDOW = 25
_TF_INTERVAL_US = 1_000_000


def tlog_link_name(path: Path) -> str:
    return f"tlog://{Path(path).name}"


def load_tlog(path: Path | str) -> TlogRecords:
    """The records of a .tlog file. LogError if it cannot be read, is an MCAP file, or
    holds no .tlog records (or more than half of it is not records)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise LogError(path, f"cannot read: {e.strerror}") from e
    if data.startswith(_MCAP_MAGIC):
        raise LogError(path, "is an MCAP log, not a .tlog: nothing to import (read it "
                             "with `logs info` or replay it directly)", 0)
    recs = read_tlog_records(data)
    if not recs.frames:
        raise LogError(path, f"not a .tlog: no MAVLink frame after a time stamp in its "
                             f"{len(data)} bytes", 0)
    if recs.skipped_bytes * 2 > len(data):
        raise LogError(path, f"not a .tlog: {recs.skipped_bytes} of its {len(data)} bytes "
                             "are not tlog records", 0)
    return recs


def read_tlog(path: Path | str, problems: list[LogError] | None = None) -> Iterator[RawFrame]:
    """Frames of a .tlog in file order. Damage goes to `problems` (if given), not raised.

    Raises LogError if the file cannot be read, or is not a .tlog at all.
    """
    path = Path(path)
    recs = load_tlog(path)
    if problems is not None:
        problems.extend(LogError(path, p.detail, p.offset) for p in recs.problems)
    link = tlog_link_name(path)
    for t_us, data in zip(recs.times_us, recs.frames, strict=True):
        yield RawFrame(t_us, link, "rx", data)


@dataclass
class BadFrames:
    """Frames of a .tlog that did not decode, by kind."""

    bad_records: int = 0  # bytes between records that hold no frame (each run counted once)
    truncated: int = 0  # a frame cut by the end of the file
    crc_errors: int = 0
    unknown_ids: int = 0  # message ids the dialect does not know (cannot be CRC-checked)
    decode_errors: int = 0  # any other pymavlink decode failure

    @property
    def total(self) -> int:
        return (self.bad_records + self.truncated + self.crc_errors + self.unknown_ids
                + self.decode_errors)

    def __str__(self) -> str:
        return (f"{self.total} bad frames ({self.crc_errors} CRC errors, {self.unknown_ids} "
                f"unknown ids, {self.decode_errors} other decode errors, {self.bad_records} "
                f"records with no frame, {self.truncated} cut by the end)")


@dataclass
class ImportReport:
    tlog: Path
    out: Path
    frames: int
    messages_by_type: dict[str, int]
    location_fixes: int
    bad: BadFrames
    repaired_stamps: int = 0
    no_fix: int = 0  # GLOBAL_POSITION_INT without a fix (not written as LocationFix)
    frame_transforms: int = 0
    problems: list[LogError] = field(default_factory=list)

    @property
    def bad_frames(self) -> int:
        return self.bad.total

    def __str__(self) -> str:
        top = ", ".join(f"{k} {v}" for k, v in sorted(self.messages_by_type.items(),
                                                      key=lambda kv: -kv[1])[:8])
        lines = [f"imported {self.tlog} -> {self.out}",
                 f"{self.frames} frames, {sum(self.messages_by_type.values())} decoded "
                 f"messages of {len(self.messages_by_type)} types ({top}, ...)",
                 f"{self.location_fixes} LocationFix ({self.no_fix} positions without a fix "
                 f"left out), {self.frame_transforms} FrameTransform",
                 f"{self.bad}; {self.repaired_stamps} corrupt time stamps repaired"]
        lines += [f"problem: {p}" for p in self.problems[:20]]
        if len(self.problems) > 20:
            lines.append(f"... and {len(self.problems) - 20} more problems")
        return "\n".join(lines)


def tlog_parser() -> Any:
    """A pymavlink parser with droneswarm's dialect (ardupilotmega + TARGET_RELATIVE; a v2
    parser, which reads v1 frames too)."""
    mav = load_dialect().MAVLink(None)
    mav.robust_parsing = True
    return mav


class _Frames:
    """world -> drone<N>_local from GPS / local position pairs, per vehicle."""

    def __init__(self) -> None:
        self.origin: GeoOrigin | None = None
        self.local: dict[int, tuple[int, np.ndarray]] = {}  # sysid -> (time_boot_ms, NED)
        self.fix: dict[int, tuple[int, np.ndarray]] = {}  # sysid -> (time_boot_ms, world NED)
        self.offsets: dict[int, deque[np.ndarray]] = {}
        self.last_tf_us: dict[int, int] = {}

    def on_local(self, sysid: int, t_us: int, boot_ms: int,
                 ned_m: np.ndarray) -> np.ndarray | None:
        self.local[sysid] = (boot_ms, ned_m)
        return self._pair(sysid, t_us)

    def on_fix(self, sysid: int, t_us: int, boot_ms: int, lat: float, lon: float,
               alt_m: float) -> np.ndarray | None:
        if self.origin is None:
            self.origin = GeoOrigin(lat, lon, alt_m)
        self.fix[sysid] = (boot_ms, self.origin.to_ned(lat, lon, alt_m))
        return self._pair(sysid, t_us)

    def _pair(self, sysid: int, t_us: int) -> np.ndarray | None:
        """The world_from_local (4, 4) to write now, or None."""
        loc, fix = self.local.get(sysid), self.fix.get(sysid)
        if loc is None or fix is None or abs(loc[0] - fix[0]) > _PAIR_MAX_DT_MS:
            return None
        del self.local[sysid], self.fix[sysid]  # each message pairs once
        offs = self.offsets.setdefault(sysid, deque(maxlen=_TF_WINDOW))
        offs.append(fix[1] - loc[1])
        if t_us - self.last_tf_us.get(sysid, -(10**18)) < _TF_INTERVAL_US:
            return None
        self.last_tf_us[sysid] = t_us
        T = np.eye(4)
        T[:3, 3] = [statistics.median(float(o[k]) for o in offs) for k in range(3)]
        return T


def import_tlog(tlog_path: Path | str, out_mcap: Path | str) -> ImportReport:
    """Convert a .tlog to a droneswarm MCAP log at out_mcap (which must not exist).

    LogError (and no file left at out_mcap) if the input is not a .tlog or the output
    cannot be written."""
    from droneswarm.logs.recorder import FlightRecorder

    tlog_path, out = Path(tlog_path), Path(out_mcap)
    recs = load_tlog(tlog_path)  # first: what the input is says more than where it goes
    if out.exists():
        raise LogError(out, "refusing to overwrite an existing log")
    problems = [LogError(tlog_path, p.detail, p.offset) for p in recs.problems]
    bad = BadFrames(bad_records=recs.count("bad_record") + recs.count("trailing"),
                    truncated=recs.count("truncated"))
    part = out.with_name(f".{out.name}.part")
    part.unlink(missing_ok=True)
    cfg = {"imported_from": str(tlog_path), "dialect": IMPORT_DIALECT}
    try:
        report = _convert(recs, tlog_path, part, cfg, bad, problems, FlightRecorder)
        os.replace(part, out)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    report.out = out
    return report


def _convert(recs: TlogRecords, tlog_path: Path, part: Path, cfg: dict[str, str],
             bad: BadFrames, problems: list[LogError], recorder: Any) -> ImportReport:
    dialect = load_dialect()
    mav = tlog_parser()
    counts: Counter[str] = Counter()
    fixes = no_fix = tfs = 0
    T: np.ndarray | None = None
    yaw: dict[int, float] = {}
    gps_fix: dict[int, int] = {}
    frames_tf = _Frames()
    link = tlog_link_name(tlog_path)
    with recorder(part, config=cfg, name="tlog-import") as rec:
        sink = rec.raw_sink(link, "rx")
        for t_us, data in zip(recs.times_us, recs.frames, strict=True):
            sink(data, t_us)
            try:
                m = mav.decode(bytearray(data))
            except dialect.MAVError as e:
                if "CRC" in str(e):
                    bad.crc_errors += 1
                elif "nknown" in str(e):
                    bad.unknown_ids += 1
                else:
                    bad.decode_errors += 1
                continue
            except Exception:  # noqa: BLE001 (a pymavlink unpacking bug: count it)
                bad.decode_errors += 1
                continue
            mtype = m.get_type()
            if mtype.startswith("UNKNOWN_") or mtype == "BAD_DATA":
                bad.unknown_ids += 1
                continue
            counts[mtype] += 1
            sysid = m.get_srcSystem()
            T = None
            if mtype == "GLOBAL_POSITION_INT":
                if (m.lat == 0 and m.lon == 0) or gps_fix.get(sysid, 3) < 2:
                    no_fix += 1
                    continue
                lat, lon, alt = m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0
                rec.write_location_fix(sysid, t_us, lat, lon, alt, None)
                fixes += 1
                T = frames_tf.on_fix(sysid, t_us, m.time_boot_ms, lat, lon, alt)
            elif mtype == "GPS_RAW_INT":
                gps_fix[sysid] = int(m.fix_type)
            elif mtype == "ATTITUDE":
                yaw[sysid] = float(m.yaw)
            elif mtype == "LOCAL_POSITION_NED":
                ned = np.array([m.x, m.y, m.z], dtype=float)
                rec.write_pose(sysid, t_us, ned, yaw.get(sysid, 0.0))
                T = frames_tf.on_local(sysid, t_us, m.time_boot_ms, ned)
            elif mtype == "STATUSTEXT":
                rec.write_log(t_us, _STATUS_LEVEL.get(m.severity, 0), f"sysid {sysid}",
                              str(m.text))
            if T is not None:
                rec.write_frame_transform(sysid, t_us, T)
                tfs += 1
        last_us = recs.times_us[-1]
        rec.write_log(last_us, "info", "import",
                      f"imported {len(recs.frames)} frames from {tlog_path.name}: {bad}; "
                      f"{recs.repaired_stamps} corrupt time stamps repaired")
    return ImportReport(tlog_path, part, len(recs.frames), dict(counts), fixes, bad,
                        recs.repaired_stamps, no_fix, tfs, problems)
